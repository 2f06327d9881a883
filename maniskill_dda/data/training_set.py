"""Keypose training sets: built once from `mdda collect` demos into one HDF5 file.

`build_training_set` turns demo folders (`OUT/<task>/` with `annotations.json`,
`observations.h5` and `trajectory.h5`) into one HDF5 file with one sample per (episode,
keypose k): the observation stored at frame k (k = 0 is the first frame, k >= 1 the frame
where keypose k - 1 ended) and, as the target, keypose k (the expert's commanded next
keypose). An episode with K keyposes gives K samples. `maniskill_dda.data.keypose_dataset`
reads it.

File layout (all datasets chunked per sample, images gzip-compressed; S samples, E episodes):
- `samples/cameras/<cam>/rgb` (S, H, W, 3) uint8
- `samples/cameras/<cam>/depth_mm` (S, H, W) uint16, `intrinsic` (S, 3, 3) and `cam2world`
  (S, 4, 4) float32: the observation store's own depth and camera model, copied unchanged.
  World xyz is rebuilt on read with the same unprojection as the live observation
  (`geometry.unproject_depth`), so it is bit-identical to `observation_store.read_observation`
  and to within ManiSkill's millimetre depth quantisation of the live xyz (float16 xyz would
  carry up to ~1 mm of rounding at 1-2 m, and 3x the bytes).
- `samples/proprio` (S, nhist, 8): the proprio of the stored frames k - nhist + 1 .. k, oldest
  first, padded by repeating frame 0's (what `ProprioHistory` gives at evaluation time).
- `samples/keypose` (S, 8): the target [x, y, z, qw, qx, qy, qz, open] (open is 0 or 1).
- `samples/referent_position` (S, 3): the world point of the object the instruction names, at the
  sample's frame, nearest its target keypose (`referent_positions`); NaN where none was recorded.
  Privileged state, for training-time supervision only.
- `samples/trajectory` (S, T, 8): the TCP path from the current pose to the target, see
  `resample_path`; point 0 is the current TCP pose, point T - 1 is exactly the target.
- `samples/{episode, keypose_index, frame, task_id, variation}` (S,) int64, `samples/instruction` (S,) str.
- `episodes/{task, folder, episode_id, episode_seed, variation, instruction, split, first_sample, num_samples}`.
- `splits/train`, `splits/val`: sample indices. Splits are by episode (never one episode in
  both), stratified per task (each task keeps >= 1 training episode; a task with >= 2 episodes
  gets >= 1 validation episode when val_fraction > 0), drawn with a generator seeded by
  (seed, crc32(task name)), so the split is a function of the seed and the task's episodes only.
- attrs: `format`, `version`, `config` (JSON: the build arguments), `stats` (JSON of
  `DatasetStats`), `sources`, `provenance`.

Task ids index `stats.tasks`, the sorted task names of the file. Targets are the experts'
annotated keyposes (the commanded poses the executor was asked to reach, gripper as 0/1),
not keyposes rediscovered with `maniskill_dda.data.keyposes`: the observation store holds
images only at the experts' keypose frames. Workspace bounds: see `build_training_set`.
"""

from __future__ import annotations

import json
import os
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from maniskill_dda.control.kinematics import tcp_poses
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.geometry import (
    quat_angle,
    quat_conjugate,
    quat_multiply,
    quat_normalize,
    quat_slerp,
    unproject_depth,
)
from maniskill_dda.io import check_writable_dir
from maniskill_dda.provenance import provenance

FORMAT = "maniskill-dda/keypose-dataset"
VERSION = 1
REQUIRED_FILES = ("annotations.json", "observations.h5", "trajectory.h5")
SPLITS = ("train", "val")
_HOLD_STEP = 1e-5  # rad per control step: the arm command counts as held still below this
_GZIP = dict(compression="gzip", compression_opts=4, shuffle=True)
_STR = h5py.string_dtype()


# ---------------------------------------------------------------------------------------------- demos
@dataclass
class _Demo:
    """One validated demo folder (one task)."""

    folder: Path
    task: str
    cameras: list[str]
    image_size: int
    episodes: list[dict]


