"""Keypose discovery from recorded trajectories: the RLBench heuristic (ManiSkill demos) and CALVIN's.

RLBench (and so 3D Diffuser Actor) turns a dense demonstration into keyposes with three
rules: a frame is a keypose when the gripper state changes, when the arm comes to rest
(joint velocities near zero) after having moved, or when it is the last frame. This module
applies those rules to what ManiSkill's `RecordEpisode` stores per episode (`traj_<i>`):
`actions` (N, 8) `pd_joint_pos` targets (7 arm joints + gripper command, > 0 open) and
`obs/agent/qpos`, `obs/agent/qvel` (N + 1, 9). Frame f is the state after f actions (frame 0
is the reset state, frame N the last), the indexing of the experts' `keypose_steps`.

Which joint velocities. By default (`velocity="command"`) the rest test uses the commanded
joint velocity, i.e. the step between consecutive `pd_joint_pos` targets: frame f is *still*
when `actions[f - 1, :7]` equals `actions[f - 2, :7]` to within `still_step` rad. The measured
`qvel` of ManiSkill's PD-driven Panda is a poor rest signal: the arm lags its target and
stays slightly in motion while it presses on a button, a tap or a heavy drawer, and the
time-optimal (TOPPRA) paths of the planner dip to near-zero speed a few frames before their
end. `velocity="measured"` (max |qvel| of the arm < `stop_velocity` rad/s) is kept for
demos whose actions are not joint targets; on the experts' demos of the 9 tasks it finds
them clearly less reliably (precision 0.77, recall 0.85 within +-3 frames with its defaults;
`benchmarks/dataset_speed.py` prints both variants).

The rules, precisely:
- A *rest* is a maximal run of still frames (frame 0 is never part of one).
- A rest ends in a keypose at its last frame (the frame before the arm is commanded to move
  again) when the arm moved since the previous keypose (some frame's commanded step above
  `move_step`; this keeps the resting frames at the very start out), and the rest ends at
  least `min_gap` frames after the previous keypose.
- Gripper: a change of the gripper command (action t differs from action t - 1; for t = 0,
  from the opening at reset) is a keypose at the end of the rest that follows it, i.e. when
  the actuation is over and the arm is about to move again; if the arm keeps moving, at the
  first frame that carries the new command (t + 1, RLBench's choice). It needs no prior motion.
- A rest that ends right before a gripper change (the arm stops, then actuates) is a keypose
  of its own unless `merge_into_gripper` is set (then only the actuation's end is kept when
  the rest ends at most `merge_gap` frames before the change). The recorded actions cannot
  tell the two apart: the experts script "move, then actuate" sometimes as one keypose and
  sometimes as two (a move, then a gripper-only keypose at the same pose), and the executor
  records both as move, settle, hold. Keeping both finds every expert keypose (on 239 expert
  keyposes of the 9 tasks: recall 1.00, precision 0.88 within +-3 frames; merged: 0.88 and
  1.00); the extra keypose is a genuine stop of the arm, as in RLBench's own heuristic, which
  only ignores a stop within two frames of a gripper change.
- The last frame N is always a keypose; any other keypose less than `min_gap` frames before
  it merges into it.

CALVIN's demos are play data: no scripted waypoints, no rests to find. For them
`discover_keyposes_motion` follows 3D Diffuser Actor's CALVIN heuristic: sharp changes of the
end-effector's motion (acceleration peaks), gripper changes and the last frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import h5py
import numpy as np


@dataclass(frozen=True)
class KeyposeParams:
    """Thresholds of the discovery heuristic (commanded steps in rad per control step)."""

    velocity: Literal["command", "measured"] = "command"
    still_step: float = 1e-5  # a frame is still if its commanded arm step is below this
    move_step: float = 1e-3  # the arm moved if some commanded step exceeds this
    stop_velocity: float = 0.02  # rad/s, only for velocity="measured"
    move_velocity: float = 0.06  # rad/s, only for velocity="measured"
    min_gap: int = 4
    merge_into_gripper: bool = False
    merge_gap: int = 2

    def __post_init__(self) -> None:
        if self.velocity not in ("command", "measured"):
            raise ValueError(f"velocity must be 'command' or 'measured', got {self.velocity!r}")
        if not 0 < self.still_step < self.move_step:
            raise ValueError(f"need 0 < still_step < move_step, got {self.still_step}, {self.move_step}")
        if not 0 < self.stop_velocity < self.move_velocity:
            raise ValueError(f"need 0 < stop_velocity < move_velocity, got {self.stop_velocity}, {self.move_velocity}")
        if self.min_gap < 1 or self.merge_gap < 0:
            raise ValueError(f"need min_gap >= 1 and merge_gap >= 0, got {self.min_gap}, {self.merge_gap}")


def _rests(still: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frame of every maximal run of True in `still` (frame 0 excluded)."""
    runs, start = [], None
    for f in range(1, len(still)):
        if still[f] and start is None:
            start = f
        elif not still[f] and start is not None:
            runs.append((start, f - 1))
            start = None
    if start is not None:
        runs.append((start, len(still) - 1))
    return runs


