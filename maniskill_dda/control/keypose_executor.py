"""Reach an end-effector keypose with the mplib motion planner, then actuate the gripper.

Short moves use mplib's screw motion (a straight Cartesian line, deterministic); longer
ones use RRTConnect. If the preferred planner fails the other one is tried. The robot is
driven with `pd_joint_pos` targets, one per control step, through `env.step`, so wrappers
such as ManiSkill's `RecordEpisode` see every action.
"""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import mplib
import numpy as np
from scipy.optimize import least_squares

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_to_matrix

GRIPPER_OPEN = 1.0
GRIPPER_CLOSED = -1.0


@dataclass
class ExecutionOutcome:
    """What happened when a keypose was executed; failures are values, not exceptions."""

    reached: bool
    position_error: float  # metres between the target and the final TCP position
    rotation_error: float  # radians
    failure: str | None = None  # "ik_failed" | "planning_failed" | "collision" | "not_reached"
    planner: str | None = None  # "screw" | "rrt_connect" | None (gripper-only or failure)
    steps: int = 0
    detail: str = ""


def _failure_kind(status: str) -> str:
    s = status.lower()
    if "ik" in s:
        return "ik_failed"
    if "collision" in s or "collide" in s:
        return "collision"
    return "planning_failed"


class KeyposeExecutor:
    """Executes `Keypose`s on a ManiSkill Panda env controlled with `pd_joint_pos`."""

    def __init__(
        self,
        env: gym.Env,
        screw_max_distance: float = 0.25,
        velocity_fraction: float = 0.9,
        acceleration_fraction: float = 0.9,
        gripper_steps: int = 8,
        settle_steps: int = 2,
        reach_tolerance: float = 0.01,
    ) -> None:
        self.env = env
        self.base = env.unwrapped
        if self.base.control_mode != "pd_joint_pos":
            raise ValueError(
                f"KeyposeExecutor needs control_mode='pd_joint_pos', got '{self.base.control_mode}'"
            )
        self.screw_max_distance = screw_max_distance
        self.gripper_steps = gripper_steps
        self.settle_steps = settle_steps
        self.reach_tolerance = reach_tolerance
        robot = self.base.agent.robot
        self.planner = mplib.Planner(
            urdf=self.base.agent.urdf_path,
            srdf=self.base.agent.urdf_path.replace(".urdf", ".srdf"),
            user_link_names=[link.get_name() for link in robot.get_links()],
            user_joint_names=[j.get_name() for j in robot.get_active_joints()],
            move_group="panda_hand_tcp",
        )
        self.planner.joint_vel_limits = np.asarray(self.planner.joint_vel_limits) * velocity_fraction
        self.planner.joint_acc_limits = np.asarray(self.planner.joint_acc_limits) * acceleration_fraction
        self.sync_base_pose()
        self.gripper_command = GRIPPER_OPEN
        self.last_info: dict = {}

    def sync_base_pose(self) -> None:
        """Tell the planner where the robot base is (call after a reset that moves it)."""
        root = self.base.agent.robot.pose.raw_pose[0].cpu().numpy()
        self.planner.set_base_pose(root)

    def reset(self) -> None:
        """Start of an episode: the gripper command follows the robot's current openness."""
        self.sync_base_pose()
        self.gripper_command = GRIPPER_OPEN if self.gripper_openness() > 0.5 else GRIPPER_CLOSED

    # ------------------------------------------------------------------ state
    def qpos(self) -> np.ndarray:
        """Current joint positions (9: 7 arm + 2 fingers)."""
        return self.base.agent.robot.get_qpos()[0].cpu().numpy().astype(np.float64)

    def tcp_pose(self) -> np.ndarray:
        """Current TCP pose [x, y, z, qw, qx, qy, qz] in the world frame."""
        return self.base.agent.tcp.pose.raw_pose[0].cpu().numpy().astype(np.float64)

    def gripper_openness(self) -> float:
        """Finger opening in [0, 1] (1 = fully open)."""
        q = self.qpos()
        return float(np.clip((q[7] + q[8]) / 0.08, 0.0, 1.0))

    # ------------------------------------------------------------------ motion
    def _step(self, arm_qpos: np.ndarray) -> None:
        action = np.concatenate([arm_qpos, [self.gripper_command]]).astype(np.float32)
        _, _, _, _, self.last_info = self.env.step(action)

    def solve_ik(self, target_pose7: np.ndarray) -> np.ndarray | None:
        """Joint solution (9,) for a world-frame TCP pose, nearest to the current joints.

        Bounded least squares (scipy) on mplib's pinocchio forward kinematics, so every
        solution respects the joint limits; mplib's own CLIK ignores them and restarts
        from an unseeded RNG. Seeds: the current joints first, then a fixed bank drawn
        once with a fixed RNG, so the result is deterministic. Solutions in
        self-collision are rejected.
        """
        p = self.planner
        goal = p.transform_goal_to_wrt_base(np.asarray(target_pose7, dtype=np.float64))
        goal_rot = quat_to_matrix(goal[3:])
        link = p.link_name_2_idx[p.move_group]
        current = self.qpos()
        limits = np.asarray(p.joint_limits, dtype=np.float64)[:7]
        model = p.pinocchio_model

        def fk(q7: np.ndarray) -> np.ndarray:
            model.compute_forward_kinematics(np.concatenate([q7, current[7:]]))
            return model.get_link_pose(link)

        def residual(q7: np.ndarray) -> np.ndarray:
            pose = fk(q7)
            return np.concatenate([pose[:3] - goal[:3], 0.2 * (quat_to_matrix(pose[3:]) - goal_rot).ravel()])

        best, best_dist = None, np.inf
        for k, seed in enumerate([current[:7], *self._ik_seeds()]):
            seed = np.clip(seed, limits[:, 0] + 1e-4, limits[:, 1] - 1e-4)
            sol = least_squares(residual, seed, bounds=(limits[:, 0], limits[:, 1]), xtol=1e-10,
                                ftol=1e-12, max_nfev=200)
            pose = fk(sol.x)
            if np.linalg.norm(pose[:3] - goal[:3]) > 1e-3 or quat_angle(pose[3:], goal[3:]) > 1e-2:
                continue
            q = np.concatenate([sol.x, current[7:]])
            p.planning_world.set_qpos_all(q[p.move_group_joint_indices])
            if len(p.planning_world.collide_full()) != 0:
                continue
            dist = float(np.linalg.norm(sol.x - current[:7]))
            if dist < best_dist:
                best, best_dist = q, dist
            if k == 0:
                break  # the solution continuous with the current joints is preferred
        return best

    def _ik_seeds(self, n: int = 12) -> list[np.ndarray]:
        if not hasattr(self, "_seed_bank"):
            limits = np.asarray(self.planner.joint_limits, dtype=np.float64)[:7]
            rng = np.random.RandomState(0)
            self._seed_bank = rng.uniform(limits[:, 0], limits[:, 1], size=(n, 7))
        return list(self._seed_bank)

    def _plan(self, target: np.ndarray, use_screw: bool) -> dict:
        qpos = self.qpos()
        dt = self.base.control_timestep
        if use_screw:
            return self.planner.plan_screw(target, qpos, time_step=dt)
        goal_q = self.solve_ik(target)
        if goal_q is None:
            return {"status": "IK Failed: no collision-free solution within the joint limits"}
        return self.planner.plan_qpos_to_qpos([goal_q], qpos, time_step=dt)

    def move_to(self, target_pose7: np.ndarray) -> ExecutionOutcome:
        """Plan to and follow a path to the TCP pose [x, y, z, qw, qx, qy, qz] (world)."""
        target = np.asarray(target_pose7, dtype=np.float64)
        tcp = self.tcp_pose()
        distance = float(np.linalg.norm(target[:3] - tcp[:3]))
        if distance < 1e-3 and quat_angle(target[3:], tcp[3:]) < 1e-2:
            return self._outcome(target)  # already there (e.g. a gripper-only keypose)
        order = [True, False] if distance <= self.screw_max_distance else [False, True]
        result, used, statuses = None, None, []
        for use_screw in order:
            try:
                res = self._plan(target, use_screw)
            except RuntimeError as e:  # mplib raises when TOPPRA cannot time-parameterise the path
                res = {"status": f"planning failed: {e}"}
            statuses.append(res["status"])
            if res["status"] == "Success":
                result, used = res, ("screw" if use_screw else "rrt_connect")
                break
        if result is None:
            return self._outcome(target, failure=_failure_kind(statuses[-1]), detail="; ".join(statuses))
        path = result["position"]
        for q in path:
            self._step(q)
        for _ in range(self.settle_steps):
            self._step(path[-1] if len(path) else self.qpos()[:7])
        return self._outcome(target, planner=used, steps=len(path) + self.settle_steps)

    def set_gripper(self, open_: bool) -> int:
        """Open or close the gripper while holding the arm still; returns the steps taken."""
        command = GRIPPER_OPEN if open_ else GRIPPER_CLOSED
        if command == self.gripper_command:
            return 0
        self.gripper_command = command
        hold = self.qpos()[:7]
        for _ in range(self.gripper_steps):
            self._step(hold)
        return self.gripper_steps

    def execute(self, keypose: Keypose) -> ExecutionOutcome:
        """Reach `keypose`, then actuate the gripper to its state."""
        outcome = self.move_to(keypose.pose7())
        if outcome.failure not in (None, "not_reached"):
            return outcome  # nothing moved: no plan was found
        outcome.steps += self.set_gripper(keypose.gripper_open)
        return outcome

    def _outcome(self, target: np.ndarray, failure: str | None = None, **kw) -> ExecutionOutcome:
        tcp = self.tcp_pose()
        pos_err = float(np.linalg.norm(tcp[:3] - target[:3]))
        rot_err = float(quat_angle(tcp[3:], target[3:]))
        if failure is None and pos_err > self.reach_tolerance:
            failure = "not_reached"
        return ExecutionOutcome(
            reached=failure is None, position_error=pos_err, rotation_error=rot_err, failure=failure, **kw
        )
