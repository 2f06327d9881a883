"""The posed RGB-D observation contract shared by every task and every policy.

A task exposes ManiSkill's `rgb+depth+segmentation` sensor data; `build_observation`
turns it into per-camera rgb, world xyz, intrinsics and extrinsics, plus proprioception
(end-effector pose in wxyz and gripper openness, with a history) and the instruction.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from maniskill_dda.geometry import unproject_depth

PROPRIO_DIM = 8  # xyz (3) + quaternion wxyz (4) + gripper openness (1)


@dataclass
class CameraView:
    """One camera's posed RGB-D frame: colour, per-pixel world xyz and the camera model."""

    rgb: np.ndarray  # (H, W, 3) uint8
    xyz: np.ndarray  # (H, W, 3) float32, world frame
    intrinsic: np.ndarray  # (3, 3) OpenCV pinhole
    cam2world: np.ndarray  # (4, 4) OpenCV camera frame (x right, y down, z forward) to world
    depth: np.ndarray | None = None  # (H, W) float32 metres; 0 where nothing was hit
    seg: np.ndarray | None = None  # (H, W) int32 per-pixel actor/link id


@dataclass
class PosedObservation:
    """What a policy sees at one decision point."""

    cameras: dict[str, CameraView]
    proprio: np.ndarray  # (nhist, 8): [xyz, quat wxyz, gripper openness]; last row is current
    instruction: str

    @property
    def ee_position(self) -> np.ndarray:
        """Current end-effector position (3,)."""
        return self.proprio[-1, :3]

    @property
    def ee_quat(self) -> np.ndarray:
        """Current end-effector orientation, wxyz (4,)."""
        return self.proprio[-1, 3:7]

    @property
    def gripper_open(self) -> float:
        """Current gripper openness in [0, 1]."""
        return float(self.proprio[-1, 7])

    def validate(self) -> None:
        """Raise ValueError naming the first non-finite field (a NaN pixel or pose)."""
        for name, view in self.cameras.items():
            for key in ("xyz", "intrinsic", "cam2world"):
                if not np.all(np.isfinite(getattr(view, key))):
                    raise ValueError(f"observation camera '{name}' has non-finite values in '{key}'")
        if not np.all(np.isfinite(self.proprio)):
            raise ValueError("observation proprioception has non-finite values")


@dataclass
class ProprioHistory:
    """The last `nhist` proprio states; padded with the first state until it fills."""

    nhist: int = 3
    _states: deque = field(default_factory=deque)

    def reset(self) -> None:
        """Forget every state (call at episode start)."""
        self._states.clear()

    def push(self, state: np.ndarray) -> None:
        """Append one (8,) proprio state."""
        self._states.append(np.asarray(state, dtype=np.float32))
        while len(self._states) > self.nhist:
            self._states.popleft()

    def array(self) -> np.ndarray:
        """(nhist, 8) array, oldest first; repeats the oldest state while fewer were pushed."""
        if not self._states:
            raise ValueError("ProprioHistory is empty: push the current state first")
        states = list(self._states)
        states = [states[0]] * (self.nhist - len(states)) + states
        return np.stack(states)