def find_demo_folders(demo_dirs: Sequence[str | os.PathLike]) -> list[Path]:
    """The task folders under `demo_dirs`: each entry is a task folder or a folder of task folders.

    A ValueError names a missing entry, a folder that holds only some of the demo files, or
    the case where nothing at all was found.
    """
    if not demo_dirs:
        raise ValueError("no demos found: give at least one demo folder (the OUT of `mdda collect`)")
    found: list[Path] = []
    for d in map(Path, demo_dirs):
        if not d.is_dir():
            raise ValueError(f"demo folder not found: {d}")
        if any((d / name).exists() for name in REQUIRED_FILES):
            candidates = [d]
        else:
            candidates = sorted(c for c in d.iterdir() if c.is_dir() and not c.name.startswith(".")
                                and any((c / name).exists() for name in (*REQUIRED_FILES, "summary.json")))
        for c in candidates:
            missing = [name for name in REQUIRED_FILES if not (c / name).is_file()]
            if missing:
                raise ValueError(f"demo folder {c} is missing {missing}; recollect it with `mdda collect`")
        found.extend(candidates)
    if not found:
        raise ValueError(
            f"no demos found in {[str(d) for d in demo_dirs]}: expected task folders written by `mdda collect` "
            f"(OUT/<task>/ with {', '.join(REQUIRED_FILES)})")
    return found


def _unreadable(path: Path, what: str, error: BaseException) -> ValueError:
    """The error for a demo file that cannot be read: it names the file and what to do."""
    detail = " ".join(str(error).split()) or type(error).__name__
    return ValueError(f"demo file {path} is not a valid {what} ({detail}): remove it, or re-collect "
                      f"{path.parent} with `mdda collect` (or leave that folder out of the demos)")


def _load_demo(folder: Path) -> _Demo:
    path = folder / "annotations.json"
    try:
        ann = json.loads(path.read_bytes().decode("utf-8"))
        task, cameras, size, episodes = ann["task"], list(ann["cameras"]), int(ann["image_size"]), ann["episodes"]
    except (ValueError, KeyError, TypeError) as e:  # ValueError: not UTF-8 or not JSON
        raise _unreadable(path, "annotations file", e) from e
    return _Demo(folder, task, cameras, size, episodes)


def _open_h5(path: Path) -> h5py.File:
    """A demo's HDF5 file opened for reading, or a ValueError naming it when it is not one."""
    try:
        return h5py.File(path, "r")
    except OSError as e:
        raise _unreadable(path, "HDF5 file", e) from e


def _check_demos(demos: list[_Demo], cameras: Sequence[str] | None,
                 image_size: int | None) -> tuple[list[str], int]:
    if cameras is None:
        common = [c for c in demos[0].cameras if all(c in d.cameras for d in demos)]
        if not common:
            raise ValueError(f"the demos share no camera: {[(str(d.folder), d.cameras) for d in demos]}")
        cameras = common
    cameras = list(cameras)
    if not cameras or len(set(cameras)) != len(cameras):
        raise ValueError(f"cameras must be a non-empty list of distinct names, got {cameras}")
    for d in demos:
        missing = [c for c in cameras if c not in d.cameras]
        if missing:
            raise ValueError(f"camera(s) {missing} not present in the demos of {d.folder} (stored: {d.cameras})")
    sizes = {d.image_size for d in demos}
    if image_size is None:
        if len(sizes) > 1:
            raise ValueError(f"image size mismatch: the demos were collected at different sizes "
                             f"{ {str(d.folder): d.image_size for d in demos} }; pass image_size or recollect")
        image_size = sizes.pop()
    for d in demos:
        if d.image_size != image_size:
            raise ValueError(f"image size mismatch: demos in {d.folder} are {d.image_size}x{d.image_size}, "
                             f"the training set asks for {image_size}x{image_size}; recollect with "
                             f"--image-size {image_size} (images are not resized)")
    for d in demos:
        if not d.episodes:
            continue
        with _open_h5(d.folder / "observations.h5") as f:
            name = f"traj_{d.episodes[0]['episode_id']}"
            if name not in f:
                raise ValueError(f"{d.folder}/observations.h5 lacks {name}, which its annotations list")
            for c in cameras:
                if c not in f[name]:
                    raise ValueError(f"camera '{c}' not present in {d.folder}/observations.h5 (stored: "
                                     f"{sorted(k for k in f[name] if isinstance(f[name][k], h5py.Group))})")
                shape = tuple(f[name][c]["rgb"].shape[1:3])
                if shape != (image_size, image_size):
                    raise ValueError(f"image size mismatch: {d.folder}/observations.h5 stores {shape} '{c}' "
                                     f"images, the training set asks for {image_size}x{image_size}")
    return cameras, int(image_size)


