"""Config and presets of 2D Diffuser Actor, the 2D ablation of 3D Diffuser Actor.

In the paper's ablation (RLBench multi-view, 18 tasks) it reaches 47.0% against 81.3% for
3D Diffuser Actor. Everything but the scene encoding is 3D Diffuser Actor's: the same
denoiser, diffusion schedules, losses, language and proprioception pathways, so the
comparison isolates the 3D scene tokens and the relative attention.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from maniskill_dda.policies.diffuser_actor.config import CPU_PRESET, PAPER_PRESET, DiffuserActorConfig

#: The fields whose value 2D Diffuser Actor fixes (they describe 3D scene tokens it does not have).
FIXED: dict[str, Any] = {
    "attention": "absolute",  # no relative (rotary 3D) attention
    "fps_ratio": 1.0,  # one token per view: nothing to subsample
    "workspace_mask": False,  # no xyz, so no depth validity
    "token_colour": False,
    "position_values": False,  # scene tokens have no positions to hand over
    "target_loss_weight": 0.0,  # the auxiliary loss scores 3D tokens by their distance to the target
    "target_attention_bias": False,
}


@dataclass
class DiffuserActor2DConfig(DiffuserActorConfig):
    """3D Diffuser Actor's config with the 3D scene fields fixed (see ``FIXED``); the rest as documented there.

    The scene is one token per camera: the backbone's feature map (``feature_stride`` level)
    average-pooled over the image, plus a learned embedding of the camera. The noisy
    trajectory keeps its xyz (it is the action, not the scene) through the input Linear and,
    with absolute attention, its position embedding; scene tokens sit at the origin, so
    their absolute embedding is one constant.
    """

    name: ClassVar[str] = "2dda"
    attention: str = "absolute"
    fps_ratio: float = 1.0
    workspace_mask: bool = False
    position_values: bool = False
    target_loss_weight: float = 0.0

    def validate(self) -> None:
        """3D Diffuser Actor's checks, then every ``FIXED`` field must have its fixed value."""
        super().validate()
        for key, value in FIXED.items():
            if getattr(self, key) != value:
                raise ValueError(f"config.{key} must be {value!r} for 2D Diffuser Actor (it has no 3D scene "
                                 f"tokens), got {getattr(self, key)!r}")


PRESETS: dict[str, dict[str, Any]] = {
    "paper": {**PAPER_PRESET, **FIXED},
    "cpu": {**CPU_PRESET, **FIXED},
}
