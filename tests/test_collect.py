"""Demo collection: ManiSkill trajectory format, replay with ManiSkill's own tool, annotations, bad input."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import EVERY_TASK_ID, TASK_IDS

from maniskill_dda.data.collect import CollectRequest, collect_task
from maniskill_dda.data.observation_store import read_observation

XDIST_GROUP_BY = "task"  # a task's demo is collected once, by the worker that tests it (conftest)


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """demos(task) -> (folder, collection summary): one demo of the task, collected on first use."""
    out = tmp_path_factory.mktemp("demos")
    summaries = {}

    def get(task: str):
        if task not in summaries:
            req = CollectRequest(task=task, episodes=1, seed=200, cameras=("front", "wrist"), image_size=64)
            summaries[task] = collect_task(req, out, progress=False)
        return out, summaries[task]

    return get


@pytest.mark.parametrize("task", TASK_IDS)
def test_demo_files_and_annotations(task, demos):
    out, summary = demos(task)
    folder = out / task
    assert sorted(p.name for p in folder.iterdir()) == [
        "annotations.json", "observations.h5", "summary.json", "trajectory.h5", "trajectory.json"]
    assert summary["succeeded"] == 1 and summary["attempted"] >= 1 and summary["seconds_per_demo"] > 0
    meta = json.loads((folder / "trajectory.json").read_text())
    assert meta["env_info"]["env_id"] == f"maniskill_dda.tasks:{task}"  # gymnasium imports the module first
    ep = meta["episodes"][0]
    assert ep["episode_seed"] == ep["reset_kwargs"]["seed"] and ep["control_mode"] == "pd_joint_pos"
    ann = json.loads((folder / "annotations.json").read_text())["episodes"][0]
    assert ann["episode_seed"] == ep["episode_seed"]
    assert ann["instruction"] and len(ann["keyposes"]) == len(ann["keypose_steps"]) >= 1
    with h5py.File(folder / "trajectory.h5") as f:
        actions = f["traj_0"]["actions"][:]
        assert actions.shape == (ep["elapsed_steps"], 8)
        assert ann["keypose_steps"][-1] == len(actions)
    with h5py.File(folder / "observations.h5") as f:
        g = f["traj_0"]
        assert list(g["frame"][:]) == [0, *ann["keypose_steps"]]
        assert g["front"]["rgb"].shape == (len(ann["keypose_steps"]) + 1, 64, 64, 3)
        obs = read_observation(g, 1)
        assert set(obs.cameras) == {"front", "wrist"} and obs.instruction == ann["instruction"]
        # the stored proprio at keypose 0 is (close to) the keypose the expert commanded
        assert np.linalg.norm(obs.ee_position - np.asarray(ann["keyposes"][0][:3])) < 0.03


@pytest.mark.parametrize("task", TASK_IDS)
def test_demo_replays_to_success_with_maniskill_replay_tool(task, demos, tmp_path):
    out, _ = demos(task)
    traj = out / task / "trajectory.h5"
    # run from an unrelated folder: the module-qualified env id must import this package by itself
    proc = subprocess.run(
        [sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(traj),
         "--no-save-traj"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r"Replayed (\d+) episodes, (\d+)/(\d+)", proc.stdout + proc.stderr)
    assert m, (proc.stdout + proc.stderr)[-2000:]
    assert m.group(2) == m.group(3) == "1"


def _mdda(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "maniskill_dda.cli", *args], capture_output=True, text=True,
                          timeout=300, cwd=cwd)


def test_unknown_task_is_a_clear_error(tmp_path):
    proc = _mdda("collect", "--task", "RLB-NoSuchTask-v1", "--demos", "1", "--out", str(tmp_path / "o"))
    assert proc.returncode != 0
    assert "unknown task 'RLB-NoSuchTask-v1'" in proc.stderr and "mdda tasks" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_unknown_camera_is_a_clear_error(tmp_path):
    proc = _mdda("collect", "--task", TASK_IDS[0], "--demos", "1", "--out", str(tmp_path / "o"),
                 "--cameras", "front", "ceiling")
    assert proc.returncode != 0 and "unknown camera" in proc.stderr and "left_shoulder" in proc.stderr
    assert not (tmp_path / "o").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write anywhere; covered by the file-as-directory case")
def test_unwritable_output_directory(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    proc = _mdda("collect", "--task", TASK_IDS[0], "--demos", "1", "--out", str(locked / "o"))
    assert proc.returncode != 0 and "cannot be written" in proc.stderr


def test_output_path_that_is_a_file(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    proc = _mdda("collect", "--task", TASK_IDS[0], "--demos", "1", "--out", str(blocker / "o"))
    assert proc.returncode != 0 and "cannot be written" in proc.stderr and "--out" in proc.stderr
    assert blocker.read_text() == "not a directory"


def test_existing_output_is_not_overwritten(tmp_path):
    (tmp_path / TASK_IDS[0]).mkdir()
    (tmp_path / TASK_IDS[0] / "keep.txt").write_text("precious")
    proc = _mdda("collect", "--task", TASK_IDS[0], "--demos", "1", "--out", str(tmp_path))
    assert proc.returncode != 0 and "--overwrite" in proc.stderr
    assert (tmp_path / TASK_IDS[0] / "keep.txt").read_text() == "precious"


def _collect_interrupted(out, monkeypatch) -> None:
    """Collect one demo into `out` with an expert that is interrupted (Ctrl-C) at once."""
    from maniskill_dda.data import collect as collect_mod

    def boom(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(collect_mod, "run_expert", boom)
    with pytest.raises(KeyboardInterrupt):
        collect_task(CollectRequest(task=TASK_IDS[0], episodes=1, cameras=("front",), image_size=32), out,
                     progress=False)


def test_interrupted_collection_leaves_nothing(tmp_path, monkeypatch):
    _collect_interrupted(tmp_path, monkeypatch)
    assert list(tmp_path.iterdir()) == []


def test_a_crash_in_one_attempt_is_recorded_and_the_collection_goes_on(tmp_path, monkeypatch):
    from maniskill_dda.data import collect as collect_mod

    real, calls = collect_mod.run_expert, []

    def crash_once(*a, **k):
        calls.append(1)
        if len(calls) == 1:
            raise RuntimeError("planner segfault stand-in")
        return real(*a, **k)

    monkeypatch.setattr(collect_mod, "run_expert", crash_once)
    summary = collect_task(CollectRequest(task=TASK_IDS[0], episodes=1, cameras=("front",), image_size=32), tmp_path,
                           progress=False)
    assert summary["complete"] and summary["succeeded"] == 1 and summary["attempted"] == 2
    (failure,) = summary["failures"]
    assert failure["episode_seed"] == 0 and "exception: RuntimeError: planner segfault stand-in" in failure["reason"]
    meta = json.loads((tmp_path / TASK_IDS[0] / "trajectory.json").read_text())
    assert [e["episode_seed"] for e in meta["episodes"]] == [1]  # only the kept demo is in the trajectory file


def test_a_reset_that_raises_is_recorded_as_that_seeds_failure(tmp_path, monkeypatch, capsys):
    from maniskill_dda.tasks import get_task

    cls = get_task(TASK_IDS[0])
    real = cls._initialize_task

    def no_layout_for_seed_0(self, rng, options):
        if self._episode_seed[0] == 0:
            raise RuntimeError("could not place the objects")
        return real(self, rng, options)

    monkeypatch.setattr(cls, "_initialize_task", no_layout_for_seed_0)
    summary = collect_task(CollectRequest(task=TASK_IDS[0], episodes=1, cameras=("front",), image_size=32), tmp_path,
                           progress=False, log_every=1)
    assert summary["complete"] and summary["attempted"] == 2
    assert f"{TASK_IDS[0]}: 1/1 demos in 2 attempts" in capsys.readouterr().err  # a worker's progress line
    (failure,) = summary["failures"]
    assert failure == {"episode_seed": 0, "reason": "exception: RuntimeError: could not place the objects"}
    meta = json.loads((tmp_path / TASK_IDS[0] / "trajectory.json").read_text())
    assert [e["episode_seed"] for e in meta["episodes"]] == [1]


def test_a_killed_collections_temporary_folder_is_removed_on_the_next_run(tmp_path, monkeypatch):
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".{TASK_IDS[0]}.tmp-{int(gone.stdout)}"  # its process has exited
    alive = tmp_path / f".{TASK_IDS[0]}.tmp-{os.getppid()}"  # a running process's: left alone
    for d in (stale, alive):
        d.mkdir()
        (d / "trajectory.h5").write_bytes(b"partial")

    _collect_interrupted(tmp_path, monkeypatch)
    assert sorted(tmp_path.iterdir()) == [alive]


def test_demo_seeds_stay_out_of_the_evaluation_range(tmp_path):
    proc = _mdda("collect", "--task", TASK_IDS[0], "--demos", "1", "--out", str(tmp_path / "o"),
                 "--seed", "999999")
    assert proc.returncode != 0 and "held out for evaluation" in proc.stderr


def test_tasks_command_lists_every_task_as_json():
    proc = _mdda("tasks", "--json")
    assert proc.returncode == 0, proc.stderr
    rows = json.loads(proc.stdout)
    assert sorted(r["task"] for r in rows) == EVERY_TASK_ID  # every family's
    assert all(r["variations"] >= 1 and r["max_keyposes"] >= 1 for r in rows)
    table = _mdda("tasks")
    assert all(t in table.stdout for t in EVERY_TASK_ID)


def test_the_peract18_listing_totals_rlbenchs_249_variations():
    """PerAct's 18 tasks have 249 RLBench variations, and so do ours (PushButtons is RLBench's 50, v2); the
    extended PushButtons-v1 is listed with RLBench's count beside its own."""
    from maniskill_dda.tasks import get_task
    from maniskill_dda.tasks.suites import get_suite

    lines = _mdda("tasks", "--suite", "peract18").stdout.splitlines()
    assert sum(get_task(t).num_variations for t in get_suite("peract18").tasks) == 249
    assert lines[-1].split()[-1] == "249" and lines[-1].startswith("total (18 tasks)")
    every = _mdda("tasks").stdout.splitlines()
    assert any(line.startswith("benchmark count") and "PushButtons 7240 (theirs 50)" in line for line in every)


