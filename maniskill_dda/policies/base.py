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
- `referent_position` (B, 3) float32: where the object the instruction names is (NaN: not recorded)
- `image_features` (optional) tuple of (B, ...) tensors: the images' cached `Policy.image_features`
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar

import torch
from torch import nn

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.observation import PosedObservation
from maniskill_dda.train_config import TRAIN_KEYS, TrainConfig, split_values

#: The action modes: one keypose per prediction, or a trajectory of ``traj_len`` poses.
MODES: tuple[str, ...] = ("keypose", "trajectory")
#: Learning-rate schedules of the shared training loop.
LR_SCHEDULES: tuple[str, ...] = ("constant", "cosine")


@dataclass
class PolicyConfig:
    """Base of every policy config: a flat dataclass of JSON-serialisable fields.

    ``preset`` (the name of the preset the values came from, ``"custom"`` when none; set by
    :func:`make_configs`, recorded in runs and results and shown in report labels).

    Observation fields: ``cameras`` (in batch order), ``image_size`` (square side in pixels)
    and ``nhist`` (proprioception history length). ``mode`` picks keypose or trajectory
    targets, ``traj_len`` the poses per trajectory (1 in keypose mode).

    Optimiser preset, read by the shared loop for every policy: ``lr``, ``lr_schedule``
    (``"constant"``, or ``"cosine"`` decay to 0 over the run's steps) and ``weight_decay``
    (AdamW). Everything else about a run (steps, batch size, seed, validation cadence,
    sampling, augmentation, device, processes) is a
    :class:`~maniskill_dda.train_config.TrainConfig`; ``train_defaults`` holds a policy's own
    defaults for it, and presets may set its keys too (:func:`make_configs` routes them).
    """

    name: ClassVar[str] = ""
    preset: str = "custom"
    cameras: tuple[str, ...] = ("front", "left_shoulder", "right_shoulder", "wrist")
    image_size: int = 128
    nhist: int = 3
    mode: str = "keypose"
    traj_len: int = 1
    lr: float = 1e-4
    lr_schedule: str = "constant"
    weight_decay: float = 5e-4
    #: This policy's defaults for the TrainConfig keys, below its presets and overrides.
    train_defaults: ClassVar[dict[str, Any]] = {}

    def __post_init__(self) -> None:
        self.cameras = tuple(self.cameras)
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the bad field; subclasses extend this."""
        if not self.cameras:
            raise ValueError("config.cameras must name at least one camera")
        if len(set(self.cameras)) != len(self.cameras):
            raise ValueError(f"config.cameras has duplicates: {list(self.cameras)}")
        if self.image_size < 16:
            raise ValueError(f"config.image_size must be >= 16, got {self.image_size}")
        if self.nhist < 1:
            raise ValueError(f"config.nhist must be >= 1, got {self.nhist}")
        if self.mode not in MODES:
            raise ValueError(f"config.mode must be one of {list(MODES)}, got {self.mode!r}")
        if self.mode == "keypose" and self.traj_len != 1:
            raise ValueError(f"config.traj_len must be 1 in keypose mode, got {self.traj_len}")
        if self.mode == "trajectory" and self.traj_len < 2:
            raise ValueError(f"config.traj_len must be >= 2 in trajectory mode, got {self.traj_len}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"config.lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if self.lr <= 0:
            raise ValueError(f"config.lr must be > 0, got {self.lr}")
        if self.weight_decay < 0:
            raise ValueError(f"config.weight_decay must be >= 0, got {self.weight_decay}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (tuples become lists), including the policy name."""
        d = dataclasses.asdict(self)
        return {"policy": self.name, **{k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyConfig:
        """Rebuild from `to_dict` output; an unknown key is a ValueError naming it."""
        data = {k: v for k, v in data.items() if k != "policy"}
        known = {f.name for f in dataclasses.fields(cls)}
        training = sorted(set(data) & TRAIN_KEYS)
        if training:
            raise ValueError(f"{training} are training settings, not fields of the '{cls.name}' policy config: "
                             "give them to the TrainConfig (make_configs splits a flat dict)")
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown config key(s) for policy '{cls.name}': {unknown}; known: "
                             f"{sorted(known | TRAIN_KEYS)}")
        return cls(**data)


class Policy(nn.Module):
    """Base class of every policy module: everything the training and evaluation loops may use.

    Construction: ``PolicyClass(config, stats)``, where ``config`` is an instance of the
    config class the policy was registered with and ``stats`` the training data's
    :class:`~maniskill_dda.data.stats.DatasetStats` (None for policies that need none, such as
    the oracle). Policies may take further keyword-only components (test doubles).

    Class-level declarations the loops read:

    - ``trainable``: whether ``compute_loss`` exists (the oracle is not trainable);
    - ``needs_cameras``: whether ``act`` reads camera views (False: the evaluator skips the
      renders and passes proprioception and the instruction only);
    - ``needs_env``: whether the evaluator must call :meth:`attach_env` after every reset;
    - ``samplers``: the diffusion samplers :meth:`set_sampler` accepts (empty: none).

    Inference: :meth:`act` turns one observation into a batch with
    :func:`maniskill_dda.observation.observation_to_batch` and calls :meth:`predict`, the same
    entry point validation uses on dataset batches.
    """

    config: PolicyConfig
    stats: DatasetStats | None
    config_cls: ClassVar[type[PolicyConfig]] = PolicyConfig
    trainable: ClassVar[bool] = True
    needs_cameras: ClassVar[bool] = True
    needs_env: ClassVar[bool] = False
    samplers: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: PolicyConfig, stats: DatasetStats | None = None) -> None:
        super().__init__()
        if not isinstance(config, self.config_cls):
            raise TypeError(f"{type(self).__name__} needs a {self.config_cls.__name__}, got {type(config).__name__}")
        self.config, self.stats = config, stats

    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Training loss on a batch (layout in this module's docstring) and scalar metrics to log."""
        raise NotImplementedError(f"policy '{self.config.name}' is not trainable")

    def image_features(self, rgb: torch.Tensor) -> tuple[torch.Tensor, ...] | None:
        """The part of the image encoding that no training step changes (a frozen trunk's outputs), per
        sample, for the training loop to cache (``cache_image_features``): a tuple of tensors whose
        dim 0 is the batch of ``rgb`` (B, V, 3, H, W). ``compute_loss`` then finds them as
        ``batch["image_features"]`` and must give the same loss as from the images. None (this
        default): the policy has no such part, and caching is refused."""
        return None

    @torch.no_grad()
    def predict(self, batch: dict[str, Any]) -> list[Keypose | Trajectory]:
        """One action per batch item (the batch layout without ``action``), world frame, wxyz."""
        raise NotImplementedError(f"policy '{self.config.name}' does not predict from batches")

    @torch.no_grad()
    def act(self, obs: PosedObservation) -> Keypose | Trajectory | None:
        """The next action for one observation, in world coordinates (quaternions wxyz).

        Raises ValueError for a missing camera (naming it and the trained cameras) and for
        non-finite values (naming the field), through :func:`observation_to_batch`.
        """
        from maniskill_dda.observation import observation_to_batch

        return self.predict(observation_to_batch(obs, self.config))[0]

    def reset(self) -> None:
        """Forget any per-episode state (called at the start of every episode)."""

    def attach_env(self, env: Any, executor: Any) -> None:
        """Called by the evaluator after every reset when ``needs_env`` is True."""
        raise NotImplementedError(f"policy '{self.config.name}' sets needs_env but has no attach_env(env, executor)")

    def set_sampler(self, sampler: str | None, steps: int | None = None) -> None:
        """Choose the diffusion sampler (one of ``samplers``) and its number of denoising steps."""
        raise ValueError(f"policy '{self.config.name}' has no diffusion sampler: --sampler/--steps do not apply to it")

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


def _qualified(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def register_policy(config_cls: type[PolicyConfig], presets: dict[str, dict[str, Any]] | None = None
                    ) -> Callable[[type[Policy]], type[Policy]]:
    """Class decorator for a Policy subclass: registers it under `config_cls.name`.

    A name that another policy class already holds is a ValueError naming both classes; the
    same class registered again (its module imported anew) replaces its old entry.
    """

    def wrap(policy_cls: type[Policy]) -> type[Policy]:
        if not config_cls.name:
            raise ValueError(f"{config_cls.__name__}.name must be set")
        if not issubclass(policy_cls, Policy):
            raise TypeError(f"{policy_cls.__name__} must subclass Policy")
        old = POLICIES.get(config_cls.name)
        if old is not None and _qualified(old.policy_cls) != _qualified(policy_cls):
            raise ValueError(
                f"policy name '{config_cls.name}' is registered twice: by {_qualified(old.policy_cls)} (config "
                f"{_qualified(old.config_cls)}) and by {_qualified(policy_cls)} (config {_qualified(config_cls)}); "
                "give one of the configs another `name`")
        policy_cls.config_cls = config_cls
        POLICIES[config_cls.name] = PolicyEntry(config_cls, policy_cls, dict(presets or {}))
        for preset in presets or {}:  # a bad preset fails at import, not at first use
            make_configs(config_cls.name, preset)
        return policy_cls

    return wrap


def get_policy_entry(name: str) -> PolicyEntry:
    """The registry entry of `name`, or a ValueError listing the known policies."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy '{name}'. Known policies: {', '.join(sorted(POLICIES)) or 'none'}")
    return POLICIES[name]


def make_configs(name: str, preset: str | None = None, **overrides: Any) -> tuple[PolicyConfig, TrainConfig]:
    """The validated (policy config, train config) of policy `name`: its preset's values, then `overrides`.

    Presets and overrides are flat: each key goes to the config that has it (see
    :func:`maniskill_dda.train_config.split_values`). The train config starts from the
    policy's ``train_defaults``. An unknown key is a ValueError listing the known ones.
    """
    entry = get_policy_entry(name)
    values: dict[str, Any] = {}
    if preset is not None:
        if preset not in entry.presets:
            raise ValueError(f"policy '{name}' has no preset '{preset}'; presets: {sorted(entry.presets)}")
        values.update(entry.presets[preset], preset=preset)
    values.update(overrides)
    policy_values, train_values = split_values(values)
    config = entry.config_cls.from_dict(policy_values)
    return config, TrainConfig.from_dict({**entry.config_cls.train_defaults, **train_values})


def make_config(name: str, preset: str | None = None, **overrides: Any) -> PolicyConfig:
    """The validated policy config of `name` (preset, then `overrides`); training keys are checked and set aside."""
    return make_configs(name, preset, **overrides)[0]


def make_train_config(name: str, preset: str | None = None, **overrides: Any) -> TrainConfig:
    """The validated train config of `name`: its ``train_defaults``, its preset's training keys, then `overrides`."""
    return make_configs(name, preset, **overrides)[1]
