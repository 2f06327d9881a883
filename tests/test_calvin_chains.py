"""CALVIN's chained evaluation: the symbolic chain model, chain metrics, the result schema, the chained
runner (the oracle completes its chains; a failed subtask ends a chain) and the chain table."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from maniskill_dda.tasks.calvin.chains import SymbolicDesk, path_to, sample_chain
from maniskill_dda.tasks.calvin.constants import BLOCK_NAMES
from maniskill_dda.tasks.calvin.subtasks import (
    PUSH_ROOM,
    SUBTASK_NAMES,
    BlockState,
    SceneSnapshot,
    subtask_success,
    valid_subtasks,
)

from maniskill_dda.evaluation import evaluate, make_policy, summarize, validate_result
from maniskill_dda.evaluation.statistics import chain_metrics
from maniskill_dda.policies.base import Policy
from maniskill_dda.report import chain_table, subtask_table, table_rows

TASK = "CALVIN-PlayTable-v1"
OPEN_AT, LEFT_AT = 0.10, 0.10


def _snapshot(drawer: float = 0.0, slider: float = 0.0, led: bool = False, bulb: bool = False,
              room: float = 0.3, lane: tuple[str, ...] = (), **blocks: BlockState) -> SceneSnapshot:
    ys = {"red": -0.1, "blue": 0.0, "pink": 0.1}
    xs = {"red": -0.2, "blue": -0.25, "pink": -0.15}
    state = {n: BlockState((xs[n], ys[n], 0.02), (1.0, 0.0, 0.0, 0.0), "table", room_left=room, room_right=room,
                           over="table", in_drawer_lane=n in lane) for n in BLOCK_NAMES}
    state.update(blocks)
    return SceneSnapshot(drawer, slider, led, bulb, state)


def _sample(snap: SceneSnapshot, seed: int) -> list[str]:
    return sample_chain(snap, np.random.default_rng(seed), valid_subtasks(snap), OPEN_AT, LEFT_AT)


def test_a_block_still_held_just_above_the_desk_starts_the_next_subtask_on_the_desk():
    """A chain's next instruction can come while the hand still holds the block it just rotated, a
    centimetre or two up; the subtasks that move a block from the desk count it as on the desk."""
    held = BlockState((-0.3, 0.38, 0.032), (1.0, 0.0, 0.0, 0.0), None, held=True, over="table")
    start = _snapshot(drawer=0.15, pink=held)
    in_drawer = BlockState((-0.47, 0.37, -0.08), (1.0, 0.0, 0.0, 0.0), "drawer")
    assert subtask_success("push_into_drawer", start, _snapshot(drawer=0.15, pink=in_drawer))
    pushed = BlockState((-0.3, 0.52, 0.016), (1.0, 0.0, 0.0, 0.0), "table")
    assert subtask_success("push_pink_block_left", start, _snapshot(drawer=0.15, pink=pushed))
    lifted = BlockState((-0.3, 0.38, 0.15), (1.0, 0.0, 0.0, 0.0), None, held=True)
    assert subtask_success("lift_pink_block_table", start, _snapshot(drawer=0.15, pink=lifted))
    # but not one held over the drawer: dropping it in is place_in_drawer, not a push
    over_drawer = BlockState((-0.47, 0.37, 0.02), (1.0, 0.0, 0.0, 0.0), None, held=True, over="drawer")
    assert not subtask_success("push_into_drawer", _snapshot(drawer=0.15, pink=over_drawer),
                               _snapshot(drawer=0.15, pink=in_drawer))


# ----------------------------------------------------------------------------- the symbolic model
def test_sampled_chains_are_valid_step_by_step_and_depend_on_the_seed_only():
    snaps = [_snapshot(), _snapshot(drawer=0.15, slider=0.2, led=True), _snapshot(room=0.05, bulb=True),
             _snapshot(lane=("blue",))]
    seen = set()
    for snap in snaps:
        for seed in range(40):
            chain = _sample(snap, seed)
            assert chain == _sample(snap, seed)
            assert len(chain) == 5 and chain[0] in valid_subtasks(snap)
            state = SymbolicDesk.from_snapshot(snap, OPEN_AT, LEFT_AT)
            for name in chain:
                state = state.after(name)
                assert state is not None, f"{name} is not valid where the chain {chain} asks for it"
            seen.update(chain)
    # the walk reaches the subtasks a reset cannot start (placing, lifting from fixtures, unstacking)
    assert {"place_in_drawer", "place_in_slider", "stack_block", "unstack_block", "push_into_drawer"} <= seen
    assert len(seen) >= 29


def test_a_held_block_must_be_put_down_first():
    snap = _snapshot(drawer=0.15, red=BlockState((-0.2, -0.1, 0.12), (1.0, 0.0, 0.0, 0.0), None, held=True))
    state = SymbolicDesk.from_snapshot(snap, OPEN_AT, LEFT_AT)
    allowed = [n for n in SUBTASK_NAMES if state.after(n) is not None]
    assert allowed == ["place_in_slider", "place_in_drawer", "stack_block"]
    assert set(valid_subtasks(snap)) == {"place_in_slider", "place_in_drawer", "stack_block"}


def test_pushes_need_room_and_blocks_where_they_started():
    tight = SymbolicDesk.from_snapshot(_snapshot(room=PUSH_ROOM - 0.01), OPEN_AT, LEFT_AT)
    roomy = SymbolicDesk.from_snapshot(_snapshot(room=PUSH_ROOM + 0.01), OPEN_AT, LEFT_AT)
    assert tight.after("push_red_block_left") is None
    pushed = roomy.after("push_red_block_left")
    assert pushed is not None and pushed.moved
    assert pushed.after("push_blue_block_right") is None  # the model no longer knows the free room
    assert pushed.after("rotate_blue_block_right") is not None


def test_a_block_in_the_shelf_can_be_taken_only_from_the_open_half():
    state = SymbolicDesk.from_snapshot(_snapshot(slider=0.0), OPEN_AT, LEFT_AT).after("lift_pink_block_table")
    state = state.after("place_in_slider")
    assert state.where["pink"] == "slider" and state.shelf_half["pink"] == "left"
    assert state.after("lift_pink_block_slider") is not None
    covered = state.after("move_slider_left")
    assert covered.after("lift_pink_block_slider") is None
    assert covered.after("move_slider_right").after("lift_pink_block_slider") is not None


def test_stacking_hides_which_block_is_where_until_unstacked():
    state = SymbolicDesk.from_snapshot(_snapshot(), OPEN_AT, LEFT_AT).after("lift_blue_block_table")
    stacked = state.after("stack_block")
    assert stacked.base == "red" and stacked.where["blue"] == "top"
    assert all(stacked.after(n) is None for n in SUBTASK_NAMES if "block" in n and n != "unstack_block")
    assert stacked.after("turn_on_led") is not None
    unstacked = stacked.after("unstack_block")
    assert unstacked.base is None and unstacked.where["blue"] == "table" and unstacked.moved


def test_path_to_sets_up_a_subtask_a_reset_cannot_start():
    snap = _snapshot()
    first = valid_subtasks(snap)
    assert path_to(snap, "turn_on_led", first, OPEN_AT, LEFT_AT) == []
    assert path_to(snap, "place_in_drawer", first, OPEN_AT, LEFT_AT) == ["open_drawer", "lift_red_block_table"]
    assert path_to(snap, "lift_blue_block_slider", first, OPEN_AT, LEFT_AT) == [
        "lift_blue_block_table", "place_in_slider"]
    assert path_to(snap, "push_into_drawer", first, OPEN_AT, LEFT_AT) is None  # no block in the drawer's lane
    lane = _snapshot(lane=("red", "blue"))
    assert path_to(lane, "push_into_drawer", valid_subtasks(lane), OPEN_AT, LEFT_AT) == ["open_drawer"]
    # the block pushed in is then the one to lift from the drawer: the one nearest the desk edge
    assert path_to(lane, "lift_blue_block_drawer", valid_subtasks(lane), OPEN_AT, LEFT_AT) == [
        "open_drawer", "push_into_drawer"]


def test_push_into_drawer_takes_the_lane_block_nearest_the_edge_into_an_empty_open_drawer():
    """The chain model's push_into_drawer: only with a block in the drawer's lane, the drawer open and empty, and
    every block where it started; the block nearest the desk edge (lowest x) goes into the drawer."""
    closed = SymbolicDesk.from_snapshot(_snapshot(lane=("red", "blue")), OPEN_AT, LEFT_AT)
    assert closed.lane == ("blue", "red") and closed.after("push_into_drawer") is None
    state = closed.after("open_drawer")
    pushed = state.after("push_into_drawer")
    assert pushed.where == {"red": "table", "blue": "drawer", "pink": "table"} and pushed.moved
    assert pushed.after("push_into_drawer") is None  # the drawer holds one block
    assert pushed.after("lift_blue_block_drawer") is not None
    assert SymbolicDesk.from_snapshot(_snapshot(drawer=0.15), OPEN_AT, LEFT_AT).after("push_into_drawer") is None
    assert state.after("push_red_block_left").after("push_into_drawer") is None  # blocks moved: lane unknown


# ----------------------------------------------------------------------------- metrics, schema, report
def _chain_episode(seed: int, completed: int, length: int = 5) -> dict:
    results = [{"subtask": "turn_on_led", "success": True, "predictions": 3, "env_steps": 80, "ended_by": "success"}
               for _ in range(completed)]
    if completed < length:
        results.append({"subtask": "open_drawer", "success": False, "predictions": 25, "env_steps": 300,
                        "ended_by": "max_keyposes"})
    return {"task": TASK, "episode": seed, "seed": 1_000_000 + seed, "variation": None, "instruction": "x",
            "success": completed == length, "num_predictions": 3 * completed, "failures": [], "steps": [],
            "error": None, "ended_by": "success" if completed == length else "max_keyposes", "video": None,
            "timings": dict.fromkeys(("reset_s", "render_s", "inference_s", "planning_s", "physics_s", "video_s",
                                      "total_s"), 0.1),
            "chain": {"subtasks": ["turn_on_led"] * length, "instructions": ["x"] * length, "completed": completed,
                      "length": length, "max_subtask_steps": 360, "results": results}}


def test_chain_metrics_count_chains_that_reached_each_length():
    eps = [_chain_episode(i, c) for i, c in enumerate([5, 3, 0, 1, 5, 2])]
    m = chain_metrics(eps)
    assert m["success_at"] == pytest.approx([5 / 6, 4 / 6, 3 / 6, 2 / 6, 2 / 6])
    assert m["avg_len"] == pytest.approx(16 / 6) == pytest.approx(sum(m["success_at"]))
    assert all(lo <= p <= hi for p, (lo, hi) in zip(m["success_at"], m["success_at_ci95"], strict=True))
    assert summarize(eps)["tasks"][TASK]["chain"] == m
    # per subtask: given up to each chain's first failure (16 turn_on_led done, 4 open_drawer failed)
    assert m["subtasks"] == {"open_drawer": {"attempts": 4, "successes": 0},
                             "turn_on_led": {"attempts": 16, "successes": 16}}
    assert m["worst_subtask"] == "open_drawer"


def test_the_worst_subtask_is_the_least_successful_and_of_equals_the_most_tried():
    from maniskill_dda.evaluation.statistics import worst_subtask

    counts = {"a": {"attempts": 2, "successes": 1}, "b": {"attempts": 10, "successes": 5},
              "c": {"attempts": 4, "successes": 4}}
    assert worst_subtask(counts) == "b"
    assert worst_subtask({**counts, "d": {"attempts": 1, "successes": 0}}) == "d"
    assert worst_subtask({}) is None


def test_result_schema_checks_chain_records():
    from maniskill_dda.evaluation.schema import schema_errors

    eps = [_chain_episode(0, 5), _chain_episode(1, 2)]
    result = {"kind": "maniskill_dda.eval_result", "schema_version": 1,
              "policy": {"name": "oracle", "preset": "keypose", "config": {"policy": "oracle", "cameras": [],
                                                                             "image_size": 64}, "checkpoint": None},
              "settings": {"tasks": [TASK], "episodes": 2, "seed": 0, "seed_start": 1_000_000, "depth_noise": 0.0,
                           "sampler": None, "steps": None, "reconfigure_each_episode": True,
                           "env_kwargs": {"env_variant": "D"}},
              "provenance": {"maniskill_dda": "x", "git_commit": None}, "created": "t", "updated": "t",
              "episodes": eps, "summary": summarize(eps)}
    assert validate_result(copy.deepcopy(result))
    bad = copy.deepcopy(result)
    bad["episodes"][1]["chain"]["results"][-1]["ended_by"] = "gave_up"
    assert any("gave_up" in e for e in schema_errors(bad))
    # chained episodes stay out of the single-instruction table and fill the chain table
    assert table_rows([result]) == []
    table = chain_table([result])
    assert "env_variant=D" in table
    assert "| 2 | 100.0 | 100.0 | 50.0 | 50.0 | 50.0 | **3.50** (1.50) | open_drawer 0/1 |" in table
    per_subtask = subtask_table([result])
    assert "| open_drawer | 0/1 |" in per_subtask and "| turn_on_led | 7/7 |" in per_subtask


# ----------------------------------------------------------------------------- the chained runner
def test_the_oracle_completes_its_chains_and_a_rerun_does_no_work(tmp_path):
    out = tmp_path / "oracle_chains.json"
    result = evaluate(make_policy("oracle"), [TASK], 2, 0, out, env_kwargs={"env_variant": "D"})
    chains = [e["chain"] for e in result["episodes"]]
    assert [c["completed"] for c in chains] == [5, 5], [c["results"] for c in chains]
    for c in chains:
        assert len(set(c["subtasks"])) >= 2 and all(r["success"] for r in c["results"])
        assert all(r["env_steps"] <= c["max_subtask_steps"] for r in c["results"])
    assert result["summary"]["tasks"][TASK]["chain"]["avg_len"] == 5.0
    # the desk declares its named objects: each step records what the prediction went to
    steps = [s for e in result["episodes"] for s in e["steps"]]
    assert steps and all(s["nearest_object"] is not None for s in steps)
    assert all(e["failure_class"] is None for e in result["episodes"])
    assert result["summary"]["tasks"][TASK]["referent_accuracy"] == 1.0  # the oracle never goes to a distractor
    assert result["settings"]["env_kwargs"] == {"env_variant": "D"}
    platform = result["provenance"]["platform"]  # the same provenance as the single-instruction runner's
    assert platform["cpu"] and platform["renderer"]
    assert platform["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()
    before = out.read_bytes()
    evaluate(make_policy("oracle"), [TASK], 2, 0, out, env_kwargs={"env_variant": "D"})
    assert out.read_bytes() == before
    with pytest.raises(ValueError, match="env_kwargs"):
        evaluate(make_policy("oracle"), [TASK], 2, 0, out, env_kwargs={"env_variant": "A"})


class _GiveUp(Policy):
    """Stops at once: every chain must end at its first subtask."""

    needs_cameras = False

    def act(self, obs):
        return None


class _ToADistractor(Policy):
    """Goes 4 cm above a distractor of the current subtask (privileged, as a test may) three times, then
    stops; stops at once where the subtask names no particular object."""

    needs_cameras = False
    needs_env = True

    def attach_env(self, env, executor):
        self.env, self.calls = env.unwrapped, 0

    def act(self, obs):
        from maniskill_dda.tasks.common.panda_env import REST_DOWN

        from maniskill_dda.actions import Keypose

        self.calls += 1
        distractors = [o for o in self.env.declare_objects().values() if o.role == "distractor"]
        if self.calls > 3 or not distractors:
            return None
        return Keypose(distractors[0].points[0] + [0.0, 0.0, 0.04], REST_DOWN, True)


def test_a_chain_that_goes_to_a_distractor_fails_as_the_wrong_object_at_its_subtask(tmp_path):
    result = validate_result(evaluate(_ToADistractor(make_policy("oracle").config), [TASK], 3, 0, tmp_path / "r.json"))
    classes = []
    for ep in result["episodes"]:
        failed = ep["chain"]["results"][-1]
        named = failed["subtask"] not in ("stack_block", "unstack_block", "push_into_drawer")
        assert not ep["success"] and ep["failure_class"] == failed["failure_class"]
        assert ep["failure_class"] == ("wrong_object" if named else "other"), (failed, ep["steps"])
        classes.append(ep["failure_class"])
    assert "wrong_object" in classes
    assert result["summary"]["tasks"][TASK]["main_failure"] == max(set(classes), key=classes.count)


def test_a_failed_subtask_ends_the_chain(tmp_path):
    policy = _GiveUp(make_policy("oracle").config)
    result = evaluate(policy, [TASK], 1, 3, tmp_path / "r.json")
    (ep,) = result["episodes"]
    assert not ep["success"] and ep["ended_by"] == "policy_done"
    assert ep["failure_class"] == ep["chain"]["results"][0]["failure_class"] == "other"
    assert ep["chain"]["completed"] == 0 and len(ep["chain"]["results"]) == 1
    assert len(ep["chain"]["subtasks"]) == 5 and ep["instruction"] == ep["chain"]["instructions"][0]
    assert result["summary"]["tasks"][TASK]["chain"]["success_at"] == [0.0] * 5


# ----------------------------------------------------------------------------- play demos
@pytest.fixture(scope="module")
def play(tmp_path_factory):
    from maniskill_dda.data.collect_play import collect_play

    out = tmp_path_factory.mktemp("play")
    summary = collect_play(out, "B", 2, seed=3, image_size=32)
    return out / "CALVIN-PlayTable-v1-B", summary


def _replay(traj, cwd) -> tuple[int, int]:
    import re
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(traj),
                           "--no-save-traj"], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r"Replayed (\d+) episodes, (\d+)/(\d+)", proc.stdout + proc.stderr)
    assert m, (proc.stdout + proc.stderr)[-2000:]
    return int(m.group(2)), int(m.group(3))


def test_play_sequence_has_language_segments_in_order(play):
    import json

    folder, summary = play
    assert summary["complete"] and summary["succeeded"] == 2
    ep = json.loads((folder / "annotations.json").read_text())["episodes"][0]
    segments = ep["segments"]
    assert len(segments) == 5
    steps = [0] + [s["done_step"] for s in segments]
    # the episode ends when the keypose during which the last subtask was done ends
    assert steps == sorted(steps) and len(set(steps)) == 6 and steps[-1] <= ep["num_steps"]
    assert all(a["done_step"] == b["start_step"] for a, b in zip(segments, segments[1:], strict=False))
    from maniskill_dda.tasks.calvin.subtasks import get_subtask

    assert all(s["instruction"] in get_subtask(s["subtask"]).instructions for s in segments)
    assert len({s["style"]["speed"] for s in segments}) == 5  # each subtask in its own style
    assert ep["keypose_steps"] == sorted(ep["keypose_steps"])


def test_play_sequence_replays_to_success_and_only_with_its_own_chain(play, tmp_path):
    import json
    import shutil

    folder, _ = play
    assert _replay(folder / "trajectory.h5", tmp_path) == (2, 2)
    # The same actions told to do another chain (its last subtask swapped) must not count as a success.
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(folder / "trajectory.h5", other / "trajectory.h5")
    meta = json.loads((folder / "trajectory.json").read_text())
    meta["episodes"] = meta["episodes"][:1]
    options = meta["episodes"][0]["reset_kwargs"]["options"]
    options["chain"][-1] = "turn_on_led" if options["chain"][-1] != "turn_on_led" else "turn_off_led"
    (other / "trajectory.json").write_text(json.dumps(meta))
    assert _replay(other / "trajectory.h5", tmp_path) == (0, 1)


@pytest.fixture(scope="module")
def play_data(play, tmp_path_factory):
    from maniskill_dda.data.training_set import build_training_set

    data = tmp_path_factory.mktemp("play_data") / "play.h5"
    build_training_set([play[0]], data, traj_len=6, progress=False)
    return data


def _train_and_run_a_chain(policy: str, data, tmp_path) -> dict:
    from maniskill_dda.train import train

    run = tmp_path / "run"
    train(policy, [data], run, preset="calvin_cpu", steps=2, progress=False,
          overrides={"image_size": 32, "batch_size": 2, "val_every": 2})
    result = evaluate(str(run), [TASK], 1, 0, tmp_path / "r.json", env_kwargs={"env_variant": "D"})
    (chain_ep,) = result["episodes"]
    assert chain_ep["error"] is None, chain_ep["error"]
    assert chain_ep["chain"]["results"] and chain_ep["num_predictions"] >= 1
    assert {s["action"] for s in chain_ep["steps"]} == {"trajectory"}
    assert result["policy"]["config"]["mode"] == "trajectory"
    return result


def test_play_demos_train_3dda_in_trajectory_mode_and_it_runs_the_chains_of_env_d(play, play_data, tmp_path):
    """Play demo -> training set (per-segment language) -> 3DDA `calvin_cpu` preset (2 steps) ->
    the chained evaluation on the held-out environment D."""
    import json

    import h5py

    folder, _ = play
    data = play_data
    episodes = json.loads((folder / "annotations.json").read_text())["episodes"]
    with h5py.File(data, "r") as f:
        frames, which = f["samples/frame"][:], f["samples/episode"][:]
        instructions = [s.decode() if isinstance(s, bytes) else str(s) for s in f["samples/instruction"][:]]
        assert f["samples/trajectory"].shape[1:] == (6, 8)
    for frame, e, text in zip(frames, which, instructions, strict=True):
        segments = episodes[e]["segments"]
        seg = next((s for s in segments if s["start_step"] <= frame < s["done_step"]), segments[-1])
        assert text == seg["instruction"]
    assert set(instructions) == {s["instruction"] for ep in episodes for s in ep["segments"]}
    from maniskill_dda.data.keypose_dataset import KeyposeDataset

    assert set(KeyposeDataset(data, "train").stats.instructions) == set(instructions)

    assert _train_and_run_a_chain("3dda", data, tmp_path)["policy"]["config"]["action_space"] == "relative"


def test_dp3_with_language_trains_on_the_same_play_data_and_runs_the_chains(play_data, tmp_path):
    assert _train_and_run_a_chain("dp3", play_data, tmp_path)["policy"]["config"]["traj_len"] == 4


def test_the_calvin_suite_is_listed_and_refuses_collection(tmp_path, capsys):
    import json

    from maniskill_dda.cli import main as cli_main

    cli_main(["tasks", "--suite", "calvin_d", "--json"])
    (row,) = json.loads(capsys.readouterr().out)
    assert row["task"] == TASK and row["variations"] == 34 and row["cameras"] == ["static", "gripper"]
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["collect", "--suite", "calvin_d", "--out", str(tmp_path / "o")])
    assert exit_info.value.code != 0 and "evaluation only" in capsys.readouterr().err


def test_a_play_suite_is_collected_in_resumable_chunks(tmp_path, monkeypatch):
    import json
    from pathlib import Path

    import maniskill_dda.data.collect_play as collect_play_mod
    from maniskill_dda.data.collect import collect_suite, suite_demo_folders

    calls = []

    def fake_collect_play(out, variant, sequences, seed=0, length=5, cameras=(), image_size=84):
        calls.append((Path(out).name, variant, sequences, seed, image_size))
        folder = Path(out) / f"CALVIN-PlayTable-v1-{variant}"
        folder.mkdir(parents=True, exist_ok=True)  # the real one replaces the folder
        summary = {"task": TASK, "env_variant": variant, "complete": True, "succeeded": sequences,
                   "attempted": sequences, "requested": sequences, "seed_first": seed, "image_size": image_size,
                   "seconds_per_sequence": 1.0}
        (folder / "summary.json").write_text(json.dumps(summary))
        return summary

    monkeypatch.setattr(collect_play_mod, "collect_play", fake_collect_play)
    monkeypatch.setattr(collect_play_mod, "PLAY_CHUNK", 2)
    summaries = collect_suite("calvin_abc", tmp_path, episodes=3, progress=False)
    assert calls == [(f"{v}-{k}", v, n, 1000 * k, 84) for v in "ABC" for k, n in ((0, 2), (1, 1))]
    assert [s["env_variant"] for s in summaries] == ["A", "A", "B", "B", "C", "C"]
    calls.clear()
    collect_suite("calvin_abc", tmp_path, episodes=3, progress=False)
    assert calls == []  # every chunk is done
    assert suite_demo_folders("calvin_abc", tmp_path, 3) == [tmp_path / f"{v}-{k}" for v in "ABC" for k in (0, 1)]
    collect_suite("calvin_abc", tmp_path, episodes=4, progress=False)  # one more sequence: only the last chunks
    assert calls == [(f"{v}-1", v, 2, 1000, 84) for v in "ABC"]
