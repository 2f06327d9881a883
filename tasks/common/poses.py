"""Pose helpers shared by the task files and their scripted experts: yaw and tilt of an
orientation, top-down TCP orientations, putting an object at rest, and reachable layouts."""

from __future__ import annotations

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import sample_separated_xy, yaw_quat
from maniskill_dda.tasks.common.panda_env import REST_DOWN, ROBOT_BASE

from maniskill_dda.geometry import grasp_quat, quat_multiply, quat_to_matrix

# Top-down TCP poses are reachable up to ~0.80 m from the base (horizontally) at z <= 0.25.
MAX_REACH = 0.76


def wrap_angle(a: float) -> float:
    """`a` wrapped to [-pi, pi)."""
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def yaw_of(quat: np.ndarray) -> float:
    """Yaw (rotation about world z) of an orientation (wxyz)."""
    rot = quat_to_matrix(quat)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def tilt_of(quat: np.ndarray) -> float:
    """Angle (radians) between an orientation's local z axis and world z."""
    return float(np.arccos(np.clip(quat_to_matrix(quat)[2, 2], -1.0, 1.0)))


def nearest_symmetric_yaw(yaw: float, symmetry: float, reference: float = 0.0) -> float:
    """Of the yaws `yaw + k * symmetry` the one nearest `reference`."""
    d = wrap_angle(yaw - reference)
    return reference + d - symmetry * np.round(d / symmetry)


def down_quat(yaw: float) -> np.ndarray:
    """A top-down TCP turned by `yaw` about z from the rest orientation (TCP x along (cos yaw, sin yaw);
    the fingers close along yaw + 90 deg)."""
    return quat_multiply(yaw_quat(yaw), REST_DOWN)


def place_actor(actor, position, quat=(1.0, 0.0, 0.0, 0.0)) -> None:
    """Put an actor at rest at a pose (position, wxyz quaternion)."""
    actor.set_pose(sapien.Pose(p=[float(v) for v in position], q=[float(v) for v in quat]))
    actor.set_linear_velocity(torch.zeros(1, 3))
    actor.set_angular_velocity(torch.zeros(1, 3))


def place_block(block, position: np.ndarray, yaw: float) -> None:
    """Put an actor at rest at `position`, turned by `yaw` about z."""
    place_actor(block, position, yaw_quat(yaw))


def sample_reachable_xy(rng: np.random.RandomState, n: int, low=(-0.15, -0.25), high=(0.14, 0.25),
                        min_separation: float = 0.15, max_reach: float = MAX_REACH,
                        max_tries: int = 1000) -> np.ndarray:
    """`n` table positions at least `min_separation` apart in the box [low, high] that a top-down
    gripper can reach even at carrying height (within `max_reach` of the robot base)."""
    base = np.array(ROBOT_BASE[:2])
    for _ in range(max_tries):
        xy = sample_separated_xy(rng, n, low, high, min_separation)
        if np.all(np.linalg.norm(xy - base, axis=1) <= max_reach):
            return xy
    raise RuntimeError(f"could not place {n} objects within {max_reach} m of the robot base")


def to_local(entity, point: np.ndarray) -> np.ndarray:
    """A world point expressed in the frame of an actor or link."""
    raw = entity.pose.raw_pose[0].cpu().numpy().astype(np.float64)
    return quat_to_matrix(raw[3:]).T @ (np.asarray(point, dtype=np.float64) - raw[:3])


def in_local_box(entity, point: np.ndarray, low: np.ndarray, high: np.ndarray) -> bool:
    """Whether a world point lies in the box [low, high] given in the frame of an actor or link."""
    local = to_local(entity, point)
    return bool(np.all(local >= np.asarray(low)) and np.all(local <= np.asarray(high)))


def pitched_down_quat(forward: np.ndarray, pitch: float, flip: bool = False) -> np.ndarray:
    """TCP pointing down, tilted by `pitch` radians towards the horizontal `forward`, fingers closing across it.

    At pitch 0 the TCP x axis points along `forward` (for forward = +x this is `REST_DOWN`); at
    pitch pi/2 the approach is `forward`. With `flip` the hand is turned half a turn about its
    approach axis (the same grasp).
    """
    forward = np.array([forward[0], forward[1], 0.0]) / np.linalg.norm(forward[:2])
    approach = np.sin(pitch) * forward + np.cos(pitch) * np.array([0.0, 0.0, -1.0])
    across = np.cross([0.0, 0.0, 1.0], forward)
    return grasp_quat(approach, across if flip else -across)
