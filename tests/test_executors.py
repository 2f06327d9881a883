"""Executors: the TOPPRA trajectory executor and the (deterministic) keypose executor."""

from __future__ import annotations

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import numpy as np
import pytest

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.control import trajectory_executor as te
from maniskill_dda.control.trajectory_executor import TrajectoryExecutor, dedupe_poses
from maniskill_dda.data.expert import run_expert

TASK = "RLB-SlideBlock-v1"


class _Recorder(gym.Wrapper):
    """Records the TCP position and the gripper command of every step."""

    def __init__(self, env):
        super().__init__(env)
        self.tcp, self.gripper = [], []

    def step(self, action):
        out = self.env.step(action)
        self.tcp.append(self.env.unwrapped.agent.tcp.pose.p[0].numpy().astype(np.float64))
        self.gripper.append(float(action[-1]))
        return out


@pytest.fixture(scope="module")
def rig():
    env = gym.make(TASK, obs_mode="rgb+depth+segmentation", render_every_step=False, cameras=("front",),
                   image_size=32)
    rec = _Recorder(env)
    kp = KeyposeExecutor(rec)
    yield rec, kp, TrajectoryExecutor(rec, keypose_executor=kp)
    env.close()


def _fresh(rig, seed=1_000_000):
    rec, kp, tr = rig
    rec.reset(seed=seed)
    tr.reset()
    rec.tcp.clear()
    rec.gripper.clear()
    return rec, kp, tr


def _line(start, end, quat, n, gripper=None):
    ts = np.linspace(0.0, 1.0, n + 1)[1:]
    positions = start + ts[:, None] * (end - start)
    return Trajectory(positions, np.repeat(quat[None], n, 0), np.ones(n, bool) if gripper is None else gripper)


def _distance_to_segment(p, a, b):
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_trajectory_executor_follows_a_straight_line(rig):
    rec, kp, tr = _fresh(rig)
    tcp = kp.tcp_pose()
    end = tcp[:3] + np.array([0.12, 0.08, -0.10])
    out = tr.execute(_line(tcp[:3], end, tcp[3:], 12))
    assert out.reached and out.failure is None and out.planner == "toppra", out
    assert out.position_error < 0.01
    assert np.linalg.norm(kp.tcp_pose()[:3] - end) < 0.01
    # the TCP stayed near the commanded line the whole way
    assert max(_distance_to_segment(p, tcp[:3], end) for p in rec.tcp) < 0.015


def test_trajectory_gripper_changes_at_its_waypoint(rig):
    rec, kp, tr = _fresh(rig)
    tcp = kp.tcp_pose()
    end = tcp[:3] + np.array([0.0, 0.16, 0.0])
    gripper = np.ones(8, bool)
    gripper[3:] = False  # closes on reaching waypoint 3
    traj = _line(tcp[:3], end, tcp[3:], 8, gripper)
    out = tr.execute(traj)
    assert out.reached, out
    first_closed = rec.gripper.index(-1.0)
    assert np.linalg.norm(rec.tcp[first_closed] - traj.positions[3]) < 0.01
    assert kp.gripper_openness() < 0.2


def test_trajectory_gripper_change_in_place(rig):
    rec, kp, tr = _fresh(rig)
    tcp = kp.tcp_pose()
    out = tr.execute(Trajectory(tcp[None, :3], tcp[None, 3:], [False]))
    assert out.reached and out.position_error < 0.005, out
    assert kp.gripper_openness() < 0.2 and rec.gripper[-1] == -1.0


def test_duplicate_waypoints_are_dropped_but_gripper_changes_kept():
    p = np.zeros((4, 3))
    p[3] = [0.1, 0, 0]
    q = np.tile([1.0, 0, 0, 0], (4, 1))
    assert dedupe_poses(Trajectory(p, q, [True, True, False, False])) == [0, 2, 3]


def test_trajectory_ik_failure_is_an_outcome(rig):
    rec, kp, tr = _fresh(rig)
    q0 = kp.qpos()
    tcp = kp.tcp_pose()
    out = tr.execute(_line(tcp[:3], tcp[:3] + np.array([2.0, 0.0, 0.0]), tcp[3:], 5))
    assert not out.reached and out.failure == "ik_failed" and "waypoint" in out.detail
    assert np.allclose(kp.qpos(), q0, atol=1e-4), "nothing may move when no plan exists"
    assert tr.execute(Trajectory(np.zeros((0, 3)), np.zeros((0, 4)), [])).failure == "planning_failed"


