"""`mdda check-task`: each conformance check fails on the fault it is for, and the command's lines and exit code.

A cheap in-tree task is broken in one way at a time (monkeypatched); every other test module's view
of it is untouched.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import sapien
from maniskill_dda.tasks.rlbench import slide_block
from maniskill_dda.tasks.rlbench.slide_block import SlideBlockEnv

from maniskill_dda.check_task import (
    CHECKS,
    check_cameras,
    check_docstring,
    check_expert,
    check_reset,
    check_variations,
    check_wrong_outcome,
    make_check_env,
)
from maniskill_dda.cli import main
from maniskill_dda.geometry import axis_angle_to_quat, quat_to_matrix, unproject_depth

TASK = "RLB-SlideBlock-v1"


@pytest.fixture(scope="module")
def checked():
    """(env with every camera at 48 px, its keypose executor) of the cheap task."""
    env, executor = make_check_env(TASK, image_size=48)
    yield env, executor
    env.close()


def _rotated(view, degrees: float):
    """The view as a camera aimed `degrees` off its reported pose would give it: its xyz unprojected through the
    reported pose."""
    cam2world = view.cam2world.astype(np.float64).copy()
    turn = quat_to_matrix(axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), np.radians(degrees)))
    cam2world[:3, :3] = turn @ cam2world[:3, :3]  # turned about its own centre
    cam2world = cam2world.astype(np.float32)
    return dataclasses.replace(view, cam2world=cam2world, xyz=unproject_depth(view.depth, view.intrinsic, cam2world))


def test_the_cameras_pass_and_a_wrong_pose_or_intrinsic_fails(checked, monkeypatch):
    env, _ = checked
    base = env.unwrapped
    good = check_cameras(env, seed=0)
    assert good.passed, good.line()
    real = base.posed_observation

    def with_front(change):
        def observe(*a, **k):
            obs = real(*a, **k)
            obs.cameras["front"] = change(obs.cameras["front"])
            return obs
        return observe

    # a pose 3 degrees off: each camera is consistent in itself, but the others see through its points
    monkeypatch.setattr(base, "posed_observation", with_front(lambda v: _rotated(v, 3.0)))
    off = check_cameras(env, seed=0)
    assert not off.passed and "sees through" in off.detail and "front" in off.detail, off.line()
    # an intrinsic that is not the one the xyz came from: the xyz no longer reprojects onto its pixel
    monkeypatch.setattr(base, "posed_observation", with_front(
        lambda v: dataclasses.replace(v, intrinsic=v.intrinsic * np.array([[1.1], [1.0], [1.0]], np.float32))))
    wrong = check_cameras(env, seed=0)
    assert not wrong.passed and "front: a pixel's xyz reprojects" in wrong.detail, wrong.line()


def test_a_reset_that_ignores_its_seed_fails(checked, monkeypatch):
    env, _ = checked
    assert check_reset(env, seed=3).passed
    real = SlideBlockEnv._initialize_task
    draws = np.random.RandomState(0)

    def unseeded(self, rng, options):
        real(self, rng, options)
        self.block.set_pose(self.block.pose * sapien.Pose(p=[draws.uniform(-0.02, 0.02), 0, 0]))

    monkeypatch.setattr(SlideBlockEnv, "_initialize_task", unseeded)
    result = check_reset(env, seed=3, images=False)
    assert not result.passed and "seed 3 gave two different simulator states" in result.detail, result.line()


def test_a_wrong_outcome_that_solves_the_task_or_none_at_all_fails(checked, monkeypatch):
    env, _ = checked
    assert check_wrong_outcome(env, range(2)).passed

    def right_outcome(env):
        base = env.unwrapped
        x, y = base.zone_centres[base.variation]
        base._place_block(np.array([x, y, slide_block.BLOCK_HALF]), 0.0)

    monkeypatch.setattr(slide_block, "wrong_outcome", right_outcome)
    result = check_wrong_outcome(env, range(2))
    assert not result.passed and result.figure == "2/2 wrong outcomes counted as success", result.line()
    monkeypatch.delattr(slide_block, "wrong_outcome")
    missing = check_wrong_outcome(env, range(2))
    assert not missing.passed and "defines no module-level wrong_outcome(env)" in missing.detail


def test_an_expert_below_the_rate_fails_and_at_the_rate_passes(checked, monkeypatch):
    env, executor = checked
    real = SlideBlockEnv.expert_keyposes

    def odd_seeds_give_up(self):
        if self._episode_seed[0] % 2:
            return iter(())  # no keyposes: the task is not solved
        return real(self)

    monkeypatch.setattr(SlideBlockEnv, "expert_keyposes", odd_seeds_give_up)
    below = check_expert(env, executor, range(2), min_rate=0.8)
    assert not below.passed and below.figure.startswith("1/2 seeds (50%, needs 80%)"), below.line()
    assert "seed 1: task not solved after the last keypose" in below.detail
    assert check_expert(env, executor, range(2), min_rate=0.5).passed


def test_one_paraphrase_or_an_undocumented_class_fails(checked, monkeypatch):
    env, _ = checked
    assert check_variations(env).passed and check_docstring(SlideBlockEnv).passed
    monkeypatch.setattr(SlideBlockEnv, "instructions", classmethod(lambda cls, v: [f"slide it to {v}"]))
    result = check_variations(env)
    assert not result.passed and "variation 0 needs at least two distinct paraphrases" in result.detail

    class Undocumented(SlideBlockEnv):
        """Slide a block (no sections)."""

    doc = check_docstring(Undocumented)
    assert not doc.passed and doc.figure == "0/3 sections" and "Task Description" in doc.detail


def test_check_task_prints_a_line_per_check_and_exits_1_on_a_failure(monkeypatch, capsys):
    monkeypatch.setattr(slide_block, "wrong_outcome", lambda env: env.unwrapped._place_block(
        np.array([*env.unwrapped.zone_centres[env.unwrapped.variation], slide_block.BLOCK_HALF]), 0.0))
    with pytest.raises(SystemExit) as e:
        main(["check-task", TASK, "--seeds", "1", "--no-replay", "--image-size", "32"])
    assert e.value.code == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert [line.split()[1] for line in lines[:-1]] == [c for c in CHECKS if c != "replay"]
    assert [line.split()[0] for line in lines[:-1]] == ["FAIL" if c == "wrong-outcome" else "PASS"
                                                       for c in CHECKS if c != "replay"]
    assert lines[-1].startswith(f"{TASK}: 7/8 checks passed") and lines[-1].endswith("FAILED wrong-outcome")


def test_bad_input_is_a_clear_error(capsys):
    for args, message in ((["RLB-NoSuchTask-v1"], "unknown task 'RLB-NoSuchTask-v1'"),
                          ([TASK, "--seeds", "0"], "--seeds must be at least 1"),
                          ([TASK, "--min-success", "1.5"], "--min-success is a rate in [0, 1]"),
                          ([TASK, "--seed", "999999"], "held out for evaluation")):
        with pytest.raises(SystemExit) as e:
            main(["check-task", *args])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and err.startswith("mdda: error: ") and message in err and "\n" not in err
