"""Act3D: coarse-to-fine ghost points scored by relative cross-attention to 3D scene tokens.

Shapes: B samples, V cameras, N coarse scene tokens, M fine ones, G ghost points per level,
C = ``embedding_dim``. Positions are normalised to [-1, 1] with the workspace bounds (as in
3D Diffuser Actor); distances in the loss are in metres.

1. Scene: one trunk pass per image feeds two FPN heads (``coarse_stride`` and
   ``fine_stride``); both maps are lifted to 3D tokens (:func:`maniskill_dda.nn.lifting.lift_scene`)
   and cross-attend to the instruction's tokens.
2. Level 0: G ghost points uniform in the workspace box, plus one query at the current
   gripper position; level l > 0: G points uniform in a ball of ``ghost_radii[l-1]`` around
   the previous level's best point (the ground truth while training), the query at its centre.
3. Each level's ghost tokens (a learned embedding per level) and its query cross-attend to
   the scene (relative attention): level 0 to every coarse token, finer levels to the
   ``fine_context_tokens`` fine tokens nearest the ball's centre. Score = ghost . query / sqrt(C).
4. Outputs: the best ghost point of the last level, the rotation (wxyz) and the gripper from
   the last query.
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn.functional as F
from maniskill_dda.baselines.act3d.config import PRESETS, Act3DConfig
from torch import nn

from maniskill_dda.actions import Keypose
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.nn.attention import AttentionStack
from maniskill_dda.nn.backbone import STAGE_STRIDES, FeaturePyramid, ImageBackbone, WorkspaceNormalizer
from maniskill_dda.nn.fps import gather_tokens
from maniskill_dda.nn.lifting import lift_scene
from maniskill_dda.nn.text import TextEncoder
from maniskill_dda.observation import PROPRIO_DIM
from maniskill_dda.policies.base import Policy, register_policy

__all__ = ["Act3D", "ghost_targets", "sample_ball", "sample_box"]


def sample_box(b: int, g: int, like: torch.Tensor) -> torch.Tensor:
    """(b, g, 3) points uniform in the normalised workspace box [-1, 1]^3 (torch's global RNG)."""
    return torch.rand(b, g, 3, dtype=like.dtype, device=like.device) * 2 - 1


def sample_ball(centre: torch.Tensor, radius: torch.Tensor, g: int) -> torch.Tensor:
    """(b, g, 3) points uniform in the ellipsoid ``centre + radius * unit ball`` (radius (3,) per axis)."""
    b = centre.shape[0]
    direction = F.normalize(torch.randn(b, g, 3, dtype=centre.dtype, device=centre.device), dim=-1)
    r = torch.rand(b, g, 1, dtype=centre.dtype, device=centre.device) ** (1 / 3)
    return centre[:, None] + direction * r * radius


def ghost_targets(ghosts_world: torch.Tensor, target: torch.Tensor, temperature: float) -> torch.Tensor:
    """Soft labels (b, g): ``softmax(-|ghost - target| / temperature)`` over each sample's ghost points (metres)."""
    return (-(ghosts_world - target[:, None]).norm(dim=-1) / temperature).softmax(-1)


def _mlp(dim: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, out))