def discover_keyposes(actions: np.ndarray, qpos: np.ndarray, qvel: np.ndarray,
                      params: KeyposeParams | None = None) -> list[int]:
    """Keypose frame indices (sorted, unique, in 1..N; the last is N) of one trajectory.

    `actions` (N, 8) pd_joint_pos targets, `qpos` and `qvel` (N + 1, >= 9) Panda joint states.
    """
    p = params or KeyposeParams()
    actions = np.asarray(actions, dtype=np.float64)
    qpos = np.asarray(qpos, dtype=np.float64)
    qvel = np.asarray(qvel, dtype=np.float64)
    if actions.ndim != 2 or len(actions) < 1 or actions.shape[1] != 8:
        raise ValueError(f"actions must be (N >= 1, 8) pd_joint_pos targets, got shape {actions.shape}")
    n = len(actions)
    if qpos.shape[0] != n + 1 or qvel.shape[0] != n + 1 or qpos.shape[1] < 9 or qvel.shape[1] < 7:
        raise ValueError(f"qpos/qvel must have N + 1 = {n + 1} rows of Panda joints, got {qpos.shape}, {qvel.shape}")

    # Commanded arm step of the action that leads to each frame (frame 1: from the reset state).
    prev_target = np.concatenate([qpos[:1, :7], actions[:-1, :7]])
    step = np.concatenate([[0.0], np.abs(actions[:, :7] - prev_target).max(axis=1)])  # (N + 1,)
    if p.velocity == "command":
        still, moving = step < p.still_step, step > p.move_step
    else:
        speed = np.abs(qvel[:, :7]).max(axis=1)
        still, moving = speed < p.stop_velocity, speed > p.move_velocity
    still[0] = moving[0] = False

    cmd_open = actions[:, 7] > 0.0
    prev_open = np.concatenate([[(qpos[0, 7] + qpos[0, 8]) / 0.08 > 0.5], cmd_open[:-1]])
    change_frames = (np.flatnonzero(cmd_open != prev_open) + 1).tolist()  # first frame with the new command

    rests = _rests(still)
    events: list[tuple[int, str]] = []  # (frame, kind) candidates in time order
    for c in change_frames:
        # the actuation ends with the rest that follows the change (or at c if the arm keeps moving)
        end = next((last for first, last in rests if first <= c + 1 and last >= c), None)
        events.append((end if end is not None else c, "gripper"))
    gripper_frames = sorted({f for f, _ in events})
    for first, last in rests:
        if p.merge_into_gripper and any(0 <= c - last - 1 <= p.merge_gap for c in change_frames):
            continue  # this stop is the start of a gripper actuation
        if any(first - 1 <= g <= last for g in gripper_frames):
            continue  # the rest of an actuation: already a gripper keypose
        events.append((last, "rest"))
    events.sort()

    keyposes: list[int] = []
    prev = 0
    for frame, kind in events:
        if frame <= prev and keyposes:
            continue
        if kind == "rest":
            if frame - prev < p.min_gap or not np.any(moving[prev + 1:frame + 1]):
                continue
        keyposes.append(frame)
        prev = frame
    keyposes = [k for k in keyposes if 1 <= k <= n - p.min_gap]
    return [*keyposes, n]


def discover_keyposes_h5(traj: h5py.Group, params: KeyposeParams | None = None) -> list[int]:
    """Keypose frames of one episode group (`traj_<i>`) of a ManiSkill `trajectory.h5`."""
    missing = [k for k in ("actions", "obs/agent/qpos", "obs/agent/qvel") if k not in traj]
    if missing:
        raise ValueError(
            f"trajectory group {getattr(traj, 'name', traj)} lacks {missing}: keypose discovery needs the "
            "pd_joint_pos actions and the agent's qpos/qvel (record with an obs_mode that includes the agent state)"
        )
    return discover_keyposes(traj["actions"][:], traj["obs/agent/qpos"][:], traj["obs/agent/qvel"][:], params)