def test_cameras_render_only_where_observations_are_stored(tmp_path, monkeypatch):
    from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

    calls = []
    original = RLBenchMirrorEnv._get_obs_sensor_data

    def counting(self, *a, **k):
        calls.append(1)
        return original(self, *a, **k)

    monkeypatch.setattr(RLBenchMirrorEnv, "_get_obs_sensor_data", counting)
    summary = collect_task(CollectRequest(task=TASK_IDS[0], episodes=1, seed=300, cameras=("front",),
                                          image_size=32), tmp_path, progress=False)
    assert summary["succeeded"] == 1
    ann = json.loads((tmp_path / TASK_IDS[0] / "annotations.json").read_text())["episodes"][0]
    stored_frames = len(ann["observation_frames"])
    attempts = summary["attempted"]
    # one render per stored frame (failed attempts render too, but never per physics step)
    assert stored_frames <= len(calls) <= stored_frames * attempts
    assert len(calls) < ann["num_steps"] / 10


def test_a_task_that_fails_is_named_and_the_suite_goes_on_then_resumes(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.data import collect as collect_mod

    tiny = suites.Suite("tiny2", ("RLB-OpenDrawer-v1", "RLB-SlideBlock-v1"), ("front",), 1, "two cheap tasks")
    monkeypatch.setitem(suites.SUITES, "tiny2", tiny)
    real = collect_mod.collect_task

    def first_task_breaks(req, out, progress=True):
        if req.task == "RLB-OpenDrawer-v1":
            raise OSError("disk full")
        return real(req, out, progress)

    monkeypatch.setattr(collect_mod, "collect_task", first_task_breaks)
    with pytest.raises(RuntimeError, match=r"collecting 1 of the 2 tasks of suite 'tiny2' failed "
                                           r"\(RLB-OpenDrawer-v1: OSError: disk full\)\. The 1 finished tasks"):
        collect_mod.collect_suite("tiny2", tmp_path, image_size=32, progress=False)
    assert (tmp_path / "RLB-SlideBlock-v1" / "summary.json").is_file()  # the other task was collected
    monkeypatch.setattr(collect_mod, "collect_task", real)
    done = [s["task"] for s in collect_mod.collect_suite("tiny2", tmp_path, image_size=32, progress=False)]
    assert done == list(tiny.tasks) and (tmp_path / "RLB-OpenDrawer-v1" / "summary.json").is_file()


def test_suite_collection_in_parallel_equals_the_serial_one_and_resumes(tmp_path, monkeypatch):
    from maniskill_dda.tasks import suites

    from maniskill_dda.data.collect import collect_suite

    tiny = suites.Suite("tiny2", ("RLB-OpenDrawer-v1", "RLB-SlideBlock-v1"), ("front",), 1, "two cheap tasks")
    monkeypatch.setitem(suites.SUITES, "tiny2", tiny)
    serial = collect_suite("tiny2", tmp_path / "serial", image_size=32, progress=False)
    parallel = collect_suite("tiny2", tmp_path / "parallel", image_size=32, progress=False, jobs=2)
    assert [s["task"] for s in parallel] == list(tiny.tasks) and all(s["complete"] for s in parallel)
    for task in tiny.tasks:
        a, b = (json.loads((tmp_path / d / task / "annotations.json").read_text()) for d in ("serial", "parallel"))
        assert a["episodes"] == b["episodes"]  # same seeds, same keyposes, whichever process collected them
    # Rerunning finds every task complete and collects nothing.
    monkeypatch.setattr("maniskill_dda.data.collect.collect_task", lambda *a, **k: pytest.fail("collected again"))
    assert [s["task"] for s in collect_suite("tiny2", tmp_path / "parallel", progress=False, image_size=32,
                                             jobs=2)] == list(tiny.tasks)
    assert [(s["seed_first"], s["seed_last"]) for s in serial] == [(s["seed_first"], s["seed_last"]) for s in parallel]


def _same_demos(a, b) -> None:
    """The demo folders `a` and `b` hold the same demos: seeds, keyposes, actions, env states, images."""
    assert json.loads((a / "annotations.json").read_text()) == json.loads((b / "annotations.json").read_text())
    ea, eb = (json.loads((d / "trajectory.json").read_text())["episodes"] for d in (a, b))
    assert ea == eb
    with h5py.File(a / "trajectory.h5") as fa, h5py.File(b / "trajectory.h5") as fb:
        assert sorted(fa) == sorted(fb) == [f"traj_{i}" for i in range(len(ea))]
        for k in fa:
            assert np.array_equal(fa[k]["actions"][:], fb[k]["actions"][:])
    with h5py.File(a / "observations.h5") as fa, h5py.File(b / "observations.h5") as fb:
        assert sorted(fa) == sorted(fb)
        for k in fa:
            assert np.array_equal(fa[k]["front"]["rgb"][:], fb[k]["front"]["rgb"][:])


def test_an_interrupted_collection_resumes_after_its_last_finished_part(tmp_path, monkeypatch):
    from maniskill_dda.data import collect as collect_mod

    task = "RLB-SlideBlock-v1"
    req = CollectRequest(task=task, episodes=3, seed=300, cameras=("front",), image_size=32)
    whole = collect_task(req, tmp_path / "whole", progress=False, part_size=2)
    assert whole["complete"] and whole["parts"] == 2

    out = tmp_path / "resumed"
    parts = out / f".{task}.parts"
    real = collect_mod.run_expert

    def killed_in_the_second_part(*a, **k):
        if (parts / "part-000").is_dir():
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(collect_mod, "run_expert", killed_in_the_second_part)
    with pytest.raises(KeyboardInterrupt):
        collect_task(req, out, progress=False, part_size=2)
    assert sorted(p.name for p in parts.iterdir()) == ["part-000", "request.json"]  # the unfinished part is gone
    assert not (out / task).exists()

    monkeypatch.setattr(collect_mod, "run_expert", real)
    resumed = collect_task(req, out, progress=False, part_size=2)
    assert sorted(p.name for p in out.iterdir()) == [task]  # parts merged, then removed
    keys = ("attempted", "succeeded", "seed_first", "seed_last", "failures", "complete", "parts")
    assert {k: resumed[k] for k in keys} == {k: whole[k] for k in keys}
    _same_demos(out / task, tmp_path / "whole" / task)
    proc = subprocess.run([sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path",
                           str(out / task / "trajectory.h5"), "--no-save-traj"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    m = re.search(r"Replayed (\d+) episodes, (\d+)/(\d+)", proc.stdout + proc.stderr)
    assert proc.returncode == 0 and m and m.group(2) == m.group(3) == "3", (proc.stdout + proc.stderr)[-2000:]


def test_parts_of_another_request_are_discarded_and_a_second_collector_is_refused(tmp_path, capsys):
    from maniskill_dda.data.collect import _resumable_parts
    from maniskill_dda.data.demo_parts import exclusive

    req = CollectRequest(task=TASK_IDS[0], episodes=4, seed=0, cameras=("front",), image_size=32)
    parts = tmp_path / f".{req.task}.parts"
    (parts / "part-000").mkdir(parents=True)
    (parts / "part-000" / "summary.json").write_text(json.dumps({"succeeded": 2}))
    (parts / "request.json").write_text(json.dumps({"task": req.task, "image_size": 64}))
    assert _resumable_parts(parts, req, part_size=2) == []
    assert sorted(p.name for p in parts.iterdir()) == ["request.json"]
    assert json.loads((parts / "request.json").read_text())["image_size"] == 32
    assert "discarding the parts of an earlier collection with other settings" in capsys.readouterr().err

    with exclusive(tmp_path / f".{req.task}.lock", "a test"):
        with pytest.raises(ValueError, match=f"another process is already collecting {req.task}"):
            collect_task(req, tmp_path, progress=False)
    assert (tmp_path / f".{req.task}.lock").exists()  # the holder's lock is not touched
