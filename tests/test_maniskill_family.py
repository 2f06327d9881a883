"""The ManiSkill tabletop family (tasks/maniskill): pins, listing, resets, posed observations, experts, replay."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from maniskill_dda.tasks import TASKS, get_suite
from maniskill_dda.tasks.common.registry import FAMILIES
from maniskill_dda.tasks.maniskill import MANISKILL_TABLETOP_TASKS
from maniskill_dda.tasks.maniskill.pins import TASK_PINS, changed_pins

from maniskill_dda.check_task import (
    check_docstring,
    check_randomised,
    check_unsolved_at_reset,
    check_variations,
    check_wrong_outcome,
)
from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.collect import CollectRequest, collect_task, make_env
from maniskill_dda.data.expert import run_expert
from maniskill_dda.heap import freeze_heap

FAMILY_TASKS = sorted(FAMILIES["maniskill"])
XDIST_GROUP_BY = "task"
IMAGE = 32


@pytest.fixture(scope="module")
def envs():
    """envs(task) -> (env, executor), built once per task: front and wrist cameras at 32 px."""
    freeze_heap()
    cache: dict = {}

    def get(task: str):
        if task not in cache:
            env = make_env(task, ("front", "wrist"), IMAGE, success_every_step=False, reward_mode="none")
            cache[task] = (env, KeyposeExecutor(env))
        return cache[task]

    yield get
    for env, _ in cache.values():
        env.close()


def test_pinned_maniskill_sources_are_unchanged():
    problems = changed_pins(FAMILIES["maniskill"])
    assert not problems, "ManiSkill sources this family runs have moved:\n" + "\n".join(problems)


def test_every_wrapped_task_is_pinned_listed_and_in_the_suite():
    assert set(FAMILY_TASKS) == set(TASK_PINS) == set(MANISKILL_TABLETOP_TASKS)
    assert set(FAMILY_TASKS) <= set(TASKS)  # collected and evaluated like the RLBench mirror's tasks
    suite = get_suite("maniskill_tabletop")
    suite.check_registered()
    assert set(suite.tasks) == set(FAMILY_TASKS) and suite.demos_per_task > 0


def test_mdda_tasks_lists_the_family():
    proc = subprocess.run([sys.executable, "-m", "maniskill_dda.cli", "tasks", "--json"], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = {r["task"]: r for r in json.loads(proc.stdout)}
    for task in FAMILY_TASKS:
        assert task in rows, f"`mdda tasks` does not list {task}"
        assert rows[task]["example_instruction"] == get_task_cls(task).instructions(0)[0]
        assert rows[task]["camera_setups"]["default"] == ["front", "left_shoulder", "right_shoulder", "wrist"]


def get_task_cls(task: str) -> type:
    return FAMILIES["maniskill"][task]


def test_the_robot_is_the_plain_panda():
    with pytest.raises(ValueError, match="plain 'panda' robot"):
        gym.make(FAMILY_TASKS[0], robot_uids="panda_wristcam")


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_reset_is_deterministic_and_success_is_the_tasks_own(task, envs):
    env, _ = envs(task)
    base = env.unwrapped
    env.reset(seed=3)
    first = base.get_state().cpu().numpy()
    instruction = base.instruction
    env.reset(seed=4)
    other = base.get_state().cpu().numpy()
    env.reset(seed=3)
    assert np.array_equal(base.get_state().cpu().numpy(), first)
    assert base.instruction == instruction and instruction in base.instructions(0)
    assert not np.allclose(first, other)
    # success is the wrapped ManiSkill class's own evaluate(), false at the start
    assert type(base).evaluate is base.env_class.evaluate
    assert not bool(base.evaluate()["success"][0])


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_posed_observations_reproject_and_see_the_named_objects(task, envs):
    env, _ = envs(task)
    base = env.unwrapped
    env.reset(seed=5)
    obs = base.posed_observation()
    obs.validate()
    assert set(obs.cameras) == {"front", "wrist"}
    front = obs.cameras["front"]
    assert front.rgb.shape == (IMAGE, IMAGE, 3) and front.xyz.shape == (IMAGE, IMAGE, 3)
    hit = front.depth > 0
    assert hit.mean() > 0.5  # the table fills most of the front view
    # every valid pixel's world point projects back onto that pixel through the camera model
    world2cam = np.linalg.inv(front.cam2world)
    pts = front.xyz[hit].astype(np.float64)
    cam = pts @ world2cam[:3, :3].T + world2cam[:3, 3]
    assert np.all(cam[:, 2] > 0)
    np.testing.assert_allclose(cam[:, 2], front.depth[hit], atol=1e-3)
    uv = cam @ front.intrinsic.T
    uv = uv[:, :2] / uv[:, 2:]
    vs, us = np.nonzero(hit)
    np.testing.assert_allclose(uv, np.stack([us + 0.5, vs + 0.5], axis=1), atol=0.05)
    # world coordinates: ManiSkill's table top is the plane z = 0, and most of the front view is table
    assert np.mean(np.abs(pts[:, 2]) < 0.005) > 0.4
    # the referent the task declares is where the front camera's points say it is
    objects = base.declare_objects()
    referent = base.referent()
    assert referent in objects
    clouds = np.concatenate([v.xyz[v.depth > 0] for v in obs.cameras.values()])
    gap = np.min(np.linalg.norm(clouds[:, None] - objects[referent].points[None], axis=-1))
    assert gap < 0.05, f"no observed point within 5 cm of the {referent} ({gap:.3f} m)"


def test_the_cameras_are_the_rlbench_mirrors(envs):
    env, _ = envs("MS-PushCube-v1")
    env.reset(seed=0)
    ours = env.unwrapped.posed_observation().cameras["front"]
    rlb = make_env("RLB-SlideBlock-v1", ("front",), IMAGE)
    try:
        rlb.reset(seed=0)
        theirs = rlb.unwrapped.posed_observation().cameras["front"]
    finally:
        rlb.close()
    np.testing.assert_allclose(ours.cam2world, theirs.cam2world, atol=1e-6)
    np.testing.assert_allclose(ours.intrinsic, theirs.intrinsic, atol=1e-6)


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_expert_solves_most_seeds(task, envs):
    env, executor = envs(task)
    results = []
    for seed in (20, 21, 22):
        env.reset(seed=seed)
        run = run_expert(env, executor)
        results.append((seed, run.success, run.failure))
        if run.success:
            assert 1 <= len(run.keyposes) <= env.unwrapped.max_keyposes
            assert all(abs(np.linalg.norm(k.quat) - 1) < 1e-6 for k in run.keyposes)
    assert sum(ok for _, ok, _ in results) >= 2, results


@pytest.mark.parametrize("task", FAMILY_TASKS)
def test_the_generic_task_checks_pass(task, envs):
    # what tests/test_tasks_generic.py runs on this repository's own tasks, here on the family's one env per task
    env, _ = envs(task)
    results = [check_docstring(get_task_cls(task)), check_randomised(env, range(3)),
               check_unsolved_at_reset(env, range(3)), check_variations(env, 5), check_wrong_outcome(env, range(3))]
    assert all(r.passed for r in results), [r.line() for r in results if not r.passed]


def test_an_expert_stopped_early_leaves_no_solution_running(envs):
    env, executor = envs("MS-StackCube-v1")
    env.reset(seed=1)
    executor.reset()
    base = env.unwrapped
    base.kinematics, base.joint_state = executor.ik, executor.qpos
    keyposes = base.expert_keyposes()
    executor.execute(next(keyposes))
    run = base._solution_run
    assert run._thread.is_alive()  # waiting for the next hand-over
    keyposes.close()
    assert not run._thread.is_alive()
    # a reset in the middle of a solution ends it too
    keyposes = base.expert_keyposes()
    next(keyposes)
    run = base._solution_run
    env.reset(seed=2)
    assert not run._thread.is_alive()
    run_expert(env, executor)  # the next episode runs a fresh solution to its end
    assert base._solution_run is not run and not base._solution_run._thread.is_alive()


def test_a_collected_demo_replays_with_maniskills_replay_tool(tmp_path):
    task = "MS-PushCube-v1"
    summary = collect_task(CollectRequest(task=task, episodes=1, seed=0, cameras=("front",), image_size=IMAGE),
                           tmp_path, progress=False)
    assert summary["succeeded"] == 1
    ann = json.loads((tmp_path / task / "annotations.json").read_text())["episodes"][0]
    assert ann["instruction"] in get_task_cls(task).instructions(0) and len(ann["keyposes"]) >= 2
    proc = subprocess.run([sys.executable, "-m", "mani_skill.trajectory.replay_trajectory", "--traj-path",
                           str(tmp_path / task / "trajectory.h5"), "--no-save-traj"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    m = re.search(r"Replayed (\d+) episodes, (\d+)/(\d+)", proc.stdout + proc.stderr)
    assert m and m.group(2) == m.group(3) == "1", (proc.stdout + proc.stderr)[-2000:]
