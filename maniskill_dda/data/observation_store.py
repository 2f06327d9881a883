"""HDF5 storage of posed RGB-D observations (one group per episode, one row per stored frame).

Per camera: `rgb` uint8 (K, H, W, 3), `depth_mm` uint16 (K, H, W) (ManiSkill's own
millimetre precision), `intrinsic` (K, 3, 3) and `cam2world` (K, 4, 4); per episode:
`proprio` (K, 8) and `frame` (K,) the trajectory step of each row. World xyz is rebuilt
on load with the same unprojection the live observation uses.
"""

from __future__ import annotations

import h5py
import numpy as np

from maniskill_dda.geometry import unproject_depth
from maniskill_dda.observation import CameraView, PosedObservation

_COMPRESS = dict(compression="gzip", compression_opts=4)


def write_observations(group: h5py.Group, frames: list[int], observations: list[PosedObservation]) -> None:
    """Store `observations` (taken at trajectory steps `frames`) under `group`."""
    if len(frames) != len(observations) or not observations:
        raise ValueError("need one trajectory frame index per observation, and at least one observation")
    group.create_dataset("frame", data=np.asarray(frames, dtype=np.int64))
    group.create_dataset("proprio", data=np.stack([o.proprio[-1] for o in observations]).astype(np.float32))
    group.attrs["instruction"] = observations[0].instruction
    for name in observations[0].cameras:
        views = [o.cameras[name] for o in observations]
        cam = group.create_group(name)
        h, w = views[0].rgb.shape[:2]
        cam.create_dataset("rgb", data=np.stack([v.rgb for v in views]), chunks=(1, h, w, 3), **_COMPRESS)
        depth = np.stack([np.round(v.depth * 1000.0) for v in views]).clip(0, 65535).astype(np.uint16)
        cam.create_dataset("depth_mm", data=depth, chunks=(1, h, w), **_COMPRESS)
        if views[0].seg is not None:
            seg = np.stack([v.seg for v in views]).astype(np.int16)
            cam.create_dataset("seg", data=seg, chunks=(1, h, w), **_COMPRESS)
        cam.create_dataset("intrinsic", data=np.stack([v.intrinsic for v in views]).astype(np.float32))
        cam.create_dataset("cam2world", data=np.stack([v.cam2world for v in views]).astype(np.float32))


def read_observation(group: h5py.Group, row: int, proprio_history: np.ndarray | None = None,
                     cameras: tuple[str, ...] | None = None) -> PosedObservation:
    """Load row `row` of an episode group as a PosedObservation (xyz recomputed from depth)."""
    names = [k for k in group.keys() if isinstance(group[k], h5py.Group)] if cameras is None else list(cameras)
    views = {}
    for name in names:
        if name not in group:
            raise KeyError(f"camera '{name}' was not stored in this demo (stored: {sorted(group.keys())})")
        cam = group[name]
        depth = cam["depth_mm"][row].astype(np.float32) / 1000.0
        intrinsic = cam["intrinsic"][row].astype(np.float64)
        cam2world = cam["cam2world"][row].astype(np.float64)
        views[name] = CameraView(
            rgb=cam["rgb"][row],
            xyz=unproject_depth(depth, intrinsic, cam2world),
            intrinsic=intrinsic.astype(np.float32),
            cam2world=cam2world.astype(np.float32),
            depth=depth,
            seg=cam["seg"][row].astype(np.int32) if "seg" in cam else None,
        )
    proprio = proprio_history if proprio_history is not None else group["proprio"][row][None]
    return PosedObservation(cameras=views, proprio=np.asarray(proprio, np.float32),
                            instruction=str(group.attrs["instruction"]))