def _split_episodes(keys_by_task: dict[str, list[tuple]], val_fraction: float, seed: int) -> set[tuple]:
    """The validation episodes: per task a seeded draw of round(val_fraction * n) (>= 1, <= n - 1)."""
    val: set[tuple] = set()
    for task, keys in keys_by_task.items():
        n = len(keys)
        if val_fraction <= 0 or n < 2:
            continue
        n_val = min(max(1, int(np.floor(val_fraction * n + 0.5))), n - 1)
        rng = np.random.default_rng([seed, zlib.crc32(task.encode())])
        for i in rng.permutation(n)[:n_val]:
            val.add(keys[i])
    return val


# ---------------------------------------------------------------------------------------------- trajectories
def resample_path(positions: np.ndarray, quats: np.ndarray, gripper: np.ndarray, target: np.ndarray,
                  traj_len: int, rot_weight: float = 0.1) -> np.ndarray:
    """Resample a dense TCP path to `traj_len` points ending exactly at `target`; returns (T, 8).

    `positions` (M, 3), `quats` (M, 4) wxyz and `gripper` (M,) are the recorded frames from the
    current observation to the one where the target keypose was reached; `target` is the
    commanded keypose [xyz, wxyz, open].
    - Parameter: arc length of the path, with rotation counted as `rot_weight` metres per
      radian (so a pure rotation, e.g. turning a tap, still spreads its points); points are
      evenly spaced in it, positions linear and rotations slerped between recorded frames. A
      path that does not move at all (a gripper-only keypose) is parameterised by time.
    - The executor stops within ~1 cm of a commanded keypose, so the recorded path ends near,
      not at, the target: the residual is spread along the path in proportion to the
      parameter (position offset and rotation slerped from identity), which keeps point 0 the
      current pose and makes point T - 1 the target.
    - Gripper: point j takes the command in effect at the first recorded frame that reaches
      its path position, and the last point takes the target's. The training set passes the
      path only up to the gripper command change when the gripper actuates with the arm held
      still (as the experts do: move, then actuate), so there every point but the last carries
      the current state and the change happens at the end, where the executor would actuate.
      Commanding the target's state along the whole path instead would, e.g., close the
      fingers while still approaching a grasp.
    """
    p = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    q = quat_normalize(np.asarray(quats, dtype=np.float64).reshape(-1, 4))
    g = np.asarray(gripper, dtype=np.float64).reshape(-1)
    target = np.asarray(target, dtype=np.float64).reshape(8)
    if traj_len < 2:
        raise ValueError(f"traj_len must be >= 2, got {traj_len}")
    m = len(p)
    if m == 1:
        p, q, g, m = np.repeat(p, 2, 0), np.repeat(q, 2, 0), np.repeat(g, 2, 0), 2
    for i in range(1, m):  # one hemisphere along the path
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1) + rot_weight * quat_angle(q[1:], q[:-1])
    s = np.concatenate([[0.0], np.cumsum(seg)])
    u = s / s[-1] if s[-1] > 1e-9 else np.linspace(0.0, 1.0, m)
    # Bend the path onto the target.
    tq = quat_normalize(target[3:7])
    corr = quat_multiply(tq, quat_conjugate(q[-1]))
    if corr[0] < 0:
        corr = -corr
    p = p + u[:, None] * (target[:3] - p[-1])
    q = quat_multiply(quat_slerp(np.array([1.0, 0.0, 0.0, 0.0]), corr, u), q)
    # Resample at evenly spaced parameters.
    uj = np.linspace(0.0, 1.0, traj_len)
    keep = np.concatenate([[True], np.diff(u) > 0])
    uk, pk, qk = u[keep], p[keep], q[keep]
    out = np.empty((traj_len, 8))
    for axis in range(3):
        out[:, axis] = np.interp(uj, uk, pk[:, axis])
    idx = np.clip(np.searchsorted(uk, uj, side="right") - 1, 0, len(uk) - 2) if len(uk) > 1 else np.zeros(traj_len, int)
    for j, (t, i) in enumerate(zip(uj, idx, strict=True)):
        if len(uk) == 1:
            out[j, 3:7] = qk[0]
            continue
        frac = np.clip((t - uk[i]) / (uk[i + 1] - uk[i]), 0.0, 1.0)
        out[j, 3:7] = quat_slerp(qk[i], qk[i + 1], np.array([frac]))[0]
    out[:, 3:7] = quat_normalize(out[:, 3:7])
    first = np.clip(np.searchsorted(u, uj, side="left"), 0, m - 1)
    out[:, 7] = g[first]
    out[-1] = np.concatenate([target[:3], tq, [float(target[7] > 0.5)]])
    return out


