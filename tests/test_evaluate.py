"""Closed-loop evaluation: result schema, oracle success, resume, crash handling, bad input, report."""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest
import torch
from conftest import TASK_IDS

import maniskill_dda.evaluation.episode as ev
from maniskill_dda.actions import Keypose
from maniskill_dda.cli import main as cli_main
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.evaluation import evaluate, make_policy, summarize, validate_result, wilson_interval
from maniskill_dda.policies.base import Policy, PolicyConfig, register_policy
from maniskill_dda.policies.oracle import OraclePolicy
from maniskill_dda.report import report
from maniskill_dda.seeds import EVAL_SEED_START

CHEAP_TASK = "RLB-SlideBlock-v1"


# ---------------------------------------------------------------- Wilson interval
@pytest.mark.parametrize(("k", "n", "lo", "hi"), [
    (0, 25, 0.0, 0.1332), (25, 25, 0.8668, 1.0), (20, 25, 0.6087, 0.9114), (1, 10, 0.0179, 0.4042),
    (50, 100, 0.4038, 0.5962)])
def test_wilson_interval_known_values(k, n, lo, hi):
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_interval_edge_cases():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


# ---------------------------------------------------------------- oracle smoke
@pytest.fixture(scope="module")
def oracle_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "oracle.json"
    result = evaluate(make_policy("oracle"), TASK_IDS, episodes=2, seed=0, out_json=out)
    return out, result


