"""The policy interface, config base class and registry shared by 3DDA and every baseline.

A policy is a registered config dataclass (validated on construction; unknown keys are an
error when loading) plus an `nn.Module` implementing `compute_loss(batch)` and `act(obs)`.
Factories look policies up by name in `POLICIES`: no per-policy branches anywhere.

Batch layout (what `maniskill_dda.data` yields and `compute_loss` consumes), B samples,
V cameras in the config's order, T target poses:
- `rgb`        (B, V, 3, H, W) float32 in [0, 1]
- `xyz`        (B, V, 3, H, W) float32 world coordinates (metres)
- `proprio`    (B, nhist, 8)   float32 [x, y, z, qw, qx, qy, qz, gripper_open], oldest first
- `action`     (B, T, 8)       float32 targets in the same layout; T = 1 in keypose mode (the
                next keypose), T > 1 in trajectory mode (the path to it, resampled to T points)
- `instruction` list[str] of length B
- `task_id`, `variation` (B,) int64
- `keypose_index` (B,) int64: the target keypose's index in its episode (0 = the first)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import nn

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.observation import PosedObservation


@dataclass
class PolicyConfig:
    """Base of every policy config: a flat dataclass of JSON-serialisable fields."""

    name: ClassVar[str] = ""
    preset: str = "custom"
    cameras: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")
    image_size: int = 128
    nhist: int = 3

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the bad field; subclasses extend this."""
        if not self.cameras:
            raise ValueError("config.cameras must name at least one camera")
        if self.image_size < 16:
            raise ValueError(f"config.image_size must be >= 16, got {self.image_size}")
        if self.nhist < 1:
            raise ValueError(f"config.nhist must be >= 1, got {self.nhist}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists), including the policy name."""
        d = dataclasses.asdict(self)
        return {"policy": self.name, **{k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        """Rebuild from `to_dict` output; an unknown key is a ValueError naming it."""
        data = {k: v for k, v in data.items() if k != "policy"}
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) for policy '{cls.name}': {unknown}; known: {sorted(known)}")
        return cls(**data)


class Policy(nn.Module):
    """Base class of every policy module."""

    config: PolicyConfig

    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss on a batch (layout in this module's docstring) and scalar metrics to log."""
        raise NotImplementedError

    @torch.no_grad()
    def act(self, obs: PosedObservation) -> Keypose | Trajectory:
        """The next action for one observation, in world coordinates (quaternions wxyz)."""
        raise NotImplementedError

    def reset(self) -> None:
        """Forget any per-episode state (called at the start of every episode)."""

    def pretrained_prefixes(self) -> tuple[str, ...]:
        """State-dict prefixes of frozen pretrained weights the policy loads itself at construction.

        Checkpoints leave them out (they come from an installed package or a local file, not
        from training); loading checks that nothing else is missing.
        """
        return ()


@dataclass(frozen=True)
class PolicyEntry:
    """What the registry knows about a policy."""

    config_cls: type[PolicyConfig]
    policy_cls: type[Policy]
    presets: dict[str, dict[str, Any]] = field(default_factory=dict)


POLICIES: dict[str, PolicyEntry] = {}


def register_policy(config_cls: type[PolicyConfig], presets: dict[str, dict[str, Any]] | None = None):
    """Class decorator for a Policy subclass: registers it under `config_cls.name`."""

    def wrap(policy_cls: type[Policy]) -> type[Policy]:
        if not config_cls.name:
            raise ValueError(f"{config_cls.__name__}.name must be set")
        POLICIES[config_cls.name] = PolicyEntry(config_cls, policy_cls, dict(presets or {}))
        return policy_cls

    return wrap


def get_policy_entry(name: str) -> PolicyEntry:
    """The registry entry of `name`, or a ValueError listing the known policies."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy '{name}'. Known policies: {', '.join(sorted(POLICIES)) or 'none'}")
    return POLICIES[name]


def make_config(name: str, preset: str | None = None, **overrides: Any) -> PolicyConfig:
    """A validated config of policy `name`: its preset's values, then `overrides`."""
    entry = get_policy_entry(name)
    values: dict[str, Any] = {}
    if preset is not None:
        if preset not in entry.presets:
            raise ValueError(f"policy '{name}' has no preset '{preset}'; presets: {sorted(entry.presets)}")
        values.update(entry.presets[preset], preset=preset)
    values.update(overrides)
    return entry.config_cls.from_dict(values)
