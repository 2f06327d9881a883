"""How a policy is trained, apart from what the policy is: :class:`TrainConfig`.

A run is described by two configs. The policy config (a registered
:class:`~maniskill_dda.policies.base.PolicyConfig`) holds the model and its optimiser preset
(``lr``, ``lr_schedule``, ``weight_decay``); it is what a checkpoint needs to rebuild the
model, and it is saved as ``config.json``. The :class:`TrainConfig` holds the budget and the
mechanics of the shared loop: steps, batch size, seed, validation cadence, data sampling and
augmentation, device and number of processes. It is saved next to it as
``train_config.json`` and in ``run.json``.

Presets stay flat dicts: :func:`split_values` routes each key to the config that owns it, so
``--set batch_size=4`` and ``--set attention=absolute`` are written the same way, and a
sweep's grid may range over either kind of key. A policy declares its own training defaults
in ``PolicyConfig.train_defaults`` (3DDA: 100 000 steps, validation every 1000).

Checkpoints written before the split kept every field in ``config.json``;
:func:`split_values` also splits those (``migrate`` in :mod:`maniskill_dda.policies.checkpoint`),
so they load unchanged.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from maniskill_dda.data.augmentation import AUGMENT_SPACES

__all__ = ["TrainConfig", "TRAIN_KEYS", "DEVICES", "AUTOCAST_KINDS", "split_values"]

#: Devices the loop accepts (``auto``: cuda when available, else cpu).
DEVICES: tuple[str, ...] = ("cpu", "cuda", "auto")

#: Mixed-precision modes of the training forward pass.
AUTOCAST_KINDS: tuple[str, ...] = ("none", "bf16")


@dataclass
class TrainConfig:
    """The shared training loop's settings, validated on construction.

    Attributes:
        train_steps: optimiser steps of the run (also the horizon of a cosine LR decay).
        batch_size: samples per global batch; under data parallelism it is split evenly over
            the processes, so the run's batches do not depend on their number.
        val_every: steps between validations and checkpoints (and always at the last step).
        seed: seeds the batch draws, the diffusion noise and the initial weights.
        first_keypose_weight: how much likelier an episode's first keypose is than any other
            sample when batches are drawn (1 = uniform).
        task_weights: how much likelier each sample of a task is than a sample of a task not named
            (task id -> weight > 0; ``{}``: every sample alike), e.g. ``{"RLB-SlideBlock-v1": 3}``;
            multiplies ``first_keypose_weight``. A task the data does not hold is an error.
        augment: augment the training samples, in ``augment_space``.
        augment_space: ``"image"``: the dataset's random rescale-and-crop of rgb and xyz together
            (as 3D Diffuser Actor trains); ``"scene"``: a random rigid motion of the scene in 3D
            (a yaw of up to ``augment_max_yaw`` radians about the vertical axis through the
            workspace centre, a shift of up to ``augment_max_shift`` metres per axis) applied to
            the xyz maps and every pose of the sample, with the images untouched.
        augment_max_yaw, augment_max_shift: the bounds of the ``"scene"`` motion.
        merge_actuation: fold each gripper-only keypose (the experts' "move, then close" written as
            two keyposes at one pose) into the move before it, as RLBench's keypoint heuristic keeps
            one keypose per grasp (`maniskill_dda.data.keyposes.merge_actuation`); keypose mode only.
        cache_image_features: compute the frozen image trunk's features of every training
            sample once, before the first step, and reuse them (the trainable layers above the
            trunk still run every step). Needs a policy with a frozen trunk and no image-space
            augmentation (``augment=false`` or ``augment_space="scene"``); costs about 90 KB of
            memory per camera image at 128 px with the Lite0 trunk.
        autocast: ``"bf16"`` runs the training forward pass under bfloat16 autocast (weights,
            optimiser and loss stay float32); ``"none"``: float32 throughout. On a CPU without
            native bf16 (AVX512-BF16 or AMX) or a device without it the loop falls back to
            float32 and says so; ``run.json`` records what ran.
        device: ``"cpu"``, ``"cuda"`` or ``"auto"``.
        processes: data-parallel processes; more than 1 needs ``torchrun --nproc-per-node N``
            (the loop checks that the world size agrees).
        init_from: a checkpoint (run folder or its best/ or last/) whose weights start the run
            instead of a fresh initialisation: a fine-tune, or a model that adds modules to a
            trained one (those start fresh). Every weight it holds must exist in the new model
            with the same shape. The run keeps its workspace bounds (positions normalise as they
            did), and the data may reach at most 2 cm beyond them (more demos of the same tasks).
            Only read when the run starts; ``""``: none.
        keep_checkpoints: also keep an inference checkpoint at every validation, in
            ``RUN/steps/<step>``, for success-against-training-time curves.
    """

    train_steps: int = 1000
    batch_size: int = 8
    val_every: int = 250
    seed: int = 0
    first_keypose_weight: float = 1.0
    task_weights: dict[str, float] = dataclasses.field(default_factory=dict)
    augment: bool = True
    augment_space: str = "image"
    augment_max_yaw: float = 0.1
    augment_max_shift: float = 0.03
    merge_actuation: bool = False
    cache_image_features: bool = False
    autocast: str = "none"
    device: str = "cpu"
    processes: int = 1
    init_from: str = ""
    keep_checkpoints: bool = False

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        for key in ("train_steps", "batch_size", "val_every", "processes"):
            if int(getattr(self, key)) < 1:
                raise ValueError(f"train config: {key} must be >= 1, got {getattr(self, key)}")
        if self.seed < 0:
            raise ValueError(f"train config: seed must be >= 0, got {self.seed}")
        if not self.first_keypose_weight > 0:
            raise ValueError(f"train config: first_keypose_weight must be > 0, got {self.first_keypose_weight}")
        if self.device not in DEVICES:
            raise ValueError(f"train config: device must be one of {list(DEVICES)}, got {self.device!r}")
        if not isinstance(self.task_weights, dict) or not all(
                isinstance(k, str) and isinstance(v, int | float) and v > 0 for k, v in self.task_weights.items()):
            raise ValueError(f"train config: task_weights must map task ids to weights > 0, e.g. "
                             f"{{\"RLB-SlideBlock-v1\": 3}}; got {self.task_weights!r}")
        if self.augment_space not in AUGMENT_SPACES:
            raise ValueError(f"train config: augment_space must be one of {list(AUGMENT_SPACES)}, "
                             f"got {self.augment_space!r}")
        if self.augment_max_yaw < 0 or self.augment_max_shift < 0:
            raise ValueError(f"train config: augment_max_yaw and augment_max_shift must be >= 0, got "
                             f"{self.augment_max_yaw} and {self.augment_max_shift}")
        if self.cache_image_features and self.augment and self.augment_space == "image":
            raise ValueError("train config: cache_image_features needs images that do not change between draws, "
                             "but augment_space='image' rescales and crops them; set augment_space=\"scene\" "
                             "(3D augmentation) or augment=false")
        if self.autocast not in AUTOCAST_KINDS:
            raise ValueError(f"train config: autocast must be one of {list(AUTOCAST_KINDS)}, got {self.autocast!r}")
        if self.batch_size % self.processes:
            raise ValueError(f"train config: batch_size {self.batch_size} does not split evenly over "
                             f"{self.processes} processes; choose a multiple of {self.processes}")

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        """Rebuild from :meth:`to_dict` output; an unknown key is a ValueError naming it."""
        unknown = sorted(set(data) - TRAIN_KEYS)
        if unknown:
            raise ValueError(f"unknown training key(s) {unknown}; known: {sorted(TRAIN_KEYS)}")
        return cls(**data)


#: The keys that belong to :class:`TrainConfig` rather than to a policy config.
TRAIN_KEYS: frozenset[str] = frozenset(f.name for f in dataclasses.fields(TrainConfig))


def split_values(values: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Split a flat dict (a preset, ``--set`` overrides, a pre-split ``config.json``) into
    (policy keys, training keys). Keys that neither config knows stay on the policy side,
    where the policy config's ``from_dict`` names them in its error."""
    policy = {k: v for k, v in values.items() if k not in TRAIN_KEYS}
    train = {k: v for k, v in values.items() if k in TRAIN_KEYS}
    return policy, train
