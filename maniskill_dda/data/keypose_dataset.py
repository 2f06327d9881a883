"""The torch Dataset over a keypose training set (see `maniskill_dda.data.training_set`).

`KeyposeDataset` reads a file built by `build_training_set` lazily and yields the batch
layout of `maniskill_dda.policies.base`; `collate` stacks its samples into batches.
World xyz is rebuilt on read from the stored millimetre depth and camera model with the
same unprojection as the live observation (`geometry.unproject_depth`).
Augmentation (`KeyposeDataset(augment=True)`): `augment_space="image"` applies
`maniskill_dda.data.augmentation.rescale_crop`, `"scene"` a random rigid motion of the scene
(`maniskill_dda.data.augmentation.random_scene_motion`) that leaves the images as they are.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch
from torch.utils.data import Dataset

from maniskill_dda.data.augmentation import AUGMENT_SPACES, random_scene_motion, rescale_crop
from maniskill_dda.data.keyposes import merge_actuation as merge_actuation_samples
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.data.training_set import FORMAT, SPLITS, VERSION


class _RayCache:
    """`geometry.unproject_depth` with the per-pixel ray factors cached per intrinsic matrix.

    The arithmetic is the same, operation for operation, so the xyz is bit-identical to it.
    """

    def __init__(self) -> None:
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    def unproject(self, depth: np.ndarray, intrinsic: np.ndarray, cam2world: np.ndarray) -> np.ndarray:
        depth = np.asarray(depth, dtype=np.float64)
        intrinsic = np.asarray(intrinsic, dtype=np.float64)
        key = intrinsic.tobytes() + bytes(depth.shape)
        if key not in self._cache:
            h, w = depth.shape
            u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
            self._cache[key] = ((u - intrinsic[0, 2]) / intrinsic[0, 0], (v - intrinsic[1, 2]) / intrinsic[1, 1])
        ru, rv = self._cache[key]
        cam2world = np.asarray(cam2world, dtype=np.float64)
        cam = np.stack([ru * depth, rv * depth, depth], -1)
        return (cam @ cam2world[:3, :3].T + cam2world[:3, 3]).astype(np.float32)


def resample_trajectories(paths: np.ndarray, traj_len: int) -> np.ndarray:
    """Stored trajectories (S, T, 8) resampled to `traj_len` points along the same path (evenly in its
    arc length, `training_set.resample_path`), each still from the current pose to its target."""
    from maniskill_dda.data.training_set import resample_path

    out = np.empty((len(paths), traj_len, paths.shape[2]), dtype=paths.dtype)
    for i, p in enumerate(paths.astype(np.float64)):
        out[i] = resample_path(p[:, :3], p[:, 3:7], p[:, 7], p[-1], traj_len)
    return out


class KeyposeDataset(Dataset):
    """Samples of a training set built by `build_training_set`, in the policies' batch layout.

    Images are read lazily (the HDF5 file is opened once per process, so DataLoader workers
    each get their own handle); the small per-sample arrays are loaded at construction.
    `traj_mode` returns the resampled path as the action (T = traj_len) instead of the next
    keypose (T = 1). `augment` applies `rescale_crop` (``augment_space="image"``) or, with
    ``augment_space="scene"``, a random yaw of up to `max_yaw` radians about the vertical axis
    through the workspace centre and a shift of up to `max_shift` metres per axis, to the xyz
    maps, the proprioception, the target poses and the referent alike. `nhist` keeps the most recent `nhist` of
    the stored proprio steps, and `traj_len` resamples the stored paths to that many points
    (`resample_trajectories`), so one training set serves policies that read fewer steps or
    predict shorter trajectories than it was built with. `merge_actuation` folds each gripper-only
    keypose into the move before it (:func:`~maniskill_dda.data.keyposes.merge_actuation`): the move
    takes the new gripper state, the gripper-only sample is left out and the histories and keypose
    indices are rebuilt from the samples kept (keypose mode only).
    """

    def __init__(self, path: str | os.PathLike, split: str = "train", cameras: Sequence[str] | None = None,
                 augment: bool = False, traj_mode: bool = False,
                 scale_range: tuple[float, float] = (0.75, 1.25), nhist: int | None = None,
                 traj_len: int | None = None, augment_space: str = "image", max_yaw: float = 0.1,
                 max_shift: float = 0.03, merge_actuation: bool = False) -> None:
        if merge_actuation and traj_mode:
            raise ValueError("merge_actuation folds gripper-only keyposes into the move before them, a keypose-mode "
                             "change; trajectory mode keeps its paths as recorded: set merge_actuation=false")
        if augment_space not in AUGMENT_SPACES:
            raise ValueError(f"unknown augment_space {augment_space!r}; choose from {list(AUGMENT_SPACES)}")
        if max_yaw < 0 or max_shift < 0:
            raise ValueError(f"max_yaw and max_shift must be >= 0, got {max_yaw} and {max_shift}")
        self.augment_space, self.max_yaw, self.max_shift = augment_space, float(max_yaw), float(max_shift)
        self.path = Path(path)
        if not self.path.is_file():
            raise ValueError(f"training set not found: {self.path} (build it with build_training_set)")
        if split not in SPLITS:
            raise ValueError(f"unknown split '{split}'; choose from {list(SPLITS)}")
        try:
            f = h5py.File(self.path, "r")
        except OSError as e:
            raise ValueError(f"cannot read training set {self.path}: it is not a readable HDF5 file ({e}); rebuild it "
                             "with `mdda build-dataset`") from e
        with f:
            if f.attrs.get("format") != FORMAT:
                raise ValueError(f"{self.path} is not a maniskill-dda keypose training set")
            if int(f.attrs.get("version", 0)) != VERSION:
                raise ValueError(f"{self.path} has training-set format version {f.attrs.get('version')}, this code "
                                 f"reads version {VERSION}; rebuild it with build_training_set")
            self.config = json.loads(f.attrs["config"])
            self._stats = DatasetStats.from_dict(json.loads(f.attrs["stats"]))
            stored = list(self.config["cameras"])
            self.cameras = tuple(stored if cameras is None else cameras)
            unknown = [c for c in self.cameras if c not in stored]
            if unknown or not self.cameras:
                raise ValueError(f"unknown camera(s) {unknown or list(self.cameras)} for {self.path}; "
                                 f"it stores {stored}")
            self.indices = f[f"splits/{split}"][:]
            if len(self.indices) == 0:
                raise ValueError(f"split '{split}' of {self.path} has no samples "
                                 f"(built with val_fraction={self.config['val_fraction']}); rebuild with more "
                                 "episodes or another val_fraction")
            s = f["samples"]
            proprio = s["proprio"][:][self.indices]
            if nhist is not None:
                if nhist > proprio.shape[1]:
                    raise ValueError(f"the policy reads {nhist} proprio steps but {self.path} stores "
                                     f"{proprio.shape[1]}; rebuild it with --nhist {nhist}")
                proprio = proprio[:, proprio.shape[1] - nhist:]  # the most recent nhist, oldest first
            merged = None
            if merge_actuation:
                keep, targets, proprio, index = merge_actuation_samples(
                    s["episode"][:][self.indices], s["keypose_index"][:][self.indices],
                    s["keypose"][:][self.indices], proprio)
                self.indices, merged = self.indices[keep], (targets, index)
            self._proprio = torch.from_numpy(np.ascontiguousarray(proprio))
            key = "trajectory" if traj_mode else "keypose"
            action = s[key][:][self.indices]
            if traj_mode and traj_len is not None and traj_len != action.shape[1]:
                action = resample_trajectories(action, traj_len)
            if merged is not None:
                action = merged[0]
            self._action = torch.from_numpy(action if traj_mode else action[:, None])
            # sets built before referents were recorded read as NaN: no referent known
            referent = s["referent_position"][:][self.indices] if "referent_position" in s else \
                np.full((len(self.indices), 3), np.nan, dtype=np.float32)
            self._referent = torch.from_numpy(np.ascontiguousarray(referent))
            self._task_id = torch.from_numpy(s["task_id"][:][self.indices])
            #: each sample's task name (``task_id`` indexes the set's sorted task list)
            self.task_names = np.asarray(self._stats.tasks, dtype=object)[self._task_id.numpy()]
            self._variation = torch.from_numpy(s["variation"][:][self.indices])
            self.keypose_index = s["keypose_index"][:][self.indices] if merged is None else merged[1]
            self._instruction = [str(x) for x in s["instruction"].asstr()[:][self.indices]]
            self.episodes = s["episode"][:][self.indices]
            self._intrinsic = np.stack([s[f"cameras/{c}/intrinsic"][:][self.indices] for c in self.cameras], 1)
            self._cam2world = np.stack([s[f"cameras/{c}/cam2world"][:][self.indices] for c in self.cameras], 1)
        self._rays = _RayCache()
        # the scene augmentation turns the scene about the workspace centre
        self._pivot = (torch.tensor(self._stats.workspace_min, dtype=torch.float64)
                       + torch.tensor(self._stats.workspace_max, dtype=torch.float64)) / 2
        self._images: list = []
        self.split, self.augment, self.traj_mode, self.scale_range = split, augment, traj_mode, scale_range
        self._h5: h5py.File | None = None
        self._pid: int | None = None

    @property
    def stats(self) -> DatasetStats:
        """The training set's DatasetStats (workspace bounds, cameras, tasks, instructions)."""
        return self._stats

    def __len__(self) -> int:
        return len(self.indices)

    def _file(self) -> h5py.File:
        if self._h5 is None or self._pid != os.getpid():
            self._h5 = h5py.File(self.path, "r")
            self._pid = os.getpid()
            cams = self._h5["samples/cameras"]
            self._images = [(cams[c]["rgb"], cams[c]["depth_mm"]) for c in self.cameras]
        return self._h5

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_h5"], state["_pid"], state["_images"] = None, None, []
        return state

    def close(self) -> None:
        """Close this process's file handle (reopened on the next read)."""
        if self._h5 is not None:
            self._h5.close()
            self._h5 = None

    def __getitem__(self, i: int) -> dict[str, Any]:
        if not -len(self) <= i < len(self):
            raise IndexError(f"sample {i} out of range for a split of {len(self)}")
        row = int(self.indices[i])
        self._file()
        rgbs, xyzs = [], []
        for v, (rgb_ds, depth_ds) in enumerate(self._images):
            depth = depth_ds[row].astype(np.float32) / 1000.0
            xyzs.append(self._rays.unproject(depth, self._intrinsic[i, v], self._cam2world[i, v]))
            rgbs.append(rgb_ds[row])
        rgb = torch.from_numpy(np.stack(rgbs)).permute(0, 3, 1, 2).float().div_(255.0)
        xyz = torch.from_numpy(np.stack(xyzs)).permute(0, 3, 1, 2).contiguous()
        proprio, action, referent = self._proprio[i], self._action[i], self._referent[i]
        if self.augment and self.augment_space == "image":
            rgb, xyz = rescale_crop(rgb, xyz, self.scale_range)
        elif self.augment:
            motion = random_scene_motion(self.max_yaw, self.max_shift, self._pivot)
            xyz, proprio, action = motion.xyz_maps(xyz), motion.poses(proprio), motion.poses(action)
            referent = motion.points(referent)
        return {
            "rgb": rgb.contiguous(),
            "xyz": xyz.contiguous(),
            "proprio": proprio,
            "action": action,
            "referent_position": referent,
            "instruction": self._instruction[i],
            "task_id": self._task_id[i],
            "variation": self._variation[i],
            "keypose_index": int(self.keypose_index[i]),
        }


