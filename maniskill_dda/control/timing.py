"""Time-parameterisation of joint paths with TOPPRA under the Panda's limits."""

from __future__ import annotations

import numpy as np
import toppra as ta
import toppra.algorithm as algo
import toppra.constraint as constraint

# Franka Panda joint limits (Franka's datasheet).
PANDA_VELOCITY_LIMITS = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
PANDA_ACCELERATION_LIMITS = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])

#: rad: a path whose every waypoint lies this close to its start is not timed but sent as its last
#: waypoint, one PD target. TOPPRA's reachability analysis is ill-conditioned on such paths (on a
#: 1.5e-5 rad move it returns None after ~20 lines of warnings), and a move this small is far
#: inside what the velocity limits allow in one control step (2e-3 rad in 0.05 s is 0.04 rad/s).
TINY_MOVE = 2e-3

ta.setup_logging("WARNING")


def dedupe_waypoints(path: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Drop consecutive waypoints closer than `tol` (rad) so the path parameter strictly increases."""
    path = np.asarray(path, dtype=np.float64)
    keep = [0]
    for i in range(1, len(path)):
        if np.linalg.norm(path[i] - path[keep[-1]]) > tol:
            keep.append(i)
    return path[keep]


def time_parameterize(
    path: np.ndarray,
    dt: float,
    velocity_fraction: float = 0.5,
    acceleration_fraction: float = 0.5,
    velocity_limits: np.ndarray = PANDA_VELOCITY_LIMITS,
    acceleration_limits: np.ndarray = PANDA_ACCELERATION_LIMITS,
) -> np.ndarray | None:
    """Sample a time-optimal, rest-to-rest trajectory through the joint waypoints every `dt` seconds.

    Returns (T, dof) joint positions whose last row is the final waypoint, a (1, dof) array
    (the final waypoint) for a path that never leaves `TINY_MOVE` of its start, or None when
    TOPPRA finds no parameterisation.
    """
    path = dedupe_waypoints(path)
    if np.abs(path - path[0]).max() < TINY_MOVE:
        return path[-1:].copy()
    # Path parameter = cumulative joint-space arc length: strictly increasing after dedupe.
    ss = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    ss = ss / ss[-1]
    spline = ta.SplineInterpolator(ss, path)
    vlim = np.asarray(velocity_limits)[: path.shape[1]] * velocity_fraction
    alim = np.asarray(acceleration_limits)[: path.shape[1]] * acceleration_fraction
    instance = algo.TOPPRA(
        [constraint.JointVelocityConstraint(np.stack([-vlim, vlim], 1)),
         constraint.JointAccelerationConstraint(np.stack([-alim, alim], 1))],
        spline,
        parametrizer="ParametrizeConstAccel",
    )
    traj = instance.compute_trajectory(0.0, 0.0)
    if traj is None:
        return None
    n = max(int(np.ceil(traj.duration / dt)), 1)
    ts = np.linspace(0.0, traj.duration, n + 1)[1:]
    return np.asarray(traj(ts))
