"""DP3 with language: a point-cloud encoder and a FiLM-conditioned 1D U-Net denoiser (see :mod:`.config`)."""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from typing import Any

import torch
import torch.nn.functional as F
from maniskill_dda.baselines.dp3.config import PRESETS, SAMPLERS, DP3Config
from torch import nn

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.nn.attention import AttentionStack
from maniskill_dda.nn.backbone import WorkspaceNormalizer
from maniskill_dda.nn.fps import farthest_point_sampling, gather_tokens
from maniskill_dda.nn.lifting import pixel_validity
from maniskill_dda.nn.rotations import quat_to_6d, sixd_to_quat
from maniskill_dda.nn.schedules import DiffusionConfig, PoseDiffusion, resolve_sampler
from maniskill_dda.nn.text import TextEncoder
from maniskill_dda.nn.unet1d import ConditionalUnet1D
from maniskill_dda.observation import PROPRIO_DIM
from maniskill_dda.policies.base import Policy, register_policy

__all__ = ["DP3", "crop_and_sample_points"]

#: point clouds kept by :meth:`DP3._point_clouds` (about 12 KB each at 1024 points)
_CLOUD_CACHE_SIZE = 4096


def crop_and_sample_points(xyz: torch.Tensor, normalizer: WorkspaceNormalizer, num_points: int,
                           stride: int = 1) -> torch.Tensor:
    """DP3's point cloud: (B, num_points, 3) normalised xyz from per-camera maps ``xyz`` (B, V, 3, H, W).

    Every ``stride``-th pixel row and column of every camera, cropped to the workspace box
    (pixels without depth fall outside it), then farthest point sampling. A cloud with fewer
    valid points than ``num_points`` repeats valid points; one with none keeps all points.
    """
    pts = xyz[..., ::stride, ::stride]
    b = pts.shape[0]
    flat = pts.flatten(0, 1)  # (B*V, 3, h, w)
    valid = pixel_validity(flat, normalizer)[:, 0].reshape(b, -1)  # (B, V*h*w)
    points = normalizer.normalize(flat.permute(0, 2, 3, 1).reshape(b, -1, 3))
    valid = (valid > 0) | ~(valid > 0).any(-1, keepdim=True)
    k = min(num_points, points.shape[1])
    idx = farthest_point_sampling(points, k, valid=valid)
    # FPS takes every valid point before any invalid one; map the invalid picks back onto the first valid point.
    first_valid = valid.float().argmax(-1, keepdim=True).expand_as(idx)
    idx = torch.where(gather_tokens(valid, idx), idx, first_valid)
    if k < num_points:
        idx = torch.cat([idx, idx[:, : num_points - k]], 1)
    return gather_tokens(points, idx)


class _PointEncoder(nn.Module):
    """DP3's encoder: per-point MLP 3 -> 64 -> 128 -> 256 (LayerNorm + ReLU), max-pool, Linear + LayerNorm."""

    def __init__(self, out_dim: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for a, b in ((3, 64), (64, 128), (128, 256)):
            layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]
        self.mlp = nn.Sequential(*layers)
        self.out = nn.Sequential(nn.Linear(256, out_dim), nn.LayerNorm(out_dim))

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        """(B, P, 3) -> (B, out_dim)."""
        return self.out(self.mlp(points).max(dim=1).values)


