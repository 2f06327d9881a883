"""Config and presets of Act3D (Gervet et al., CoRL 2023), the keypose baseline of 3D Diffuser Actor.

Act3D scores "ghost" 3D points against the scene instead of denoising a pose. Level 0 draws
points uniformly in the workspace; each finer level draws them in a ball (radius 0.08 m,
then 0.02 m) around the previous level's best point (the ground truth while training). The
ghost points and one query per level cross-attend (relative 3D attention) to scene tokens:
the coarse level to all tokens of the ``coarse_stride`` feature map, the finer levels to the
``fine_context_tokens`` tokens of the ``fine_stride`` map nearest the ball's centre. The
position is the ghost point whose feature has the largest dot product with the query; the
loss per level is the soft cross-entropy to ``softmax(-distance / ghost_temperature)``. The
rotation (a wxyz quaternion, sign-invariant MSE x 10) and the gripper (BCE) are read from the
last level's query. The scene tokens are 3D Diffuser Actor's: the same frozen pretrained
trunk, FPN, lifting with workspace masking and language cross-attention.

Ghost points: 1000 at training and 10 000 at test in the paper, split evenly over the levels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from maniskill_dda.nn.backbone import STAGE_STRIDES
from maniskill_dda.nn.rotary import DEFAULT_POSITION_SCALE
from maniskill_dda.policies.base import PolicyConfig

_BACKBONES = ("efficientnet_lite0", "resnet", "clip_rn50")


@dataclass
class Act3DConfig(PolicyConfig):
    """Act3D's fields (see the module docstring); observation fields and the optimiser from PolicyConfig.

    Scene: ``backbone`` (the image trunk, as 3D Diffuser Actor's: ``"efficientnet_lite0"``,
    ``"resnet"`` or ``"clip_rn50"``), ``backbone_width`` (channels of the from-scratch
    ``"resnet"`` trunk's stem and first stage; its later stages take 2x, 4x and 8x; unused by the
    pretrained trunks), ``backbone_blocks`` (residual blocks in each of the 4 stages of the
    from-scratch ``"resnet"`` trunk; unused by the pretrained trunks), ``clip_weights`` (local
    path of the CLIP ResNet-50 weights, required for ``backbone="clip_rn50"``: nothing is
    downloaded), ``coarse_stride`` / ``fine_stride`` (strides in pixels of the FPN levels lifted
    to the coarse and the fine scene tokens), ``workspace_mask`` (treat pixels outside the
    workspace box, pixels without depth included, as invalid: tokens with no valid pixel are
    kept out of the attention and the fine context), ``token_colour`` (add a Linear of each
    token's mean patch colour to its features; not in the paper), ``text_max_length`` (padded
    and truncated instruction length in tokens, CLS and SEP included), ``num_lang_layers``
    (scene -> language cross-attention layers).

    Ghost points: ``ghost_points_train`` / ``ghost_points_test`` (ghost points scored per sample
    while training / at test, totals over the levels, split evenly), ``ghost_radii`` (metres,
    decreasing; one finer level per radius), ``fine_context_tokens`` (how many fine scene tokens,
    the nearest to a finer level's ball centre, its ghost points attend to),
    ``ghost_temperature`` (metres: the distance scale of the soft targets
    ``softmax(-distance / ghost_temperature)``), ``num_ghost_layers`` (ghost -> scene relative
    cross-attention layers).

    Attention: ``embedding_dim`` / ``num_heads``: the width and heads (the head width must be
    divisible by 6 for the 3D rotary encoding). ``position_scale`` (multiplier on the
    [-1, 1]-normalised coordinates before the 3D rotary angles are taken; the default 100 gives
    the fastest pair a wavelength of about 3 cm in a 1 m workspace, see
    :mod:`maniskill_dda.nn.rotary`).

    Loss, the weighted sum of three terms: ``loss_weight_position`` (weight of the ghost-point
    soft cross-entropy, summed over the levels), ``loss_weight_rotation`` (weight of the
    sign-invariant quaternion MSE), ``loss_weight_gripper`` (weight of the
    gripper-open BCE).
    """

    name: ClassVar[str] = "act3d"
    cameras: tuple[str, ...] = ("front", "wrist")
    backbone: str = "efficientnet_lite0"
    backbone_width: int = 32
    backbone_blocks: tuple[int, ...] = (1, 1, 1, 1)
    clip_weights: str = ""
    coarse_stride: int = 8
    fine_stride: int = 4
    workspace_mask: bool = True
    token_colour: bool = False
    text_max_length: int = 53
    embedding_dim: int = 72
    num_heads: int = 3
    position_scale: float = DEFAULT_POSITION_SCALE
    num_lang_layers: int = 1
    num_ghost_layers: int = 2
    ghost_points_train: int = 1000
    ghost_points_test: int = 10_000
    ghost_radii: tuple[float, ...] = (0.08, 0.02)
    fine_context_tokens: int = 256
    ghost_temperature: float = 0.01
    loss_weight_position: float = 1.0
    loss_weight_rotation: float = 10.0
    loss_weight_gripper: float = 1.0

    def __post_init__(self) -> None:
        self.backbone_blocks = tuple(int(b) for b in self.backbone_blocks)
        self.ghost_radii = tuple(float(r) for r in self.ghost_radii)
        super().__post_init__()

    @property
    def levels(self) -> int:
        """Number of coarse-to-fine ghost-point levels."""
        return 1 + len(self.ghost_radii)

    def validate(self) -> None:
        """Raise ValueError naming the first bad field."""
        super().validate()
        if self.mode != "keypose":
            raise ValueError(f"config.mode must be 'keypose' for Act3D (it predicts one keypose), got {self.mode!r}")
        if self.backbone not in _BACKBONES:
            raise ValueError(f"config.backbone must be one of {list(_BACKBONES)}, got {self.backbone!r}")
        if self.backbone == "clip_rn50" and not self.clip_weights.strip():
            raise ValueError("config.clip_weights must be the local path of CLIP ResNet-50 weights when "
                             "backbone='clip_rn50' (nothing is downloaded)")
        for key in ("coarse_stride", "fine_stride"):
            if getattr(self, key) not in STAGE_STRIDES or getattr(self, key) > self.image_size:
                raise ValueError(f"config.{key} must be one of {STAGE_STRIDES} and <= image_size, "
                                 f"got {getattr(self, key)}")
        if self.fine_stride > self.coarse_stride:
            raise ValueError(f"config.fine_stride ({self.fine_stride}) must not exceed coarse_stride "
                             f"({self.coarse_stride})")
        if self.num_heads < 1 or self.embedding_dim % self.num_heads or (self.embedding_dim // self.num_heads) % 6:
            raise ValueError(f"config.num_heads ({self.num_heads}) must divide embedding_dim ({self.embedding_dim}) "
                             "into heads whose width is divisible by 6 (3D rotary encoding)")
        for key in ("num_lang_layers", "num_ghost_layers", "fine_context_tokens", "text_max_length"):
            if getattr(self, key) < 1:
                raise ValueError(f"config.{key} must be >= 1, got {getattr(self, key)}")
        for key in ("ghost_points_train", "ghost_points_test"):
            if getattr(self, key) < self.levels:
                raise ValueError(f"config.{key} must be >= the number of levels ({self.levels}), "
                                 f"got {getattr(self, key)}")
        if any(r <= 0 for r in self.ghost_radii) or list(self.ghost_radii) != sorted(self.ghost_radii, reverse=True):
            raise ValueError(f"config.ghost_radii must be positive and decreasing (metres), "
                             f"got {list(self.ghost_radii)}")
        if self.ghost_temperature <= 0:
            raise ValueError(f"config.ghost_temperature must be > 0 (metres), got {self.ghost_temperature}")
        for key in ("loss_weight_position", "loss_weight_rotation", "loss_weight_gripper"):
            if getattr(self, key) < 0:
                raise ValueError(f"config.{key} must be >= 0, got {getattr(self, key)}")


#: The paper's sizes on the RLBench multi-view setting (4 cameras at 256 px, 4 heads).
PAPER_PRESET: dict[str, Any] = {
    "cameras": ["front", "left_shoulder", "right_shoulder", "wrist"],
    "image_size": 256,
    "coarse_stride": 8,
    "fine_stride": 4,
    "embedding_dim": 120,
    "num_heads": 4,
    "num_lang_layers": 2,
    "num_ghost_layers": 2,
    "ghost_points_train": 1000,
    "ghost_points_test": 10_000,
    "lr": 1e-4,
    "batch_size": 16,
    "train_steps": 600_000,
    "val_every": 4000,
}

#: Sized like 3D Diffuser Actor's cpu preset: front + wrist at 128 px, the frozen Lite0 trunk.
CPU_PRESET: dict[str, Any] = {
    "cameras": ["front", "wrist"],
    "image_size": 128,
    "coarse_stride": 8,
    "fine_stride": 4,
    "embedding_dim": 72,
    "num_heads": 3,
    "num_lang_layers": 1,
    "num_ghost_layers": 2,
    "ghost_points_train": 1000,
    "ghost_points_test": 10_000,
    "lr": 3e-4,
    "lr_schedule": "cosine",
    "batch_size": 8,
    "train_steps": 5000,
    "val_every": 1000,
}

PRESETS: dict[str, dict[str, Any]] = {"paper": PAPER_PRESET, "cpu": CPU_PRESET}