def _first(x) -> np.ndarray:
    """Drop ManiSkill's leading env dimension and convert to numpy."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    x = np.asarray(x)
    return x[0]


def camera_view_from_maniskill(data: dict, params: dict) -> CameraView:
    """Build a CameraView from one camera's ManiSkill `sensor_data` and `sensor_param` entries.

    `data["depth"]` is ManiSkill's int16 millimetres; `params` holds `intrinsic_cv` and
    `extrinsic_cv` (world to OpenCV camera).
    """
    depth = _first(data["depth"])[..., 0].astype(np.float32) / 1000.0
    intrinsic = _first(params["intrinsic_cv"]).astype(np.float64)
    extrinsic = np.eye(4)
    extrinsic[:3, :4] = _first(params["extrinsic_cv"])
    cam2world = np.linalg.inv(extrinsic)
    xyz = unproject_depth(depth, intrinsic, cam2world)
    seg = _first(data["segmentation"])[..., 0].astype(np.int32) if "segmentation" in data else None
    return CameraView(
        rgb=_first(data["rgb"]).astype(np.uint8),
        xyz=xyz,
        intrinsic=intrinsic.astype(np.float32),
        cam2world=cam2world.astype(np.float32),
        depth=depth,
        seg=seg,
    )


def build_observation(
    sensor_data: dict,
    sensor_param: dict,
    proprio: np.ndarray,
    instruction: str,
    cameras: tuple[str, ...] | None = None,
) -> PosedObservation:
    """Assemble the posed RGB-D observation from ManiSkill sensor dictionaries.

    `proprio` is the (nhist, 8) history from `ProprioHistory.array()`; `cameras` picks and
    orders a subset (default: every camera present).
    """
    names = tuple(sensor_data) if cameras is None else tuple(cameras)
    missing = [c for c in names if c not in sensor_data]
    if missing:
        raise KeyError(
            f"cameras {missing} are not in this observation (available: {sorted(sensor_data)}); "
            "create the environment with those cameras enabled"
        )
    views = {c: camera_view_from_maniskill(sensor_data[c], sensor_param[c]) for c in names}
    return PosedObservation(cameras=views, proprio=np.asarray(proprio, np.float32), instruction=instruction)


def observation_to_batch(obs: PosedObservation, config: Any) -> dict[str, Any]:
    """One observation as a batch of one in the training layout (see :mod:`maniskill_dda.policies.base`).

    ``config`` is a policy config: its ``cameras`` are stacked in order, every map is resized
    (bilinear) to ``image_size``, and the proprioception keeps the last ``nhist`` rows (the
    oldest repeated when there are fewer, as :class:`ProprioHistory` pads). Returns CPU float32
    tensors ``rgb`` (1, V, 3, S, S) in [0, 1], ``xyz`` (1, V, 3, S, S), ``proprio`` (1, nhist, 8)
    and ``instruction`` (a list of one str). The training loop, the evaluator and every policy
    use this one conversion, so a policy sees the same tensors in both.

    Raises ValueError for a missing camera (naming it and the policy's cameras), a map of the
    wrong shape and non-finite values (naming the field).
    """
    import torch
    import torch.nn.functional as F

    cams, size = tuple(config.cameras), int(config.image_size)
    missing = [c for c in cams if c not in obs.cameras]
    if missing:
        raise ValueError(f"observation has no camera {missing[0]!r}; the policy was trained with cameras "
                         f"{list(cams)} (the observation has {sorted(obs.cameras)})")
    rgbs, xyzs = [], []
    for cam in cams:
        view = obs.cameras[cam]
        for key in ("rgb", "xyz"):
            a = np.asarray(getattr(view, key))
            if a.ndim != 3 or a.shape[-1] != 3:
                raise ValueError(f"observation field cameras[{cam!r}].{key} must be (H, W, 3), got {a.shape}")
            if not np.all(np.isfinite(a)):
                raise ValueError(f"observation field cameras[{cam!r}].{key} has non-finite values (NaN or inf)")
        raw = np.asarray(view.rgb)
        rgb = torch.as_tensor(raw.astype(np.float32)).permute(2, 0, 1)
        if raw.dtype == np.uint8:
            rgb = rgb / 255.0
        xyz = torch.as_tensor(np.asarray(view.xyz, dtype=np.float32)).permute(2, 0, 1)
        if rgb.shape != xyz.shape:
            raise ValueError(f"camera {cam!r}: rgb {tuple(rgb.shape)} and xyz {tuple(xyz.shape)} differ in size")
        maps = torch.stack([rgb, xyz])
        if tuple(maps.shape[-2:]) != (size, size):
            maps = F.interpolate(maps, size=(size, size), mode="bilinear", align_corners=False)
        rgbs.append(maps[0])
        xyzs.append(maps[1])
    proprio = np.asarray(obs.proprio, dtype=np.float32)
    if proprio.ndim == 1:
        proprio = proprio[None]
    if proprio.ndim != 2 or proprio.shape[-1] != PROPRIO_DIM or len(proprio) == 0:
        raise ValueError(f"observation field 'proprio' must be (nhist, 8), got {proprio.shape}")
    if not np.all(np.isfinite(proprio)):
        raise ValueError("observation field 'proprio' has non-finite values (NaN or inf)")
    if not isinstance(obs.instruction, str):
        raise ValueError(f"observation field 'instruction' must be a str, got {type(obs.instruction).__name__}")
    n = int(config.nhist)
    proprio = proprio[-n:]
    proprio = np.concatenate([np.repeat(proprio[:1], n - len(proprio), 0), proprio], 0)
    return {"rgb": torch.stack(rgbs)[None], "xyz": torch.stack(xyzs)[None],
            "proprio": torch.as_tensor(proprio)[None], "instruction": [obs.instruction]}
