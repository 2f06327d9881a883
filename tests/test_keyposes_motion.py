"""CALVIN's keypose heuristic (`discover_keyposes_motion`) on paths whose keyposes are known."""

from __future__ import annotations

import numpy as np
import pytest

from maniskill_dda.data.keyposes import MotionKeyposeParams, discover_keyposes_motion, match_keyposes


def _polyline(corners: list[list[float]], steps: list[int], ease: bool = False) -> np.ndarray:
    """A path through `corners`, `steps[i]` frames from corner i to i + 1: at constant speed per leg,
    or (`ease`) speeding up from rest and slowing to rest on each leg, as a hand moves."""
    points = [np.asarray(corners[0], float)]
    for a, b, n in zip(corners[:-1], corners[1:], steps, strict=True):
        a, b = np.asarray(a, float), np.asarray(b, float)
        s = np.arange(1, n + 1) / n
        s = (1 - np.cos(np.pi * s)) / 2 if ease else s
        points += [a + (b - a) * si for si in s]
    return np.stack(points)


def test_corners_gripper_changes_and_last_frame_are_found():
    corners = [[0, 0, 0.3], [0.2, 0, 0.3], [0.2, 0.2, 0.1], [0.0, 0.2, 0.1], [0.0, 0.0, 0.3]]
    path = _polyline(corners, [20, 25, 15, 30], ease=True)
    turns = [20, 45, 60]  # the frames at the inner corners
    grip = np.ones(len(path), bool)
    grip[52:] = False  # closes at frame 52
    found = discover_keyposes_motion(path, grip)
    assert {51, 52, len(path) - 1} <= set(found)
    match = match_keyposes(found, turns, tolerance=1)
    assert match.recall == 1.0, found
    # and nothing else: each found frame is a corner (the start included), a gripper frame or the last
    allowed = {t + d for t in [0, *turns] for d in (-1, 0, 1)} | {51, 52, len(path) - 1}
    assert set(found) <= allowed, found
    assert found == sorted(set(found)) and all(0 <= t < len(path) for t in found)


def test_motion_keyposes_keep_their_minimum_gap():
    rng = np.random.default_rng(0)
    path = np.cumsum(rng.normal(0, 0.01, size=(200, 3)), axis=0)  # jittery play-like motion
    grip = np.ones(200, bool)
    for gap in (3, 8, 20):
        found = discover_keyposes_motion(path, grip, MotionKeyposeParams(min_gap=gap))
        motion = [t for t in found if t != 199]
        assert all(b - a >= gap for a, b in zip(motion, motion[1:], strict=False))
    dense = discover_keyposes_motion(path, grip, MotionKeyposeParams(min_gap=1, top_fraction=1.0))
    sparse = discover_keyposes_motion(path, grip, MotionKeyposeParams(min_gap=1, top_fraction=0.05))
    assert set(sparse) < set(dense)


def test_paths_without_acceleration_peaks_do_not_fail():
    line = _polyline([[0, 0, 0], [0.3, 0, 0]], [30])  # constant speed: no peak
    grip = np.ones(len(line), bool)
    assert discover_keyposes_motion(line, grip) == [30]
    grip[1:] = False  # a change at frame 1 keeps frame 0 (the frame before)
    assert discover_keyposes_motion(line, grip) == [0, 1, 30]
    assert discover_keyposes_motion(line[:1], grip[:1]) == [0]


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match=r"positions must be \(T, 3\)"):
        discover_keyposes_motion(np.zeros((0, 3)), np.zeros(0))
    with pytest.raises(ValueError, match="gripper_open must be"):
        discover_keyposes_motion(np.zeros((5, 3)), np.zeros(4))
    with pytest.raises(ValueError, match="min_gap"):
        MotionKeyposeParams(min_gap=0)
