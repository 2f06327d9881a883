"""Action types that join policies and executors: a keypose or a trajectory of poses."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from maniskill_dda.geometry import quat_normalize


@dataclass
class Keypose:
    """A target end-effector pose in the world frame (position, wxyz quaternion) and gripper state."""

    position: np.ndarray
    quat: np.ndarray
    gripper_open: bool

    def __post_init__(self) -> None:
        self.position = np.asarray(self.position, dtype=np.float64).reshape(3)
        self.quat = quat_normalize(np.asarray(self.quat, dtype=np.float64).reshape(4))
        self.gripper_open = bool(self.gripper_open)
        if not (np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.quat))):
            raise ValueError(f"Keypose has non-finite values: {self.position}, {self.quat}")

    def pose7(self) -> np.ndarray:
        """[x, y, z, qw, qx, qy, qz], the layout mplib expects."""
        return np.concatenate([self.position, self.quat])

    def to_array(self) -> np.ndarray:
        """[x, y, z, qw, qx, qy, qz, open] as float32 (the dataset layout)."""
        return np.concatenate([self.position, self.quat, [float(self.gripper_open)]]).astype(np.float32)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Keypose:
        """Inverse of `to_array`."""
        a = np.asarray(a)
        return cls(a[:3], a[3:7], bool(a[7] > 0.5))


@dataclass
class Trajectory:
    """T end-effector poses (world frame, wxyz) with T gripper states."""

    positions: np.ndarray  # (T, 3)
    quats: np.ndarray  # (T, 4)
    gripper_open: np.ndarray  # (T,) bool

    def __post_init__(self) -> None:
        self.positions = np.asarray(self.positions, dtype=np.float64).reshape(-1, 3)
        self.quats = quat_normalize(np.asarray(self.quats, dtype=np.float64).reshape(-1, 4))
        self.gripper_open = np.asarray(self.gripper_open, dtype=bool).reshape(-1)
        if not (len(self.positions) == len(self.quats) == len(self.gripper_open)):
            raise ValueError("Trajectory positions, quats and gripper_open must have the same length")

    def __len__(self) -> int:
        return len(self.positions)

    def to_array(self) -> np.ndarray:
        """(T, 8) rows [x, y, z, qw, qx, qy, qz, open] as float32 (the dataset layout)."""
        return np.concatenate([self.positions, self.quats, self.gripper_open[:, None].astype(np.float64)],
                              axis=1).astype(np.float32)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Trajectory:
        """Inverse of `to_array`."""
        a = np.asarray(a).reshape(-1, 8)
        return cls(a[:, :3], a[:, 3:7], a[:, 7] > 0.5)