@dataclass
class KeyposeMatch:
    """One-to-one matching of discovered keyposes to reference ones within a tolerance."""

    true_positives: int
    predicted: int
    expected: int

    @property
    def precision(self) -> float:
        """Share of predicted keyposes that match an expected one (1.0 when none is predicted)."""
        return self.true_positives / self.predicted if self.predicted else 1.0

    @property
    def recall(self) -> float:
        """Share of expected keyposes that a predicted one matches (1.0 when none is expected)."""
        return self.true_positives / self.expected if self.expected else 1.0

    def __add__(self, other: KeyposeMatch) -> KeyposeMatch:
        return KeyposeMatch(self.true_positives + other.true_positives, self.predicted + other.predicted,
                            self.expected + other.expected)


def match_keyposes(predicted: list[int], expected: list[int], tolerance: int = 3) -> KeyposeMatch:
    """Greedy one-to-one matching: each expected frame takes the nearest unused prediction within `tolerance`."""
    used: set[int] = set()
    tp = 0
    for e in expected:
        candidates = [(abs(q - e), i) for i, q in enumerate(predicted) if i not in used and abs(q - e) <= tolerance]
        if candidates:
            used.add(min(candidates)[1])
            tp += 1
    return KeyposeMatch(tp, len(predicted), len(expected))


@dataclass(frozen=True)
class MotionKeyposeParams:
    """Thresholds of the CALVIN keypose heuristic (`discover_keyposes_motion`).

    min_gap: the fewest frames between two motion keyposes (the paper's buffer size, 5);
    top_fraction: an acceleration peak counts only if it is among this fraction of the
    largest accelerations of the demo (0.2); min_acceleration: a floor for peaks (not in the
    paper: on a path of exactly steady legs the top fraction is float noise).
    """

    min_gap: int = 5
    top_fraction: float = 0.2
    #: peaks below this (m per frame^2) are numerical noise of a steady motion, not a change
    min_acceleration: float = 1e-6

    def __post_init__(self) -> None:
        if self.min_gap < 1:
            raise ValueError(f"min_gap must be >= 1, got {self.min_gap}")
        if not 0.0 < self.top_fraction <= 1.0:
            raise ValueError(f"top_fraction must be in (0, 1], got {self.top_fraction}")


def discover_keyposes_motion(positions: np.ndarray, gripper_open: np.ndarray,
                             params: MotionKeyposeParams | None = None) -> list[int]:
    """Keyposes of a play-like demo (CALVIN), whose frames have no scripted waypoints to stop at.

    The heuristic of 3D Diffuser Actor for CALVIN: a frame is a keypose when
    - the end-effector's motion changes sharply: a local maximum of the acceleration magnitude
      (second difference of the TCP position, `positions` (T, 3)) that is among the
      `top_fraction` largest accelerations; of these, kept greedily in time order only those at
      least `min_gap` frames after the previous kept one;
    - the gripper opens or closes (`gripper_open` (T,), bool or 0/1): the first frame with the
      new state, and the frame before it;
    - it is the last frame.
    Velocity at frame t is ``p[t] - p[t - 1]`` (0 at frame 0) and acceleration ``v[t + 1] - v[t]``
    (0 at the last frame). Written from the paper's description; its listing does not run as
    printed (the function and a local variable share a name, `.tolist()` is called on lists, an
    empty set of peaks raises), and it drops the frame before a gripper change at frame 1 — here
    every change gets its preceding frame, and a demo without peaks keeps its gripper and last
    frames. Returns sorted unique frame indices.
    """
    params = params or MotionKeyposeParams()
    pos = np.asarray(positions, dtype=np.float64)
    grip = np.asarray(gripper_open).astype(bool)
    if pos.ndim != 2 or pos.shape[1] < 3 or len(pos) == 0:
        raise ValueError(f"positions must be (T, 3) with T >= 1, got {pos.shape}")
    if grip.shape != (len(pos),):
        raise ValueError(f"gripper_open must be ({len(pos)},), got {grip.shape}")
    from scipy.signal import argrelextrema

    velocity = np.diff(pos[:, :3], axis=0, prepend=pos[:1, :3])
    acceleration = np.diff(velocity, axis=0, append=velocity[-1:])
    magnitude = np.linalg.norm(acceleration, axis=1)
    peaks = argrelextrema(magnitude, np.greater)[0]
    motion: list[int] = []
    if len(peaks):
        k = min(int(len(magnitude) * params.top_fraction), len(magnitude) - 1)
        threshold = np.sort(magnitude)[::-1][k]
        for t in (int(p) for p in peaks if magnitude[p] >= max(threshold, params.min_acceleration)):
            if not motion or t - motion[-1] >= params.min_gap:
                motion.append(t)
    changes = [int(t) for t in np.flatnonzero(grip[1:] != grip[:-1]) + 1]
    before = [t - 1 for t in changes]
    return sorted(set(motion) | set(changes) | set(before) | {len(pos) - 1})


