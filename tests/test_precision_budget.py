"""benchmarks/precision_budget.py: the noisy expert in the evaluation loop, its noise, its table and its errors."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import pytest
import tyro

from maniskill_dda.actions import Keypose
from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.expert import run_expert
from maniskill_dda.seeds import EVAL_SEED_START

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "precision_budget.py"
_spec = importlib.util.spec_from_file_location("precision_budget", _PATH)
pb = importlib.util.module_from_spec(_spec)
sys.modules["precision_budget"] = pb
_spec.loader.exec_module(pb)

CHEAP_TASK = "RLB-SlideBlock-v1"
QUAT = np.array([1.0, 0.0, 0.0, 0.0])


class _FakeBase:
    """Just enough of a task env for the oracle: an expert of three fixed keyposes."""

    def expert_keyposes(self):
        for x in (0.1, 0.2, 0.3):
            yield Keypose([x, 0.0, 0.2], QUAT, True)


def _sent_positions(policy: pb.NoisyOracle, seed: int) -> np.ndarray:
    env = SimpleNamespace(unwrapped=_FakeBase())
    policy.start_episode(seed)
    policy.attach_env(env, SimpleNamespace(ik=None, qpos=None))
    obs = SimpleNamespace(gripper_open=1.0)
    out = []
    while (kp := policy.act(obs)) is not None:
        out.append(kp.position)
    return np.array(out)


def test_the_noise_scales_with_sigma_in_fixed_directions_and_first_only_spares_the_rest():
    clean = np.array([[0.1, 0.0, 0.2], [0.2, 0.0, 0.2], [0.3, 0.0, 0.2]])
    assert np.array_equal(_sent_positions(pb.NoisyOracle(0.0), 7), clean)
    small, large = (_sent_positions(pb.NoisyOracle(s), 7) - clean for s in (0.01, 0.04))
    np.testing.assert_allclose(large, 4 * small, atol=1e-12)  # same directions, only the scale changes
    assert np.all(np.abs(small) > 0)
    assert not np.allclose(_sent_positions(pb.NoisyOracle(0.01), 8) - clean, small)  # another seed, other noise
    first = _sent_positions(pb.NoisyOracle(0.01, first_only=True), 7) - clean
    np.testing.assert_allclose(first[0], small[0], atol=1e-12)
    assert np.array_equal(first[1:], np.zeros((2, 3)))


def test_sigma_zero_reproduces_the_expert_and_a_large_sigma_fails():
    seeds = pb.episode_seeds(2)
    assert seeds == [EVAL_SEED_START, EVAL_SEED_START + 1]
    env = gym.make(CHEAP_TASK, obs_mode="rgb+depth+segmentation", render_every_step=False,
                   success_every_step=False, reward_mode="none", cameras=("front",))
    executor = KeyposeExecutor(env)
    expert = []
    for s in seeds:
        env.reset(seed=s, options={"reconfigure": True})
        expert.append(run_expert(env, executor).success)
    env.close()
    cells = pb.measure_task(CHEAP_TASK, [0.0, 0.2], seeds)
    assert [e["success"] for e in cells[0.0]] == expert == [True, True]
    assert not any(e["success"] for e in cells[0.2])


def test_the_same_seeds_give_the_same_table():
    kwargs = dict(tasks=[CHEAP_TASK], sigmas=[0.03], episodes=2, seed=5, noise_seed=3)
    a, b = pb.precision_budget(**kwargs), pb.precision_budget(**kwargs)
    assert a["settings"]["seeds"] == [EVAL_SEED_START + 5, EVAL_SEED_START + 6]
    assert a["table"] == b["table"] and a["episodes"] == b["episodes"]
    table = pb.format_table(a).splitlines()
    assert table[0] == "| sigma (cm) | SlideBlock | mean |" and table[2].startswith("| 3 | ")
    assert len(table) == 3


def test_bad_input_gives_one_clear_line(capsys):
    with pytest.raises(ValueError, match="unknown task 'RLB-NoSuchTask-v1'"):
        pb.resolve_tasks(None, ["RLB-NoSuchTask-v1"])
    with pytest.raises(ValueError, match="single-instruction"):
        pb.resolve_tasks(None, ["CALVIN-PlayTable-v1"])
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        pb.resolve_tasks("nope", None)
    with pytest.raises(ValueError, match="got -0.01"):
        pb.check_sigmas([0.0, -0.01])
    with pytest.raises(ValueError, match="--episodes"):
        pb.episode_seeds(0)
    for argv, needle in ((["--tasks", "RLB-NoSuchTask-v1"], "RLB-NoSuchTask-v1"),
                         (["--tasks", CHEAP_TASK, "--sigmas", "-0.01"], "sigma must be"),
                         (["--suite", "peract18", "--tasks", CHEAP_TASK], "not both")):
        with pytest.raises(SystemExit) as exit_info:
            tyro.cli(pb.main, args=argv)  # as `python benchmarks/precision_budget.py ARGV` parses it
        assert exit_info.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert needle in err[-1]
    assert pb.resolve_tasks("peract18", None)[4] == "RLB-PushButtons-v2"
    assert len(pb.resolve_tasks("peract18", None)) == 18