def test_trajectory_toppra_failure_is_an_outcome(rig, monkeypatch):
    rec, kp, tr = _fresh(rig)
    monkeypatch.setattr(te, "time_parameterize", lambda *a, **k: None)
    tcp = kp.tcp_pose()
    out = tr.execute(_line(tcp[:3], tcp[:3] + np.array([0.05, 0.0, 0.0]), tcp[3:], 4))
    assert not out.reached and out.failure == "planning_failed" and "TOPPRA" in out.detail
    assert len(rec.tcp) == 0


def test_keypose_executor_reaches_a_reachable_pose(rig):
    rec, kp, _ = _fresh(rig)
    tcp = kp.tcp_pose()
    target = Keypose(tcp[:3] + np.array([0.10, -0.08, -0.12]), tcp[3:], True)
    out = kp.execute(target)
    assert out.reached and out.position_error < 0.005, out


def test_keypose_executor_long_moves_use_the_deterministic_joint_line(rig):
    rec, kp, _ = _fresh(rig)
    tcp = kp.tcp_pose()
    out = kp.execute(Keypose(tcp[:3] + np.array([0.1, 0.3, 0.0]), tcp[3:], True))
    assert out.reached and out.planner == "joint_line", out


def test_keypose_executor_speed_changes_how_long_a_move_takes(rig):
    steps = {}
    rec, kp, _ = rig
    try:
        for fraction in (0.9, 0.45):
            _fresh(rig)
            kp.set_speed(fraction)
            tcp = kp.tcp_pose()
            out = kp.execute(Keypose(tcp[:3] + np.array([0.10, -0.08, -0.12]), tcp[3:], True))
            assert out.reached, out
            steps[fraction] = out.steps
    finally:
        kp.set_speed(0.9)
    assert steps[0.45] > 1.3 * steps[0.9], steps
    with pytest.raises(ValueError, match="speed fractions"):
        kp.set_speed(0.0)


def test_keypose_executor_unreachable_pose_is_an_outcome(rig):
    rec, kp, _ = _fresh(rig)
    tcp = kp.tcp_pose()
    out = kp.execute(Keypose(tcp[:3] + np.array([2.0, 0.0, 0.0]), tcp[3:], True))
    assert not out.reached and out.failure in ("ik_failed", "planning_failed", "collision"), out


def test_an_unreachable_keypose_solves_its_goal_ik_once_and_fails_the_same_way(rig, monkeypatch):
    rec, kp, _ = _fresh(rig)
    tcp = kp.tcp_pose()
    far = Keypose(tcp[:3] + np.array([2.0, 0.0, 0.0]), tcp[3:], True)  # a long move: joint line, screw, RRT
    real, calls = kp.ik.solve, []

    def counted(target, seed, restarts=True, **kw):
        calls.append(restarts)
        return real(target, seed, restarts=restarts, **kw)

    monkeypatch.setattr(kp.ik, "solve", counted)
    first = kp.execute(far)
    assert not first.reached and first.failure == "ik_failed", first
    assert calls.count(True) == 1  # the joint line's and RRT's goal IK: solved once for the move
    second = kp.execute(far)  # the memo is per move: the next move solves again, and fails alike
    assert calls.count(True) == 2 and (second.failure, second.detail) == (first.failure, first.detail)


def test_keypose_executor_same_seed_same_final_joints():
    # PushButtons makes long moves (formerly RRTConnect). Reconfiguring resets rebuild the
    # PhysX scene, as the evaluator does, so only the executor could differ between runs.
    env = gym.make("RLB-PushButtons-v1", obs_mode="rgb+depth+segmentation", render_every_step=False,
                   cameras=("front",), image_size=32)
    try:
        kp = KeyposeExecutor(env)
        finals, planners = [], []
        for seed in (1_000_000, 1_000_001, 1_000_000):
            env.reset(seed=seed, options={"reconfigure": True})
            run = run_expert(env, kp)
            assert run.success, run.failure
            finals.append(kp.qpos())
            planners += [o.planner for o in run.outcomes]
        assert "joint_line" in planners and "rrt_connect" not in planners
        assert np.array_equal(finals[0], finals[2])
        assert not np.allclose(finals[0], finals[1])
    finally:
        env.close()
