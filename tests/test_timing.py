"""TOPPRA time-parameterisation: limits, rest-to-rest, waypoints, duplicates."""

import logging

import numpy as np

from maniskill_dda.control.timing import (
    PANDA_ACCELERATION_LIMITS,
    PANDA_VELOCITY_LIMITS,
    TINY_MOVE,
    dedupe_waypoints,
    time_parameterize,
)

DT = 0.01


def _path():
    rng = np.random.RandomState(0)
    return np.cumsum(rng.uniform(-0.3, 0.3, size=(6, 7)), axis=0)


def test_respects_velocity_and_acceleration_limits():
    q = time_parameterize(_path(), DT, velocity_fraction=0.5, acceleration_fraction=0.5)
    assert q is not None
    full = np.concatenate([_path()[:1], q])
    vel = np.diff(full, axis=0) / DT
    acc = np.diff(vel, axis=0) / DT
    # finite differences of the sampled trajectory, with 10% (velocity) / 25% (acceleration) discretisation slack
    assert np.all(np.abs(vel) <= 0.5 * PANDA_VELOCITY_LIMITS * 1.1)
    assert np.all(np.abs(acc) <= 0.5 * PANDA_ACCELERATION_LIMITS * 1.25)
    # and it is not needlessly slow: some joint gets near a limit
    assert np.max(np.abs(vel) / (0.5 * PANDA_VELOCITY_LIMITS)) > 0.8


def test_rest_to_rest_and_ends_at_goal():
    path = _path()
    q = time_parameterize(path, DT)
    assert np.allclose(q[-1], path[-1], atol=1e-6)
    assert np.linalg.norm(q[0] - path[0]) / DT < 0.05 * PANDA_VELOCITY_LIMITS.max()
    assert np.linalg.norm(q[-1] - q[-2]) / DT < 0.05 * PANDA_VELOCITY_LIMITS.max()


def test_passes_through_every_waypoint():
    path = _path()
    q = time_parameterize(path, 0.002)
    for wp in path:
        assert np.min(np.linalg.norm(q - wp, axis=1)) < 0.01


def test_duplicate_waypoints_are_handled():
    path = _path()
    dup = np.repeat(path, 2, axis=0)
    assert len(dedupe_waypoints(dup)) == len(path)
    q = time_parameterize(dup, DT)
    assert q is not None and np.allclose(q[-1], path[-1], atol=1e-6)
    single = time_parameterize(np.repeat(path[:1], 3, axis=0), DT)
    assert single.shape == (1, 7)


def test_slower_limits_take_longer():
    fast = time_parameterize(_path(), DT, 0.9, 0.9)
    slow = time_parameterize(_path(), DT, 0.3, 0.3)
    assert len(slow) > 1.5 * len(fast)


def test_a_path_that_barely_moves_is_its_goal_without_toppra_warnings(caplog):
    # the end-of-screw correction is often this small; TOPPRA alone returns None on it, noisily
    start = _path()[0]
    goal = start + np.array([1.5e-5, -1.0e-5, 0, 0, 0, 0, 0])
    with caplog.at_level(logging.WARNING):
        q = time_parameterize(np.stack([start, goal]), DT)
    assert q is not None and q.shape == (1, 7) and np.allclose(q[0], goal, atol=0)
    assert not [r for r in caplog.records if r.name.startswith("toppra")]
    # just above the threshold it is timed as usual: rest to rest over several samples
    farther = time_parameterize(np.stack([start, start + 2 * TINY_MOVE]), DT)
    assert len(farther) > 1 and np.allclose(farther[-1], start + 2 * TINY_MOVE, atol=1e-9)
