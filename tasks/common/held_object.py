"""Helpers for experts that carry a grasped object to a target pose (put-in-cupboard, shape sorter).

A top-down grasp holds the object rigidly enough that its pose in the TCP frame, measured after
the lift, predicts where it ends up for any later TCP pose. The experts place by that measured
pose, not by where they meant to grasp.
"""

from __future__ import annotations

import numpy as np

from maniskill_dda.geometry import matrix_to_quat, quat_to_matrix


def pose_in_tcp(tcp_pose: tuple[np.ndarray, np.ndarray], obj_pose: tuple[np.ndarray, np.ndarray]
                ) -> tuple[np.ndarray, np.ndarray]:
    """The object's (position, rotation matrix) in the TCP frame, from both world poses."""
    rot = quat_to_matrix(tcp_pose[1])
    return rot.T @ (obj_pose[0] - tcp_pose[0]), rot.T @ quat_to_matrix(obj_pose[1])


def tcp_for_object(obj_goal_pos: np.ndarray, obj_goal_rot: np.ndarray, held: tuple[np.ndarray, np.ndarray]
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The TCP (position, wxyz) that puts a held object (`pose_in_tcp`) at the goal position and rotation."""
    offset, rel = held
    tcp_rot = obj_goal_rot @ rel.T
    return obj_goal_pos - tcp_rot @ offset, matrix_to_quat(tcp_rot)


def hold_still(env, steps: int = 5) -> None:
    """Step `env` with the arm held at its current joints and the gripper open (lets placed objects settle)."""
    base = env.unwrapped
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(steps):
        env.step(hold)