def sample_column(dataset: Any, name: str, missing: Any) -> np.ndarray:
    """A per-sample attribute (``keypose_index``, ``task_names``) of a dataset, a ConcatDataset of them or
    a wrapper that forwards it; `missing` for each sample of a part that lacks it."""
    columns = []
    for part in getattr(dataset, "datasets", [dataset]):
        if hasattr(part, name):
            columns.append(np.asarray(getattr(part, name)))
        else:
            columns.append(np.full(len(part), missing, dtype=object if missing is None else None))
    return np.concatenate(columns)


def collate(samples: list[dict[str, Any]]) -> dict[str, Any]:
    """Stack samples into a batch: tensors along a new dim 0 (a tuple of tensors element-wise), instructions
    into a list."""
    if not samples:
        raise ValueError("cannot collate an empty list of samples")
    batch: dict[str, Any] = {}
    for k in samples[0]:
        if k == "instruction":
            batch[k] = [s[k] for s in samples]
        elif k == "keypose_index":
            batch[k] = torch.tensor([s[k] for s in samples], dtype=torch.long)
        elif isinstance(samples[0][k], tuple):  # e.g. cached image features: one tensor per stage
            batch[k] = tuple(torch.stack(parts) for parts in zip(*(s[k] for s in samples), strict=True))
        else:
            batch[k] = torch.stack([s[k] for s in samples])
    return batch
