"""Dataset statistics a policy needs at construction and keeps in its checkpoint."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass
class DatasetStats:
    """Workspace bounds (for normalising positions to [-1, 1]) and what the data covers."""

    workspace_min: list[float]  # (3,) metres, data minimum minus a margin
    workspace_max: list[float]  # (3,)
    cameras: list[str] = field(default_factory=list)
    image_size: int = 128
    tasks: list[str] = field(default_factory=list)
    instructions: list[str] = field(default_factory=list)
    num_samples: int = 0

    def __post_init__(self) -> None:
        if len(self.workspace_min) != 3 or len(self.workspace_max) != 3:
            raise ValueError("workspace bounds must have 3 entries each")
        if any(lo >= hi for lo, hi in zip(self.workspace_min, self.workspace_max, strict=True)):
            raise ValueError(f"empty workspace: min {self.workspace_min} max {self.workspace_max}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DatasetStats:
        """Inverse of `to_dict`; unknown keys are a ValueError."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown dataset-statistics key(s): {unknown}")
        return cls(**data)
