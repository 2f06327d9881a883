"""Motion helpers shared by the scripted experts."""

from __future__ import annotations

import numpy as np

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_slerp

# The keypose executor plans moves up to 0.25 m (its `screw_max_distance`) as straight lines.
MAX_HOP = 0.24


def straight_hops(start: np.ndarray, goal: np.ndarray, quat_start: np.ndarray, quat_goal: np.ndarray | None = None,
                  gripper_open: bool = True, max_hop: float = MAX_HOP) -> list[Keypose]:
    """Keyposes from `start` to `goal` in equal hops short enough to be planned as straight lines.

    The long-move planner knows nothing of the table or the objects, so experts split long
    moves. The orientation is slerped from `quat_start` to `quat_goal` (kept at `quat_start`
    when no goal is given) and the last hop ends exactly at `quat_goal`.
    """
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = max(1, int(np.ceil(np.linalg.norm(goal - start) / max_hop)))
    ts = np.arange(1, n + 1) / n
    if quat_goal is None:
        quats = [np.asarray(quat_start, float)] * n
    elif quat_angle(quat_start, quat_goal) < 1e-3:
        quats = [np.asarray(quat_goal, float)] * n
    else:
        quats = list(quat_slerp(quat_start, quat_goal, ts))
        quats[-1] = np.asarray(quat_goal, float)
    return [Keypose(start + (goal - start) * t, q, gripper_open) for t, q in zip(ts, quats, strict=True)]
