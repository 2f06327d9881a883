"""2D Diffuser Actor: 3D Diffuser Actor's denoiser on one pooled image token per camera.

Only :meth:`DiffuserActor2D.encode_images` differs from
:class:`~maniskill_dda.policies.diffuser_actor.DiffuserActor`: no depth, no xyz, no 3D
positions. Each view's feature map is average-pooled to one token and a learned per-view
embedding is added; the tokens sit at the origin of the normalised workspace. The language
cross-attention, proprioception, denoiser and losses are inherited unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from maniskill_dda.baselines.diffuser_actor_2d.config import PRESETS, DiffuserActor2DConfig
from torch import nn

from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.policies.base import register_policy
from maniskill_dda.policies.diffuser_actor.model import DiffuserActor, TextEncoderLike


@register_policy(DiffuserActor2DConfig, presets=PRESETS)
class DiffuserActor2D(DiffuserActor):
    """2D Diffuser Actor (``2dda``); construction, training and inference as 3D Diffuser Actor."""

    config: DiffuserActor2DConfig

    def __init__(
        self, config: DiffuserActor2DConfig, stats: DatasetStats, text_encoder: TextEncoderLike | None = None
    ) -> None:
        super().__init__(config, stats, text_encoder=text_encoder)
        self.view_embedding = nn.Parameter(torch.randn(len(config.cameras), config.embedding_dim) * 0.02)

    def encode_images(self, rgb: torch.Tensor, xyz: torch.Tensor,
                      image_features: Sequence[torch.Tensor] | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One token per view (B, V, C): pooled features + view embedding; positions all zero; all valid.

        ``xyz`` is accepted for the shared batch layout and not read; ``image_features``: the
        images' cached trunk outputs (:meth:`image_features`), if any.
        """
        if rgb.dim() != 5 or rgb.shape[2] != 3:
            raise ValueError(f"rgb must be (B, V, 3, H, W); got {tuple(rgb.shape)}")
        b, v = rgb.shape[:2]
        if v != len(self.config.cameras):
            raise ValueError(f"got {v} camera views; the policy uses {len(self.config.cameras)}: "
                             f"{list(self.config.cameras)}")
        features = self.backbone_features(self._resize(rgb.flatten(0, 1)), image_features)  # (B*V, C, h, w)
        tokens = features.mean(dim=(2, 3)).reshape(b, v, -1) + self.view_embedding.to(features.dtype)
        positions = torch.zeros(b, v, 3, dtype=tokens.dtype, device=tokens.device)
        return tokens, positions, torch.ones(b, v, dtype=torch.bool, device=tokens.device)