@register_policy(DP3Config, presets=PRESETS)
class DP3(Policy):
    """DP3 policy (``dp3``), keypose or trajectory mode, world-frame actions in normalised units."""

    config: DP3Config
    samplers = SAMPLERS

    def __init__(self, config: DP3Config, stats: DatasetStats, text_encoder: Any = None) -> None:
        super().__init__(config, stats)
        self.text_encoder = TextEncoder(max_length=config.text_max_length) if text_encoder is None else text_encoder
        self.normalizer = WorkspaceNormalizer(stats.workspace_min, stats.workspace_max)
        self._clouds: OrderedDict[bytes, torch.Tensor] = OrderedDict()
        d = config.encoder_dim
        self.point_encoder = _PointEncoder(d)
        self.text_proj = nn.Linear(self.text_encoder.feature_dim, d)
        self.language = AttentionStack(config.num_lang_layers, d, config.num_heads, kind="cross", attention="none")
        self.state_mlp = nn.Sequential(nn.Linear(config.nhist * PROPRIO_DIM, config.state_dim), nn.ReLU(),
                                       nn.Linear(config.state_dim, config.state_dim))
        self.unet = ConditionalUnet1D(9, d + config.state_dim, out_dim=10, down_dims=config.down_dims)
        self.set_sampler(config.sampler, config.ddim_steps)

    def set_sampler(self, sampler: str | None, steps: int | None = None) -> None:
        """DDIM with ``steps`` steps (DP3's sampler) or DDPM with every step; None keeps the current one."""
        sampler, steps = resolve_sampler(sampler, steps, self.config.sampler, self.config.ddim_steps,
                                         self.config.diffusion_steps)
        self.config.sampler = sampler
        if sampler == "ddim":
            self.config.ddim_steps = steps
        self.diffusion = PoseDiffusion(DiffusionConfig(
            num_train_timesteps=self.config.diffusion_steps, position_beta_schedule="squaredcos_cap_v2",
            rotation_beta_schedule="squaredcos_cap_v2", position_prediction_type="sample",
            rotation_prediction_type="sample", sampler=sampler,
            num_inference_steps=steps if sampler == "ddim" else None))

    def condition(self, batch: dict[str, Any]) -> torch.Tensor:
        """The global conditioning vector (B, encoder_dim + state_dim) of a batch."""
        missing = [k for k in ("xyz", "proprio", "instruction") if k not in batch]
        if missing:
            raise ValueError(f"batch lacks {missing}; see the batch layout in maniskill_dda.policies.base")
        device, dtype = self.text_proj.weight.device, self.text_proj.weight.dtype
        xyz, proprio = (torch.as_tensor(batch[k]).to(device, dtype) for k in ("xyz", "proprio"))
        if xyz.dim() != 5 or xyz.shape[1] != len(self.config.cameras) or xyz.shape[2] != 3:
            raise ValueError(f"batch['xyz'] must be (B, {len(self.config.cameras)}, 3, H, W), got {tuple(xyz.shape)}")
        if proprio.shape[1:] != (self.config.nhist, PROPRIO_DIM):
            raise ValueError(f"batch['proprio'] must be (B, nhist={self.config.nhist}, 8), got {tuple(proprio.shape)}")
        points = self._point_clouds(xyz)
        text = self.text_encoder.encode_batch(list(batch["instruction"]))
        lang = self.text_proj(text.features.to(device, dtype))
        pooled = self.language(self.point_encoder(points)[:, None], context=lang,
                               padding_mask=(~text.mask.bool()).to(device))[:, 0]
        state = torch.cat([self.normalizer.normalize(proprio[..., :3]), proprio[..., 3:]], -1).flatten(1)
        return torch.cat([pooled, self.state_mlp(state)], -1)

    def _point_clouds(self, xyz: torch.Tensor) -> torch.Tensor:
        """:func:`crop_and_sample_points` of each batch item, memoised by the item's xyz bytes.

        The cloud is a deterministic function of the observation and FPS dominates a CPU
        training step, so repeated (un-augmented) samples reuse their cloud; the cache is
        bounded (least recently used entries go) and not part of the checkpoint.
        """
        keys = [hashlib.blake2b(x.detach().cpu().float().numpy().tobytes(), digest_size=16).digest() for x in xyz]
        missing = [i for i, k in enumerate(keys) if k not in self._clouds]
        if missing:
            fresh = crop_and_sample_points(xyz[missing], self.normalizer, self.config.num_points,
                                           self.config.point_stride)
            for i, cloud in zip(missing, fresh, strict=True):
                self._clouds[keys[i]] = cloud.clone()  # a view would keep the whole batch alive
        for k in keys:
            self._clouds.move_to_end(k)
        while len(self._clouds) > _CLOUD_CACHE_SIZE:
            self._clouds.popitem(last=False)
        return torch.stack([self._clouds[k] for k in keys]).to(xyz)

    def _denoise(self, pos: torch.Tensor, rot: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> tuple:
        out = self.unet(torch.cat([pos, rot], -1), t, cond)
        return out[..., :3], out[..., 3:9], out[..., 9]

    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """MSE on the clean pose sequence (sample prediction) + gripper BCE."""
        cond = self.condition(batch)
        action = torch.as_tensor(batch["action"]).to(cond)
        if action.dim() != 3 or action.shape[1:] != (self.config.traj_len, PROPRIO_DIM):
            raise ValueError(f"batch['action'] must be (B, traj_len={self.config.traj_len}, 8), "
                             f"got {tuple(action.shape)}")
        pos0, rot0 = self.normalizer.normalize(action[..., :3]), quat_to_6d(action[..., 3:7])
        t = self.diffusion.sample_timesteps(action.shape[0], device=cond.device)
        noisy_pos, noisy_rot, _, _ = self.diffusion.add_noise(pos0, rot0, t)
        pred_pos, pred_rot, open_logit = self._denoise(noisy_pos, noisy_rot, t, cond)
        l_pose = F.mse_loss(torch.cat([pred_pos, pred_rot], -1), torch.cat([pos0, rot0], -1))
        open_target = (action[..., 7] > 0.5).to(open_logit.dtype)
        l_open = F.binary_cross_entropy_with_logits(open_logit, open_target)
        loss = l_pose + self.config.loss_weight_gripper * l_open
        acc = ((open_logit > 0).to(open_target.dtype) == open_target).float().mean()
        return loss, {"loss": float(loss.detach()), "loss_pose": float(l_pose.detach()),
                      "loss_gripper": float(l_open.detach()), "gripper_accuracy": float(acc)}

    @torch.no_grad()
    def predict(self, batch: dict[str, Any]) -> list[Keypose | Trajectory]:
        """The next keypose (keypose mode) or trajectory per batch item, world frame, wxyz."""
        cond = self.condition(batch)
        b, t_len = cond.shape[0], self.config.traj_len
        result = self.diffusion.sample(lambda p, r, t: self._denoise(p, r, t, cond), (b, t_len, 3), (b, t_len, 6),
                                       device=cond.device, dtype=cond.dtype)
        positions = self.normalizer.denormalize(result.position).double().cpu().numpy()
        quats = sixd_to_quat(result.rotation).double().cpu().numpy()
        is_open = (result.last_output[2] > 0).cpu().numpy()
        if self.config.mode == "keypose":
            return [Keypose(p[0], q[0], bool(o[0])) for p, q, o in zip(positions, quats, is_open, strict=True)]
        return [Trajectory(p, q, o) for p, q, o in zip(positions, quats, is_open, strict=True)]