# ---------------------------------------------------------------------------------------------- building
@dataclass
class _EpisodeData:
    key: tuple  # (folder, episode_id)
    task: str
    ann: dict
    proprio: np.ndarray  # (K, nhist, 8)
    keypose: np.ndarray  # (K, 8)
    trajectory: np.ndarray  # (K, T, 8)
    referent: np.ndarray  # (K, 3), NaN where no referent was recorded


def referent_positions(ep: dict, keyposes: np.ndarray) -> np.ndarray:
    """Per keypose k (K, 3): the point of the referent recorded at observation frame k that is nearest keypose
    k's position (a group, such as the blocks of one colour, has a point per member); NaN rows where the task
    declares no referent or the demos predate the record."""
    out = np.full((len(keyposes), 3), np.nan)
    records = ep.get("referents") or []
    for k in range(min(len(records), len(keyposes))):
        if records[k]:
            points = np.asarray(records[k]["points"], dtype=np.float64).reshape(-1, 3)
            out[k] = points[np.argmin(np.linalg.norm(points - keyposes[k, :3], axis=1))]
    return out


def _episode_targets(demo: _Demo, ep: dict, obs: h5py.Group, traj: h5py.Group, nhist: int,
                     traj_len: int) -> _EpisodeData:
    where = f"{demo.folder} episode {ep['episode_id']}"
    keyposes = np.asarray(ep["keyposes"], dtype=np.float64)
    steps = list(ep["keypose_steps"])
    if keyposes.ndim != 2 or keyposes.shape[1] != 8 or len(keyposes) != len(steps) or not steps:
        raise ValueError(f"{where}: annotations need one 8-vector keypose per keypose step (got {keyposes.shape}, "
                         f"{len(steps)} steps)")
    frames = [0, *steps]
    stored = obs["frame"][:].tolist()
    if stored != frames:
        raise ValueError(f"{where}: observations.h5 frames {stored} do not match the annotated frames {frames}")
    k_count = len(steps)
    proprio_rows = obs["proprio"][:].astype(np.float32)
    hist = np.stack([proprio_rows[[max(0, k - nhist + 1 + j) for j in range(nhist)]] for k in range(k_count)])
    if "panda" not in traj.get("env_states/articulations", {}):
        raise ValueError(f"{where}: trajectory.h5 has no env_states/articulations/panda (needed for the TCP path)")
    actions = traj["actions"][:]
    qpos = traj["obs/agent/qpos"][:]
    root = traj["env_states/articulations/panda"][:, :7].astype(np.float64)
    if len(actions) < frames[-1] or len(qpos) < frames[-1] + 1:
        raise ValueError(f"{where}: trajectory.h5 has {len(actions)} steps, fewer than the annotated {frames[-1]}")
    tcp = tcp_poses(qpos[:frames[-1] + 1], root[:frames[-1] + 1])
    initially_open = float((qpos[0, 7] + qpos[0, 8]) / 0.08 > 0.5)
    gripper = np.concatenate([[initially_open], (actions[:frames[-1], 7] > 0).astype(np.float64)])
    arm_step = np.concatenate([[np.inf], np.abs(np.diff(actions[:frames[-1], :7], axis=0)).max(axis=1)])
    trajs = []
    for k, (a, b) in enumerate(zip(frames[:-1], frames[1:], strict=True)):
        end = b
        change = np.flatnonzero(gripper[a + 1:b + 1] != gripper[a])
        if len(change):
            c = a + 1 + int(change[0])  # first frame under the new gripper command (action c - 1)
            if np.all(arm_step[c:b] < _HOLD_STEP):  # actuated at rest: the path ends where the arm stopped
                end = c - 1
        trajs.append(resample_path(tcp[a:end + 1, :3], tcp[a:end + 1, 3:], gripper[a:end + 1], keyposes[k],
                                   traj_len))
    trajs = np.stack(trajs)
    target = keyposes.copy()
    target[:, 3:7] = quat_normalize(target[:, 3:7])
    target[:, 7] = (target[:, 7] > 0.5).astype(np.float64)
    return _EpisodeData((str(demo.folder), int(ep["episode_id"])), demo.task, ep, hist, target.astype(np.float32),
                        trajs.astype(np.float32), referent_positions(ep, keyposes).astype(np.float32))


