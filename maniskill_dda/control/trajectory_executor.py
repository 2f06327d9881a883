"""Follow an end-effector `Trajectory`: IK along the poses, TOPPRA timing, `pd_joint_pos` targets.

The whole trajectory is solved before anything moves:
1. consecutive duplicate poses are dropped (a gripper change is kept as its own waypoint);
2. IK along the poses, each solve warm-started from the previous solution
   (`PandaIK.solve(..., restarts=False)`); only the first pose may fall back to the fixed
   restart bank, since later restarts would jump to another IK branch mid-path;
3. the joint path is split where the gripper state changes, and each piece is
   time-parameterised with TOPPRA under the Panda's velocity and acceleration limits
   (`control.timing.time_parameterize`, which also drops duplicate joint waypoints so the
   path parameter strictly increases, and sends a piece that barely moves, such as a gripper
   change where the arm already is, as one target);
4. the pieces are sampled at the control frequency and sent as `pd_joint_pos` targets; at
   the waypoint where the gripper state changes, and at the end, the arm settles on the
   waypoint's joint target (`KeyposeExecutor.settle`: the PD-controlled arm lags the plan
   by ~1 cm) and holds it while the gripper actuates.
An IK failure or TOPPRA returning None is an `ExecutionOutcome` with `failure` set and the
robot untouched, never an exception.

Trajectories are in the world frame here; converting a trajectory relative to the current
gripper pose into world poses is the policy's job.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from maniskill_dda.actions import Trajectory
from maniskill_dda.control.keypose_executor import GRIPPER_CLOSED, GRIPPER_OPEN, ExecutionOutcome, KeyposeExecutor
from maniskill_dda.control.timing import time_parameterize
from maniskill_dda.geometry import quat_angle


def dedupe_poses(traj: Trajectory, pos_tol: float = 1e-4, rot_tol: float = 1e-3) -> list[int]:
    """Indices of the waypoints to keep: a waypoint equal to the previous kept one in pose and
    gripper state is dropped; one that only changes the gripper is kept."""
    keep = [0] if len(traj) else []
    for i in range(1, len(traj)):
        j = keep[-1]
        same_pose = (np.linalg.norm(traj.positions[i] - traj.positions[j]) < pos_tol
                     and quat_angle(traj.quats[i], traj.quats[j]) < rot_tol)
        if not (same_pose and traj.gripper_open[i] == traj.gripper_open[j]):
            keep.append(i)
    return keep


class TrajectoryExecutor:
    """Executes `Trajectory`s on a ManiSkill Panda env controlled with `pd_joint_pos`.

    It shares the planner model, IK and stepping of a `KeyposeExecutor` (pass one to reuse
    its planner; otherwise one is built), with its own TOPPRA limit fractions.
    """

    def __init__(
        self,
        env: gym.Env,
        velocity_fraction: float = 0.5,
        acceleration_fraction: float = 0.5,
        keypose_executor: KeyposeExecutor | None = None,
        reach_tolerance: float = 0.01,
    ) -> None:
        self.kp = keypose_executor if keypose_executor is not None else KeyposeExecutor(env)
        self.env = env
        self.base = env.unwrapped
        self.velocity_fraction = velocity_fraction
        self.acceleration_fraction = acceleration_fraction
        self.reach_tolerance = reach_tolerance

    def reset(self) -> None:
        """Start of an episode (delegates to the shared keypose executor)."""
        self.kp.reset()

    # ------------------------------------------------------------------ planning
    def solve_path(self, traj: Trajectory) -> tuple[np.ndarray | None, list[int], str]:
        """Joint solutions (K, 9) of the kept waypoints, their trajectory indices, and a failure detail."""
        keep = dedupe_poses(traj)
        q = self.kp.qpos()
        solutions = []
        for n, i in enumerate(keep):
            pose = np.concatenate([traj.positions[i], traj.quats[i]])
            nxt = self.kp.ik.solve(pose, q, restarts=False)
            if nxt is None and n == 0:
                nxt = self.kp.ik.solve(pose, q, restarts=True)
            if nxt is None:
                return None, keep, f"IK failed at waypoint {i} of {len(traj)} (position {np.round(pose[:3], 3)})"
            solutions.append(nxt)
            q = nxt
        return np.asarray(solutions), keep, ""

    def plan(self, traj: Trajectory) -> tuple[list[tuple[np.ndarray, bool | None]] | None, str, str]:
        """Timed pieces [(joint samples (T, 7), gripper state to set after it or None)], failure kind, detail."""
        if len(traj) == 0:
            return None, "planning_failed", "empty trajectory"
        solutions, keep, detail = self.solve_path(traj)
        if solutions is None:
            return None, "ik_failed", detail
        dt = self.base.control_timestep
        gripper = traj.gripper_open[keep]
        current_open = self.kp.gripper_command > 0
        pieces: list[tuple[np.ndarray, bool | None]] = []
        start = self.kp.qpos()[:7]
        segment = [start]
        for n in range(len(keep)):
            segment.append(solutions[n, :7])
            if bool(gripper[n]) != current_open:  # the gripper changes at this waypoint
                pieces.append((np.asarray(segment), bool(gripper[n])))
                current_open = bool(gripper[n])
                segment = [solutions[n, :7]]
        if len(segment) > 1 or not pieces:
            pieces.append((np.asarray(segment), None))
        timed = []
        for path, grip in pieces:
            samples = time_parameterize(path, dt, self.velocity_fraction, self.acceleration_fraction)
            if samples is None:
                return None, "planning_failed", f"TOPPRA found no parameterisation of a {len(path)}-waypoint path"
            timed.append((samples, grip))
        return timed, "", ""

    # ------------------------------------------------------------------ execution
    def execute(self, traj: Trajectory) -> ExecutionOutcome:
        """Follow `traj`; the outcome compares the final TCP pose with the last waypoint."""
        target = (np.concatenate([traj.positions[-1], traj.quats[-1]]) if len(traj)
                  else self.kp.tcp_pose())
        try:
            timed, kind, detail = self.plan(traj)
        except (RuntimeError, ValueError, np.linalg.LinAlgError) as e:  # numerical trouble inside IK/TOPPRA
            timed, kind, detail = None, "planning_failed", f"{type(e).__name__}: {e}"
        if timed is None:
            return self._outcome(target, failure=kind, detail=detail)
        steps = 0
        for samples, grip in timed:
            for q in samples:
                self.kp._step(q)
            steps += len(samples)
            if grip is not None:
                steps += self._actuate_gripper(grip, samples[-1])
        if timed[-1][1] is None:
            steps += self.kp.settle(timed[-1][0][-1])
        return self._outcome(target, planner="toppra", steps=steps)

    def _actuate_gripper(self, open_: bool, hold: np.ndarray) -> int:
        """Settle on the waypoint's joint target (the PD arm lags the plan), then open/close holding it."""
        n = self.kp.settle(hold)
        self.kp.gripper_command = GRIPPER_OPEN if open_ else GRIPPER_CLOSED
        for _ in range(self.kp.gripper_steps):
            self.kp._step(hold)
        return n + self.kp.gripper_steps

    def _outcome(self, target: np.ndarray, failure: str | None = None, **kw) -> ExecutionOutcome:
        tcp = self.kp.tcp_pose()
        pos_err = float(np.linalg.norm(tcp[:3] - target[:3]))
        rot_err = float(quat_angle(tcp[3:], target[3:]))
        if failure is None and pos_err > self.reach_tolerance:
            failure = "not_reached"
        return ExecutionOutcome(reached=failure is None, position_error=pos_err, rotation_error=rot_err,
                                failure=failure, **kw)