@register_policy(Act3DConfig, presets=PRESETS)
class Act3D(Policy):
    """Act3D policy (``act3d``), keypose mode.

    Args:
        config: the validated :class:`Act3DConfig`.
        stats: dataset statistics; ``workspace_min``/``workspace_max`` normalise positions.
        text_encoder: instruction encoder (default: the cached MiniLM :class:`TextEncoder`).
    """

    config: Act3DConfig

    def __init__(self, config: Act3DConfig, stats: DatasetStats, text_encoder: Any = None) -> None:
        super().__init__(config, stats)
        c, heads = config.embedding_dim, config.num_heads
        self.text_encoder = TextEncoder(max_length=config.text_max_length) if text_encoder is None else text_encoder
        self.normalizer = WorkspaceNormalizer(stats.workspace_min, stats.workspace_max)
        self.backbone = ImageBackbone(c, kind=config.backbone, width=config.backbone_width,
                                      blocks=config.backbone_blocks, feature_stride=config.coarse_stride,
                                      clip_weights=config.clip_weights or None)
        self.fine_fpn = FeaturePyramid(self.backbone.trunk.out_channels, c, STAGE_STRIDES.index(config.fine_stride))
        self.colour_proj = nn.Linear(3, c) if config.token_colour else None
        self.text_proj = nn.Linear(self.text_encoder.feature_dim, c)
        layer = dict(attention="relative", position_scale=config.position_scale)
        self.scene_language = AttentionStack(config.num_lang_layers, c, heads, kind="cross", **layer)
        self.ghost_embedding = nn.Parameter(torch.randn(config.levels, c) * 0.02)
        self.query_embedding = nn.Parameter(torch.randn(config.levels, c) * 0.02)
        self.ghost_scene = AttentionStack(config.num_ghost_layers, c, heads, kind="cross", **layer)
        self.rotation_head = _mlp(c, 4)
        self.open_head = _mlp(c, 1)

    def pretrained_prefixes(self) -> tuple[str, ...]:
        """The frozen pretrained trunk is not saved in checkpoints."""
        return ("backbone.trunk.",) if self.backbone.frozen_trunk else ()

    # ------------------------------------------------------------------ scene

    def encode_scene(self, batch: dict[str, Any]) -> dict[str, torch.Tensor]:
        """Language-fused coarse and fine scene tokens, their positions and validity, and the gripper."""
        missing = [k for k in ("rgb", "xyz", "proprio", "instruction") if k not in batch]
        if missing:
            raise ValueError(f"batch lacks {missing}; see the batch layout in maniskill_dda.policies.base")
        device, dtype = self.text_proj.weight.device, self.text_proj.weight.dtype
        rgb, xyz, proprio = (torch.as_tensor(batch[k]).to(device, dtype) for k in ("rgb", "xyz", "proprio"))
        if rgb.dim() != 5 or xyz.shape != rgb.shape or rgb.shape[1] != len(self.config.cameras):
            raise ValueError(f"rgb and xyz must both be (B, {len(self.config.cameras)}, 3, H, W); got "
                             f"{tuple(rgb.shape)} and {tuple(xyz.shape)}")
        if proprio.dim() != 3 or proprio.shape[-1] != PROPRIO_DIM:
            raise ValueError(f"batch['proprio'] must be (B, nhist, 8), got {tuple(proprio.shape)}")
        v, size = rgb.shape[1], self.config.image_size
        rgb, xyz = rgb.flatten(0, 1), xyz.flatten(0, 1)
        if tuple(rgb.shape[-2:]) != (size, size):
            rgb = F.interpolate(rgb, size=(size, size), mode="bilinear", align_corners=False)
            xyz = F.interpolate(xyz, size=(size, size), mode="bilinear", align_corners=False)
        text = self.text_encoder.encode_batch(list(batch["instruction"]))
        lang = self.text_proj(text.features.to(device, dtype))
        padding = (~text.mask.bool()).to(device)
        trunk = self.backbone.trunk_features(rgb)
        out: dict[str, torch.Tensor] = {"gripper": self.normalizer.normalize(proprio[:, -1, :3])}
        for name, feats in (("coarse", self.backbone.pyramid(trunk)), ("fine", self.fine_fpn(trunk))):
            tokens, positions, valid = lift_scene(feats, rgb, xyz, v, self.normalizer, self.config.workspace_mask,
                                                  self.colour_proj)
            out[name] = self.scene_language(tokens, context=lang, padding_mask=padding)
            out[f"{name}_pos"], out[f"{name}_valid"] = positions, valid
        return out

    def _fine_context(self, scene: dict[str, torch.Tensor], centre: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """The ``fine_context_tokens`` valid fine tokens nearest ``centre`` (B, 3): tokens, positions, padding."""
        dist = (scene["fine_pos"] - centre[:, None]).norm(dim=-1).masked_fill(~scene["fine_valid"], float("inf"))
        k = min(self.config.fine_context_tokens, dist.shape[1])
        idx = dist.topk(k, dim=1, largest=False).indices
        return (gather_tokens(scene["fine"], idx), gather_tokens(scene["fine_pos"], idx),
                ~gather_tokens(scene["fine_valid"], idx))

    def score_level(self, scene: dict[str, torch.Tensor], level: int, ghosts: torch.Tensor,
                    centre: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Scores (B, G) of ghost points (B, G, 3) at one level, and that level's query feature (B, C)."""
        b, g = ghosts.shape[:2]
        if level == 0:
            context, context_pos, padding = scene["coarse"], scene["coarse_pos"], ~scene["coarse_valid"]
        else:
            context, context_pos, padding = self._fine_context(scene, centre)
        c = self.config.embedding_dim
        x = torch.cat([self.query_embedding[level].expand(b, 1, c), self.ghost_embedding[level].expand(b, g, c)], 1)
        pos = torch.cat([centre[:, None], ghosts], 1)
        x = self.ghost_scene(x, pos=pos, context=context, context_pos=context_pos, padding_mask=padding)
        query, ghost_feats = x[:, 0], x[:, 1:]
        return torch.einsum("bgc,bc->bg", ghost_feats, query) / math.sqrt(c), query

    def _radius(self, level: int, like: torch.Tensor) -> torch.Tensor:
        """The ball radius of `level` (>= 1) in normalised units per axis (3,)."""
        r = torch.full((3,), self.config.ghost_radii[level - 1], dtype=like.dtype, device=like.device)
        return self.normalizer.normalize_offset(r)

    # ------------------------------------------------------------------ Policy API

    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Soft cross-entropy per level (teacher-forced centres), sign-invariant quaternion MSE, gripper BCE."""
        cfg = self.config
        scene = self.encode_scene(batch)
        action = torch.as_tensor(batch["action"]).to(scene["gripper"])
        if action.dim() != 3 or action.shape[1:] != (1, PROPRIO_DIM):
            raise ValueError(f"batch['action'] must be (B, 1, 8) in keypose mode, got {tuple(action.shape)}")
        target_world = action[:, 0, :3]
        target = self.normalizer.normalize(target_world)
        b, g = target.shape[0], max(1, cfg.ghost_points_train // cfg.levels)
        metrics: dict[str, float] = {}
        l_pos = target.new_zeros(())
        centre = scene["gripper"]
        for level in range(cfg.levels):
            ghosts = sample_box(b, g, target) if level == 0 else sample_ball(target, self._radius(level, target), g)
            scores, query = self.score_level(scene, level, ghosts, centre)
            soft = ghost_targets(self.normalizer.denormalize(ghosts), target_world, cfg.ghost_temperature)
            l_level = -(soft * scores.log_softmax(-1)).sum(-1).mean()
            l_pos = l_pos + l_level
            metrics[f"loss_level{level}"] = float(l_level.detach())
            centre = target  # teacher forcing: the next ball is centred on the ground truth
        quat = F.normalize(self.rotation_head(query), dim=-1)
        q_target = action[:, 0, 3:7]
        l_rot = torch.minimum((quat - q_target).pow(2).sum(-1), (quat + q_target).pow(2).sum(-1)).mean()
        open_logit = self.open_head(query)[:, 0]
        open_target = (action[:, 0, 7] > 0.5).to(open_logit.dtype)
        l_open = F.binary_cross_entropy_with_logits(open_logit, open_target)
        loss = cfg.loss_weight_position * l_pos + cfg.loss_weight_rotation * l_rot + cfg.loss_weight_gripper * l_open
        metrics.update(loss=float(loss.detach()), loss_position=float(l_pos.detach()),
                       loss_rotation=float(l_rot.detach()), loss_gripper=float(l_open.detach()),
                       gripper_accuracy=float(((open_logit > 0).to(open_target.dtype) == open_target).float().mean()))
        return loss, metrics

    @torch.no_grad()
    def predict(self, batch: dict[str, Any]) -> list[Keypose]:
        """The next keypose per batch item: the best ghost point of the last level, world frame, wxyz."""
        cfg = self.config
        scene = self.encode_scene(batch)
        centre = scene["gripper"]
        b, g = centre.shape[0], max(1, cfg.ghost_points_test // cfg.levels)
        for level in range(cfg.levels):
            ghosts = sample_box(b, g, centre) if level == 0 else sample_ball(centre, self._radius(level, centre), g)
            scores, query = self.score_level(scene, level, ghosts, centre)
            centre = ghosts[torch.arange(b), scores.argmax(-1)]
        positions = self.normalizer.denormalize(centre).double().cpu().numpy()
        quats = F.normalize(self.rotation_head(query), dim=-1).double().cpu().numpy()
        is_open = (self.open_head(query)[:, 0] > 0).cpu().numpy()
        return [Keypose(p, q, bool(o)) for p, q, o in zip(positions, quats, is_open, strict=True)]