#: a keypose is "at the same pose" as the one before it within these (metres, radians)
SAME_POSE_POSITION = 1e-3
SAME_POSE_ROTATION = 1e-2


def gripper_only_keyposes(targets: np.ndarray, position_tol: float = SAME_POSE_POSITION,
                          rotation_tol: float = SAME_POSE_ROTATION) -> np.ndarray:
    """(K,) bool: which keyposes of one episode only actuate the gripper, in its keypose order.

    `targets` (K, 8) [x, y, z, qw, qx, qy, qz, open]. Keypose k is gripper-only when it commands the
    pose of keypose k - 1 (within `position_tol` metres and `rotation_tol` radians) with the other
    gripper state: the experts' "move, then actuate" written as two keyposes.
    """
    targets = np.asarray(targets, dtype=np.float64)
    if targets.ndim != 2 or targets.shape[1] != 8:
        raise ValueError(f"targets must be (K, 8) keyposes [xyz, wxyz, open], got shape {targets.shape}")
    out = np.zeros(len(targets), dtype=bool)
    if len(targets) < 2:
        return out
    moved = np.linalg.norm(np.diff(targets[:, :3], axis=0), axis=1)
    q0, q1 = targets[:-1, 3:7], targets[1:, 3:7]
    dot = np.abs(np.sum(q0 * q1, axis=1)) / (np.linalg.norm(q0, axis=1) * np.linalg.norm(q1, axis=1))
    turned = 2 * np.arccos(np.clip(dot, -1.0, 1.0))
    flipped = (targets[1:, 7] > 0.5) != (targets[:-1, 7] > 0.5)
    out[1:] = (moved <= position_tol) & (turned <= rotation_tol) & flipped
    return out


def merge_actuation(episode: np.ndarray, keypose_index: np.ndarray, targets: np.ndarray,
                    proprio: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fold each gripper-only keypose into the move before it, as RLBench's keypoint heuristic does.

    RLBench keeps one keypose per grasp: the pose where the gripper changes, reached and then actuated.
    The experts here sometimes write it as a move and a gripper-only keypose at the same pose
    (:func:`gripper_only_keyposes`); a policy trained on both must tell "arrived, still open" from "about
    to arrive", and one that lifts early closes on nothing. Merging gives the move the new gripper state
    and drops the gripper-only sample, whose observation (arrived, not yet actuated) the merged
    execution never produces.

    Inputs are per sample, every sample of each episode present: `episode` (S,), `keypose_index` (S,),
    `targets` (S, 8), `proprio` (S, H, 8) (oldest first; the last row is the state observed).
    Returns (kept sample indices, their targets, their proprio histories rebuilt from the kept
    observations, their keypose indices renumbered from 0); the inputs are not modified.
    """
    episode, keypose_index = np.asarray(episode), np.asarray(keypose_index)
    targets, proprio = np.asarray(targets), np.asarray(proprio)
    keep: list[int] = []
    new_targets, new_proprio, new_index = [], [], []
    for e in dict.fromkeys(episode.tolist()):
        rows = np.flatnonzero(episode == e)
        rows = rows[np.argsort(keypose_index[rows], kind="stable")]
        if not np.array_equal(keypose_index[rows], np.arange(len(rows))):
            raise ValueError(f"episode {e} holds keyposes {keypose_index[rows].tolist()}, not all of 0..K-1: "
                             "merging needs every sample of an episode in the same split")
        only = gripper_only_keyposes(targets[rows])
        kept, tgt = [], []
        for k, row in enumerate(rows):
            if only[k]:
                tgt[-1][7] = targets[row, 7]
            else:
                kept.append(int(row))
                tgt.append(targets[row].copy())
        current = proprio[kept, -1]
        h = proprio.shape[1]
        hist = np.stack([current[[max(0, j - h + 1 + t) for t in range(h)]] for j in range(len(kept))])
        keep += kept
        new_targets += tgt
        new_proprio.append(hist)
        new_index.append(np.arange(len(kept)))
    if not keep:
        return (np.zeros(0, dtype=np.int64), targets[:0].copy(), proprio[:0].copy(),
                np.zeros(0, dtype=keypose_index.dtype))
    return (np.asarray(keep, dtype=np.int64), np.stack(new_targets).astype(targets.dtype),
            np.concatenate(new_proprio).astype(proprio.dtype), np.concatenate(new_index).astype(keypose_index.dtype))
