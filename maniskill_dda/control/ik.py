"""Deterministic, joint-limit-respecting inverse kinematics for the Panda TCP on mplib's model."""

from __future__ import annotations

import mplib
import numpy as np
from scipy.optimize import least_squares

from maniskill_dda.control.kinematics import link_pose
from maniskill_dda.geometry import quat_angle, quat_to_matrix


class PandaIK:
    """Bounded least-squares IK (scipy) on the pinocchio forward kinematics that mplib carries.

    mplib's own CLIK ignores joint limits and restarts from an unseeded RNG; here every
    solution lies inside the limits and the same query always gives the same answer.
    """

    def __init__(self, planner: mplib.Planner, n_seeds: int = 12) -> None:
        self.planner = planner
        self.link = planner.link_name_2_idx[planner.move_group]
        self.limits = np.asarray(planner.joint_limits, dtype=np.float64)[:7]
        # A fixed bank of restart seeds, drawn once with a fixed RNG.
        self.seed_bank = np.random.RandomState(0).uniform(self.limits[:, 0], self.limits[:, 1], size=(n_seeds, 7))

    def fk(self, q: np.ndarray) -> np.ndarray:
        """TCP pose [x, y, z, qw, qx, qy, qz] in the robot base frame for full joints q (9,)."""
        return link_pose(self.planner.pinocchio_model, self.link, q)

    def solve(self, target_world: np.ndarray, seed: np.ndarray, restarts: bool = True,
              pos_tol: float = 1e-3, rot_tol: float = 1e-2) -> np.ndarray | None:
        """Joints (9,) reaching the world-frame TCP pose `target_world`, or None.

        `seed` (9,) is tried first (its finger joints are kept); with `restarts` the fixed
        seed bank is tried too and the best solution wins: near `seed`, and away from the
        joint limits (a configuration at a limit leaves no room for the next move).
        Solutions in self-collision are rejected.
        """
        p = self.planner
        goal = p.transform_goal_to_wrt_base(np.asarray(target_world, dtype=np.float64))
        goal_rot = quat_to_matrix(goal[3:])
        seed = np.asarray(seed, dtype=np.float64)
        fingers = seed[7:]

        def residual(q7: np.ndarray) -> np.ndarray:
            pose = self.fk(np.concatenate([q7, fingers]))
            return np.concatenate([pose[:3] - goal[:3], 0.2 * (quat_to_matrix(pose[3:]) - goal_rot).ravel()])

        starts = [seed[:7], *(self.seed_bank if restarts else [])]
        best, best_dist = None, np.inf
        for start in starts:
            start = np.clip(start, self.limits[:, 0] + 1e-4, self.limits[:, 1] - 1e-4)
            sol = least_squares(residual, start, bounds=(self.limits[:, 0], self.limits[:, 1]),
                                xtol=1e-10, ftol=1e-12, max_nfev=200)
            q = np.concatenate([sol.x, fingers])
            pose = self.fk(q)
            if np.linalg.norm(pose[:3] - goal[:3]) > pos_tol or quat_angle(pose[3:], goal[3:]) > rot_tol:
                continue
            p.planning_world.set_qpos_all(q[p.move_group_joint_indices])
            if len(p.planning_world.collide_full()) != 0:
                continue
            margin = np.minimum(sol.x - self.limits[:, 0], self.limits[:, 1] - sol.x)
            score = float(np.linalg.norm(sol.x - seed[:7]) + 5.0 * np.sum(np.maximum(0.0, 0.3 - margin)))
            if score < best_dist:
                best, best_dist = q, score
        return best