def test_oracle_eval_writes_a_valid_result_and_succeeds(oracle_result):
    out, result = oracle_result
    data = validate_result(out)
    assert data["policy"]["name"] == "oracle" and data["policy"]["config"]["policy"] == "oracle"
    assert data["provenance"]["maniskill_dda"] and "git_commit" in data["provenance"]
    # outcomes depend on the renderer's CPU code path, so the platform is recorded with them
    assert data["provenance"]["platform"]["cpu"] and data["provenance"]["platform"]["renderer"]
    assert data["provenance"]["platform"]["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    assert set(data["summary"]["tasks"]) == set(TASK_IDS)
    for task in TASK_IDS:
        s = data["summary"]["tasks"][task]
        assert s["seeds"] == [EVAL_SEED_START, EVAL_SEED_START + 1]
        assert s["successes"] == 2, [e for e in data["episodes"] if e["task"] == task and not e["success"]]
        assert s["ci95"] == pytest.approx(list(wilson_interval(2, 2)))
    for ep in data["episodes"]:
        assert ep["ended_by"] == "success" and ep["num_predictions"] == len(ep["steps"]) >= 1
        assert ep["instruction"] and ep["variation"] is not None
        t = ep["timings"]
        assert t["total_s"] >= t["reset_s"] + t["physics_s"] > 0
        assert t["render_s"] < 0.05  # the oracle asks for no cameras
    assert data["summary"]["mean_success"] == 1.0


def test_validate_result_catches_inconsistency(oracle_result, tmp_path):
    _, result = oracle_result
    bad = copy.deepcopy(result)
    bad["summary"]["tasks"][TASK_IDS[0]]["successes"] = 0
    with pytest.raises(ValueError, match="does not match the episodes"):
        validate_result(bad)
    bad = copy.deepcopy(result)
    del bad["episodes"][0]["seed"]
    with pytest.raises(ValueError, match=r"\$\.episodes\[0\]: 'seed' is a required property"):
        validate_result(bad)
    bad = copy.deepcopy(result)
    bad["episodes"][0]["success"] = "yes"
    with pytest.raises(ValueError, match=r"\$\.episodes\[0\]\.success: 'yes' is not of type 'boolean'"):
        validate_result(bad)


def test_report_table_from_results(oracle_result, tmp_path):
    out, result = oracle_result
    table = report([out.parent], tmp_path / "table.md")
    assert (tmp_path / "table.md").read_text() == table
    # the wide table is headed by the suite its tasks make up (every task: none), then the policy rows with their
    # mean and worst task
    assert table.splitlines()[0] == f"Evaluated on {len(TASK_IDS)} tasks:"
    from maniskill_dda.tasks.suites import get_suite

    from maniskill_dda.io import write_json_atomic

    peract = get_suite("peract18").tasks
    subset = {**result, "settings": {**result["settings"], "tasks": list(peract)},
              "episodes": [e for e in result["episodes"] if e["task"] in peract]}
    write_json_atomic(tmp_path / "peract" / "r.json", {**subset, "summary": summarize(subset["episodes"])})
    assert report([tmp_path / "peract"]).splitlines()[0] == "Suite `peract18`, 18 tasks:"
    header = next(line for line in table.splitlines() if line.startswith("| policy | "))
    assert "**mean** | worst task |" in header
    lines = table[table.index("| policy | task | success %"):].splitlines()  # the per-task table follows
    for task in TASK_IDS:
        row = next(line for line in lines if f"| {task} |" in line)
        assert "| 100.0 |" in row and "| 2 |" in row
    assert "| **mean** | 100.0 |" in table
    with pytest.raises(SystemExit):
        cli_main(["report", "--results", str(tmp_path / "missing.json")])


def test_skipping_the_per_step_success_test_changes_no_outcome(tmp_path):
    """The evaluator's env tests success only when asked, after each keypose; an episode played
    with the per-step test (ManiSkill's default) takes the same steps to the same end."""
    def play(name, **env_kwargs):
        res = evaluate(make_policy("oracle"), ["RLB-PlaceCups-v1"], episodes=1, seed=0,
                       out_json=tmp_path / f"{name}.json", env_kwargs=env_kwargs or None)
        return [{k: ep[k] for k in ("success", "ended_by", "num_predictions", "steps")} for ep in res["episodes"]]

    skipped, tested = play("skipped"), play("tested", success_every_step=True)
    assert skipped[0]["success"] and skipped == tested


def test_an_env_without_the_per_step_success_test_still_answers_evaluate_and_rewards(env_cache):
    env, _ = env_cache(CHEAP_TASK, success_every_step=False, reward_mode="dense")
    env.reset(seed=EVAL_SEED_START)
    _, reward, terminated, _, info = env.step(env.unwrapped.agent.robot.get_qpos()[0, :8].numpy())
    assert "success" not in info and not bool(terminated[0])
    assert bool(env.unwrapped.evaluate()["success"][0]) is False
    assert float(reward[0]) == 0.0


def test_a_press_let_go_within_one_move_counts_without_the_per_step_success_test(env_cache):
    """PushButtons keeps its press order at every step, so a press that is over before the evaluator
    asks for success (the button sprang back) is still in the order."""
    from maniskill_dda.tasks.rlbench.push_buttons import PRESS_THRESHOLD

    env, _ = env_cache("RLB-PushButtons-v1", success_every_step=False, reward_mode="none")  # as the evaluator
    env.reset(seed=EVAL_SEED_START)
    base = env.unwrapped
    wrong = base.target_buttons[-1]  # pressed first, it breaks a sequence of two or more
    assert len(base.target_buttons) >= 2
    joint = base.buttons[wrong].active_joints[0]
    hold = base.agent.robot.get_qpos()[0, :8].numpy()
    for target in (-1.3 * PRESS_THRESHOLD, 0.0):  # the spring's rest point pushed down, then let go
        joint.set_drive_target(np.full((1, 1), target, dtype=np.float32))
        for _ in range(20):
            env.step(hold)
    assert base.button_depth(wrong) < PRESS_THRESHOLD / 2  # the spring let it go
    assert base.press_history == [wrong]
    assert not bool(base.evaluate()["success"][0])


# ---------------------------------------------------------------- resume
class _CountingOracle(OraclePolicy):
    """The oracle, counting episodes; raises KeyboardInterrupt in episode `interrupt_at` (a killed run)."""

    def __init__(self, interrupt_at: int | None = None):
        super().__init__()  # the oracle's own default config
        self.episodes, self.interrupt_at = 0, interrupt_at

    def attach_env(self, env, executor):
        super().attach_env(env, executor)
        self.episodes += 1
        if self.episodes == self.interrupt_at:
            raise KeyboardInterrupt


def test_resume_skips_finished_episodes(tmp_path):
    out = tmp_path / "r.json"
    with pytest.raises(KeyboardInterrupt):
        evaluate(_CountingOracle(interrupt_at=2), [CHEAP_TASK], episodes=3, seed=5, out_json=out)
    first = validate_result(out)
    assert [e["seed"] for e in first["episodes"]] == [EVAL_SEED_START + 5]
    policy = _CountingOracle()
    second = evaluate(policy, [CHEAP_TASK], episodes=3, seed=5, out_json=out)
    assert [e["seed"] for e in second["episodes"]] == [EVAL_SEED_START + 5 + i for i in range(3)]
    assert second["episodes"][0] == first["episodes"][0]  # kept, not rerun
    assert policy.episodes == 2  # only the two missing episodes ran
    assert second["summary"]["tasks"][CHEAP_TASK]["episodes"] == 3
    again = _CountingOracle()
    evaluate(again, [CHEAP_TASK], episodes=3, seed=5, out_json=out)
    assert again.episodes == 0
    with pytest.raises(ValueError, match="different evaluation.*depth_noise"):
        evaluate(make_policy("oracle"), [CHEAP_TASK], episodes=3, seed=5, out_json=out, depth_noise=0.01)
    with pytest.raises(ValueError, match="different evaluation.*policy config.*action_mode"):
        evaluate(make_policy("oracle", "trajectory"), [CHEAP_TASK], episodes=3, seed=5, out_json=out)


def test_resume_on_another_platform_is_refused_and_names_both(tmp_path):
    """Outcomes are reproducible per platform: episodes from two kernel sets never share one result unmarked."""
    out = tmp_path / "r.json"
    evaluate(_CountingOracle(), [CHEAP_TASK], episodes=1, seed=5, out_json=out)
    data = json.loads(out.read_text())
    mine = data["provenance"]["platform"]["torch_cpu_capability"]
    data["provenance"]["platform"]["torch_cpu_capability"] = "AVX2" if mine != "AVX2" else "AVX512"
    out.write_text(json.dumps(data))
    moved = rf"platform \(torch_cpu_capability: '(AVX2|AVX512)' vs '{mine}'\).*mdda merge"
    with pytest.raises(ValueError, match=moved):
        evaluate(_CountingOracle(), [CHEAP_TASK], episodes=2, seed=5, out_json=out)
    del data["provenance"]["platform"]["torch_cpu_capability"]  # a result from before the kernels were recorded
    out.write_text(json.dumps(data))
    assert len(evaluate(_CountingOracle(), [CHEAP_TASK], episodes=2, seed=5, out_json=out)["episodes"]) == 2


# ---------------------------------------------------------------- crashes inside episodes
@dataclass
class _ProbeConfig(PolicyConfig):
    name: ClassVar[str] = "test-probe"
    cameras: tuple[str, ...] = ("front",)
    image_size: int = 32
    nhist: int = 2
    behaviour: str = "nan"


class _ProbePolicy(Policy):
    """Needs cameras; 'nan' returns a keypose with NaN, 'look' records what it saw and stops."""

    trainable = False

    def __init__(self, config=None, stats=None):
        super().__init__(config or _ProbeConfig(), stats)
        self.seen = []
        self.layer = torch.nn.Linear(1, 1)

    def reset(self):
        self.calls = 0

    def act(self, obs):
        self.seen.append(obs)
        if self.config.behaviour == "random":  # a stochastic policy drawing from torch's global RNG
            self.calls = getattr(self, "calls", 0) + 1
            if self.calls > 3:
                return None
            offset = 0.05 * torch.randn(3).numpy()
            return Keypose(np.array([0.1, 0.0, 0.25]) + offset, np.array([0.0, 1.0, 0.0, 0.0]), True)
        if self.config.behaviour == "nan":
            return Keypose(np.array([np.nan, 0.0, 0.2]), np.array([0.0, 1.0, 0.0, 0.0]), True)
        return None


register_policy(_ProbeConfig)(_ProbePolicy)


def test_nan_action_is_recorded_and_the_run_goes_on(tmp_path):
    out = tmp_path / "nan.json"
    result = evaluate(_ProbePolicy(), [CHEAP_TASK], episodes=2, seed=0, out_json=out)
    validate_result(out)
    assert len(result["episodes"]) == 2
    for ep in result["episodes"]:
        assert not ep["success"] and ep["ended_by"] == "exception"
        assert "non-finite" in ep["error"] and ep["failures"][-1]["reason"] == "exception"


def test_stochastic_policy_episodes_depend_on_their_seed_only(tmp_path):
    def final_errors(result):
        return {e["seed"]: [s["position_error"] for s in e["steps"]] for e in result["episodes"]}

    cfg = _ProbeConfig(behaviour="random")
    torch.manual_seed(123)
    both = evaluate(_ProbePolicy(cfg), [CHEAP_TASK], episodes=2, seed=0, out_json=tmp_path / "a.json")
    torch.randn(1000)  # a different global RNG state, and the second episode run on its own
    second = evaluate(_ProbePolicy(cfg), [CHEAP_TASK], episodes=1, seed=1, out_json=tmp_path / "b.json")
    a, b = final_errors(both), final_errors(second)
    assert b[EVAL_SEED_START + 1] == a[EVAL_SEED_START + 1]
    assert a[EVAL_SEED_START] != a[EVAL_SEED_START + 1]  # the noise really differs between seeds


def test_nan_observation_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    real = ev.render_observation

    def poisoned(base, proprio, with_cameras):
        obs = real(base, proprio, with_cameras)
        obs.cameras["front"].xyz[0, 0, 0] = np.nan
        return obs

    monkeypatch.setattr(ev, "render_observation", poisoned)
    policy = _ProbePolicy(_ProbeConfig(behaviour="look"))
    result = evaluate(policy, [CHEAP_TASK], episodes=2, seed=0, out_json=tmp_path / "nanobs.json")
    assert len(result["episodes"]) == 2 and not policy.seen
    for ep in result["episodes"]:
        assert ep["ended_by"] == "exception" and "non-finite values in 'xyz'" in ep["error"]


def test_camera_policy_gets_cameras_history_and_noisy_depth(tmp_path):
    clean = _ProbePolicy(_ProbeConfig(behaviour="look"))
    evaluate(clean, [CHEAP_TASK], episodes=1, seed=0, out_json=tmp_path / "clean.json")
    noisy = _ProbePolicy(_ProbeConfig(behaviour="look"))
    result = evaluate(noisy, [CHEAP_TASK], episodes=1, seed=0, out_json=tmp_path / "noisy.json", depth_noise=0.01)
    a, b = clean.seen[0], noisy.seen[0]
    assert a.cameras["front"].xyz.shape == (32, 32, 3) and a.proprio.shape == (2, 8)
    diff = b.cameras["front"].xyz - a.cameras["front"].xyz
    assert 0.007 < diff.std() < 0.013 and abs(diff.mean()) < 0.002
    assert result["episodes"][0]["ended_by"] == "policy_done"
    assert result["settings"]["depth_noise"] == 0.01


# ---------------------------------------------------------------- bad input
def test_missing_checkpoint_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(ValueError, match="checkpoint folder not found"):
        evaluate(tmp_path / "no-such-run", [CHEAP_TASK], episodes=1, seed=0, out_json=tmp_path / "x.json")
    with pytest.raises(SystemExit) as e:
        cli_main(["eval", "--checkpoint", str(tmp_path / "no-such-run"), "--task", CHEAP_TASK,
                  "--out", str(tmp_path / "x.json")])
    assert e.value.code == 2 and "checkpoint folder not found" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_checkpoint_for_other_tasks_or_cameras_is_a_clear_error(tmp_path):
    from maniskill_dda.policies.checkpoint import save_checkpoint

    stats = DatasetStats([-1, -1, 0], [1, 1, 1], cameras=["front"], image_size=32, tasks=["RLB-OpenDrawer-v1"])
    save_checkpoint(tmp_path / "run" / "best", _ProbePolicy(), stats)
    with pytest.raises(ValueError, match=r"not trained on \['RLB-SlideBlock-v1'\]"):
        evaluate(tmp_path / "run", [CHEAP_TASK], episodes=1, seed=0, out_json=tmp_path / "x.json")
    save_checkpoint(tmp_path / "run2" / "best", _ProbePolicy(_ProbeConfig(cameras=("front", "wrist"))),
                    DatasetStats([-1, -1, 0], [1, 1, 1], cameras=["front"], tasks=[CHEAP_TASK]))
    with pytest.raises(ValueError, match=r"camera\(s\) \['wrist'\] that its training data lacks"):
        evaluate(tmp_path / "run2", [CHEAP_TASK], episodes=1, seed=0, out_json=tmp_path / "x.json")


def test_a_moved_study_folder_still_names_its_checkpoint_resumes_and_merges(tmp_path):
    """A result names its checkpoint relative to its own folder, so a cloned repository or a copied
    sweep folder keeps pointing at its weights: resuming there works, another checkpoint is refused,
    and shards that name the same weights from other folders merge."""
    import shutil

    from maniskill_dda.evaluation import checkpoint_reference, merge_results, resolve_checkpoint
    from maniskill_dda.policies.checkpoint import save_checkpoint

    stats = DatasetStats([-1, -1, 0], [1, 1, 1], cameras=["front"], image_size=32, tasks=[CHEAP_TASK])
    study = tmp_path / "study"
    save_checkpoint(study / "ckpt" / "best", _ProbePolicy(_ProbeConfig(behaviour="look")), stats)
    save_checkpoint(study / "other" / "best", _ProbePolicy(_ProbeConfig(behaviour="look")), stats)
    first = evaluate(study / "ckpt", [CHEAP_TASK], episodes=1, seed=0, out_json=study / "results" / "r.json")
    assert first["policy"]["checkpoint"] == "../ckpt"
    assert resolve_checkpoint("../ckpt", study / "results" / "r.json") == (study / "ckpt").resolve()

    moved = tmp_path / "moved"
    shutil.move(study, moved)
    out = moved / "results" / "r.json"
    resumed = evaluate(moved / "ckpt", [CHEAP_TASK], episodes=2, seed=0, out_json=out)
    assert resumed["episodes"][0] == first["episodes"][0] and len(resumed["episodes"]) == 2
    assert resolve_checkpoint(resumed["policy"]["checkpoint"], out) == (moved / "ckpt").resolve()
    with pytest.raises(ValueError, match="different evaluation.*checkpoint"):
        evaluate(moved / "other", [CHEAP_TASK], episodes=2, seed=0, out_json=out)

    shard = moved / "elsewhere" / "deeper" / "s.json"
    assert evaluate(moved / "ckpt", [CHEAP_TASK], episodes=1, seed=2, out_json=shard)["policy"]["checkpoint"] \
        == "../../ckpt"
    merged = merge_results([out, shard], moved / "merged.json")
    assert merged["policy"]["checkpoint"] == "ckpt" and merged["settings"]["episodes"] == 3
    other = evaluate(moved / "other", [CHEAP_TASK], episodes=1, seed=2, out_json=moved / "o.json")
    assert other["policy"]["checkpoint"] == "other"
    with pytest.raises(ValueError, match="another policy or checkpoint"):
        merge_results([out, moved / "o.json"], moved / "x.json")
    # without a shared parent folder below the root there is no portable relative path
    assert checkpoint_reference(moved / "ckpt", "/no-such-top-folder/r.json") == (moved / "ckpt").resolve().as_posix()


def test_bad_arguments_are_clear_errors(tmp_path):
    out = tmp_path / "x.json"
    with pytest.raises(ValueError, match="unknown task"):
        evaluate(make_policy("oracle"), ["RLB-Nope-v1"], 1, 0, out)
    with pytest.raises(ValueError, match="no diffusion sampler"):
        evaluate(make_policy("oracle"), [CHEAP_TASK], 1, 0, out, sampler="ddim", sampler_steps=10)
    with pytest.raises(ValueError, match="--seed must be >= 0"):
        evaluate(make_policy("oracle"), [CHEAP_TASK], 1, -1, out)
    from maniskill_dda.cli import eval_

    with pytest.raises(ValueError, match="give --checkpoint RUN .* or --policy NAME"):
        eval_(task=(CHEAP_TASK,), out=out)
    # --policy beside --checkpoint must name the checkpoint's own policy
    committed = Path(__file__).resolve().parents[1] / "leaderboard" / "checkpoints" / "dp3_cpu_foundation"
    from maniskill_dda.cli import _check_checkpoint_policy

    assert _check_checkpoint_policy(committed, "dp3") is None  # the matching name is accepted
    with pytest.raises(ValueError, match=r"holds a 'dp3' policy, not '3dda': drop --policy"):
        eval_(task=(CHEAP_TASK,), out=out, checkpoint=committed, policy="3dda")
    with pytest.raises(ValueError, match="--preset applies to --policy alone"):
        eval_(task=(CHEAP_TASK,), out=out, checkpoint=committed, preset="cpu")
    with pytest.raises(ValueError, match="checkpoint folder not found"):
        eval_(task=(CHEAP_TASK,), out=out, checkpoint=tmp_path / "nope", policy="dp3")
    assert not out.exists()


# ---------------------------------------------------------------- CLI + video
def test_cli_eval_with_video(tmp_path, capsys):
    import imageio.v2 as imageio

    out, videos = tmp_path / "cli.json", tmp_path / "videos"
    cli_main(["eval", "--policy", "oracle", "--task", "RLB-TurnTap-v1", "--episodes", "1", "--seed", "3",
              "--out", str(out), "--video", str(videos)])
    assert "RLB-TurnTap-v1" in capsys.readouterr().out
    data = validate_result(out)
    ep = data["episodes"][0]
    assert ep["seed"] == EVAL_SEED_START + 3 and ep["success"]
    frames = imageio.mimread(ep["video"])
    assert len(frames) > 10 and frames[0].shape == (384, 384, 3)
    # the held last frame shows the outcome (green) on its own lines, above the yellow prediction counter
    last = np.asarray(frames[-1]).astype(int)
    r, g, b = last[..., 0], last[..., 1], last[..., 2]
    green_rows = np.nonzero(((g > 180) & (r < 110) & (b < 110)).any(axis=1))[0]
    yellow_rows = np.nonzero(((r > 180) & (g > 180) & (b < 110)).any(axis=1))[0]
    assert len(green_rows) and len(yellow_rows) and green_rows.max() < yellow_rows.min()
    assert ep["timings"]["video_s"] > 0
    assert json.loads(out.read_text())["settings"]["video_dir"] == str(videos)


def test_merged_shards_equal_the_single_run(oracle_result, tmp_path):
    from maniskill_dda.evaluation import merge_results

    out, result = oracle_result
    full = json.loads(out.read_text())
    first_task, *others = full["settings"]["tasks"]

    def shard(name, tasks, seeds):
        part = copy.deepcopy(full)
        part["episodes"] = [e for e in full["episodes"] if e["task"] in tasks and e["seed"] in seeds]
        part["settings"]["tasks"] = list(tasks)
        part["summary"] = summarize(part["episodes"])
        path = tmp_path / f"{name}.json"
        path.write_text(json.dumps(part))
        return path

    start = full["settings"]["seed_start"]
    # the first task's two episodes in two shards (by seed), the other tasks in a third
    paths = [shard("a", [first_task], {start}), shard("b", [first_task], {start + 1}),
             shard("c", others, {start, start + 1})]
    merged = merge_results(paths, tmp_path / "merged.json")
    assert merged["episodes"] == full["episodes"] and merged["summary"] == full["summary"]
    assert merged["settings"] == full["settings"] and json.loads((tmp_path / "merged.json").read_text()) == merged
    with pytest.raises(ValueError, match="is in both"):
        merge_results([paths[0], paths[0]], tmp_path / "x.json")
    with pytest.raises(ValueError, match="do not have the episode seeds"):
        merge_results([paths[0], paths[2]], tmp_path / "x.json")
    env_d = json.loads(paths[1].read_text())
    env_d["settings"]["env_kwargs"] = {"env_variant": "D"}  # another environment: not the same evaluation
    (tmp_path / "env_d.json").write_text(json.dumps(env_d))
    with pytest.raises(ValueError, match="env_kwargs"):
        merge_results([paths[0], tmp_path / "env_d.json", paths[2]], tmp_path / "x.json")
    other = json.loads(paths[1].read_text())
    other["provenance"]["git_commit"] = "0" * 40
    paths[1].write_text(json.dumps(other))
    with pytest.raises(ValueError, match="rerun one of them at the same commit"):
        merge_results(paths, tmp_path / "x.json")
    other["provenance"]["platform"] = {**full["provenance"]["platform"], "torch_cpu_capability": "AVX2-elsewhere"}
    paths[1].write_text(json.dumps(other))
    mixed = merge_results(paths, tmp_path / "mixed.json", allow_mixed_commits=True)
    assert mixed["episodes"] == full["episodes"] and "0" * 40 in mixed["provenance"]["merged_commits"]
    assert [p["torch_cpu_capability"] for p in mixed["provenance"]["merged_platforms"]] == [
        full["provenance"]["platform"]["torch_cpu_capability"], "AVX2-elsewhere",
        full["provenance"]["platform"]["torch_cpu_capability"]]  # each shard's kernels, in shard order
    other["policy"]["checkpoint"] = "/elsewhere"
    paths[1].write_text(json.dumps(other))
    with pytest.raises(ValueError, match="another policy or checkpoint"):
        merge_results(paths, tmp_path / "x.json")