def _sample_language(ann: dict, frames: Sequence[int]) -> tuple[list[int], list[str]]:
    """(variation, instruction) of the samples observed at `frames` of one episode.

    A single-instruction demo has one of each. A play demo (`mdda collect-play`) has `segments`:
    a sample takes the instruction and variation (the subtask's index) of the segment it starts in
    (start_step <= frame < done_step), the subtask being done from there."""
    segments = ann.get("segments")
    if not segments:
        return [int(ann.get("variation", 0))] * len(frames), [str(ann["instruction"])] * len(frames)
    variations, instructions = [], []
    for f in frames:
        seg = next((s for s in segments if s["start_step"] <= f < s["done_step"]), segments[-1])
        variations.append(int(seg["variation"]))
        instructions.append(str(seg["instruction"]))
    return variations, instructions


def _scene_bounds(depth: np.ndarray, intrinsic: np.ndarray, cam2world: np.ndarray, lo: np.ndarray,
                  hi: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    xyz = unproject_depth(depth.astype(np.float32) / 1000.0, intrinsic.astype(np.float64),
                          cam2world.astype(np.float64))
    pts = xyz[depth > 0]
    pts = pts[np.all((pts >= lo) & (pts <= hi), axis=1)]
    if not len(pts):
        return None
    return pts.min(0), pts.max(0)


def build_training_set(
    demo_dirs: Sequence[str | os.PathLike],
    out_path: str | os.PathLike,
    cameras: Sequence[str] | None = None,
    image_size: int | None = None,
    nhist: int = 3,
    traj_len: int = 20,
    val_fraction: float = 0.1,
    seed: int = 0,
    crop_margin: float = 0.1,
    margin: float = 0.05,
    progress: bool = False,
) -> dict:
    """Build the keypose training set at `out_path` from demo folders; returns a summary dict.

    `cameras` default to those every demo has (in the first demo's order); `image_size` to the
    demos' own (images are never resized). Workspace bounds (`DatasetStats`), from the training
    split only: let G be every gripper position of it (proprio histories, target keyposes,
    trajectory points); the crop is G's bounding box grown by `crop_margin` metres on every
    side; the bounds are the bounding box of G and of every valid scene point (depth > 0) of
    the training observations that lies inside the crop, grown by `margin` metres. Cameras,
    image size, tasks, instructions and `num_samples` describe the whole file.
    The file is written to a temporary name next to `out_path` and renamed into place only
    when complete.
    """
    t0 = time.perf_counter()
    if nhist < 1:
        raise ValueError(f"nhist must be >= 1, got {nhist}")
    if traj_len < 2:
        raise ValueError(f"traj_len must be >= 2, got {traj_len}")
    if not 0.0 <= val_fraction < 1.0:
        raise ValueError(f"val_fraction must be in [0, 1), got {val_fraction}")
    if crop_margin < 0 or margin <= 0:
        raise ValueError(f"need crop_margin >= 0 and margin > 0, got {crop_margin}, {margin}")
    demos = [_load_demo(f) for f in find_demo_folders(demo_dirs)]
    if not any(d.episodes for d in demos):
        raise ValueError(f"no demos found: the annotations in {[str(d.folder) for d in demos]} list no episodes")
    demos = [d for d in demos if d.episodes]
    cameras, image_size = _check_demos(demos, cameras, image_size)
    out_path = Path(out_path)
    check_writable_dir(out_path.parent)

    tasks = sorted({d.task for d in demos})
    demos.sort(key=lambda d: (d.task, str(d.folder)))
    keys_by_task: dict[str, list[tuple]] = {}
    for d in demos:
        keys_by_task.setdefault(d.task, []).extend((str(d.folder), int(e["episode_id"])) for e in d.episodes)
    val_keys = _split_episodes(keys_by_task, val_fraction, seed)

    # Pass 1 (no images): targets, proprio histories, trajectories.
    episodes: list[_EpisodeData] = []
    for d in demos:
        with _open_h5(d.folder / "observations.h5") as obs, _open_h5(d.folder / "trajectory.h5") as tr:
            for ep in d.episodes:
                name = f"traj_{ep['episode_id']}"
                if name not in obs or name not in tr:
                    raise ValueError(f"{d.folder}: episode {ep['episode_id']} is annotated but missing from "
                                     f"{'observations.h5' if name not in obs else 'trajectory.h5'}")
                missing = [c for c in cameras if c not in obs[name]]
                if missing:
                    raise ValueError(f"camera(s) {missing} not present in {d.folder}/observations.h5 {name}")
                episodes.append(_episode_targets(d, ep, obs[name], tr[name], nhist, traj_len))
    train_eps = [e for e in episodes if e.key not in val_keys]
    grip = np.concatenate([np.concatenate([e.proprio[..., :3].reshape(-1, 3), e.keypose[:, :3],
                                           e.trajectory[..., :3].reshape(-1, 3)]) for e in train_eps])
    crop_lo, crop_hi = grip.min(0) - crop_margin, grip.max(0) + crop_margin
    lo, hi = grip.min(0).astype(np.float64), grip.max(0).astype(np.float64)

    num_samples = sum(len(e.keypose) for e in episodes)
    instructions = sorted({str(seg["instruction"]) for e in episodes for seg in e.ann.get("segments", [e.ann])})
    tmp = out_path.with_name(f".{out_path.name}.tmp-{os.getpid()}")
    try:
        with h5py.File(tmp, "w") as f:
            s = f.create_group("samples")
            cam_ds = {}
            for c in cameras:
                g = s.create_group(f"cameras/{c}")
                h = w = image_size
                cam_ds[c] = (
                    g.create_dataset("rgb", (num_samples, h, w, 3), np.uint8, chunks=(1, h, w, 3), **_GZIP),
                    g.create_dataset("depth_mm", (num_samples, h, w), np.uint16, chunks=(1, h, w), **_GZIP),
                    g.create_dataset("intrinsic", (num_samples, 3, 3), np.float32),
                    g.create_dataset("cam2world", (num_samples, 4, 4), np.float32),
                )
            cols: dict[str, list] = {k: [] for k in ("proprio", "keypose", "trajectory", "referent_position",
                                                     "episode", "keypose_index", "frame", "task_id", "variation",
                                                     "instruction")}
            ep_rows: dict[str, list] = {k: [] for k in ("task", "folder", "episode_id", "episode_seed", "variation",
                                                        "instruction", "split", "first_sample", "num_samples")}
            start = 0
            for ei, e in enumerate(episodes):
                k_count = len(e.keypose)
                is_train = e.key not in val_keys
                with h5py.File(Path(e.key[0]) / "observations.h5", "r") as obs:
                    og = obs[f"traj_{e.key[1]}"]
                    for c in cameras:
                        rgb_ds, depth_ds, k_ds, t_ds = cam_ds[c]
                        src = og[c]
                        depth = src["depth_mm"][:k_count]
                        intr, c2w = src["intrinsic"][:k_count], src["cam2world"][:k_count]
                        rgb_ds[start:start + k_count] = src["rgb"][:k_count]
                        depth_ds[start:start + k_count] = depth
                        k_ds[start:start + k_count] = intr
                        t_ds[start:start + k_count] = c2w
                        if is_train:
                            for r in range(k_count):
                                b = _scene_bounds(depth[r], intr[r], c2w[r], crop_lo, crop_hi)
                                if b is not None:
                                    lo, hi = np.minimum(lo, b[0]), np.maximum(hi, b[1])
                frames = [0, *e.ann["keypose_steps"]]
                cols["proprio"].append(e.proprio)
                cols["keypose"].append(e.keypose)
                cols["trajectory"].append(e.trajectory)
                cols["referent_position"].append(e.referent)
                cols["episode"].append(np.full(k_count, ei))
                cols["keypose_index"].append(np.arange(k_count))
                cols["frame"].append(np.asarray(frames[:k_count]))
                cols["task_id"].append(np.full(k_count, tasks.index(e.task)))
                sample_variations, sample_instructions = _sample_language(e.ann, frames[:k_count])
                cols["variation"].append(np.asarray(sample_variations))
                cols["instruction"].extend(sample_instructions)
                for k, v in (("task", e.task), ("folder", e.key[0]), ("episode_id", e.key[1]),
                             ("episode_seed", int(e.ann.get("episode_seed", -1))),
                             ("variation", int(e.ann.get("variation", 0))), ("instruction", str(e.ann["instruction"])),
                             ("split", "train" if is_train else "val"), ("first_sample", start),
                             ("num_samples", k_count)):
                    ep_rows[k].append(v)
                start += k_count
                if progress:
                    print(f"\r{ei + 1}/{len(episodes)} episodes, {start}/{num_samples} samples", end="", flush=True)
            if progress:
                print()
            for k in ("proprio", "keypose", "trajectory", "referent_position"):
                s.create_dataset(k, data=np.concatenate(cols[k]).astype(np.float32))
            for k in ("episode", "keypose_index", "frame", "task_id", "variation"):
                s.create_dataset(k, data=np.concatenate(cols[k]).astype(np.int64))
            s.create_dataset("instruction", data=np.array(cols["instruction"], dtype=object), dtype=_STR)
            eg = f.create_group("episodes")
            for k, v in ep_rows.items():
                if k in ("task", "folder", "instruction", "split"):
                    eg.create_dataset(k, data=np.array(v, dtype=object), dtype=_STR)
                else:
                    eg.create_dataset(k, data=np.asarray(v, dtype=np.int64))
            episode_split = np.array(ep_rows["split"])
            sample_split = episode_split[np.concatenate(cols["episode"])]
            split_counts = {}
            for name in SPLITS:
                idx = np.flatnonzero(sample_split == name).astype(np.int64)
                f.create_dataset(f"splits/{name}", data=idx)
                split_counts[name] = len(idx)
            stats = DatasetStats(
                workspace_min=[float(x) for x in lo - margin], workspace_max=[float(x) for x in hi + margin],
                cameras=list(cameras), image_size=int(image_size), tasks=tasks, instructions=instructions,
                num_samples=int(num_samples))
            config = dict(cameras=list(cameras), image_size=int(image_size), nhist=nhist, traj_len=traj_len,
                          val_fraction=val_fraction, seed=seed, crop_margin=crop_margin, margin=margin,
                          xyz_storage="depth_mm+intrinsic+cam2world", keyposes="expert annotations")
            f.attrs["format"] = FORMAT
            f.attrs["version"] = VERSION
            f.attrs["config"] = json.dumps(config)
            f.attrs["stats"] = json.dumps(stats.to_dict())
            f.attrs["sources"] = json.dumps([str(d.folder) for d in demos])
            f.attrs["provenance"] = json.dumps(provenance())
        os.replace(tmp, out_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    seconds = time.perf_counter() - t0
    return {
        "path": str(out_path), "num_samples": int(num_samples), "num_episodes": len(episodes),
        "splits": split_counts, "tasks": tasks, "seconds": seconds, "samples_per_s": num_samples / seconds,
        "stats": stats.to_dict(),
    }


# ---------------------------------------------------------------------------------------------- CLI
def build_dataset_cli(
    demo_folders: list[Path],
    out: Path,
    cameras: tuple[str, ...] | None = None,
    image_size: int | None = None,
    nhist: int = 3,
    traj_len: int = 20,
    val_fraction: float = 0.1,
    seed: int = 0,
) -> dict:
    """Build a keypose training set at OUT from demo folders (task folders or `mdda collect` OUT folders).

    One sample per expert keypose (observation at the keypose's start, target = the keypose);
    splits by episode, seeded by --seed; workspace bounds and the task and instruction lists
    are stored in the file.

    Args:
        demo_folders: demo folders: task folders, or the OUT folders of `mdda collect`.
        out: the training set file (.h5).
        cameras: cameras to keep (default: those every demo has).
        image_size: the image size the demos must have (default: theirs; images are never resized).
        nhist: proprioception history length per sample.
        traj_len: poses per target trajectory (trajectory-mode policies).
        val_fraction: fraction of each task's episodes kept for validation.
        seed: seed of the train/validation split.
    """
    summary = build_training_set(demo_folders, out, cameras=cameras, image_size=image_size, nhist=nhist,
                                 traj_len=traj_len, val_fraction=val_fraction, seed=seed, progress=True)
    st = summary["stats"]
    print(f"wrote {summary['path']}: {summary['num_samples']} samples from {summary['num_episodes']} episodes of "
          f"{len(summary['tasks'])} task(s) (train {summary['splits']['train']}, val {summary['splits']['val']}) "
          f"in {summary['seconds']:.1f} s ({summary['samples_per_s']:.1f} samples/s)")
    print(f"cameras {st['cameras']} at {st['image_size']}x{st['image_size']}; workspace "
          f"min {np.round(st['workspace_min'], 3).tolist()} max {np.round(st['workspace_max'], 3).tolist()}")
    return summary
