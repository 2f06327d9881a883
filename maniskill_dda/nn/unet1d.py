"""A conditional 1D U-Net over action sequences with FiLM conditioning (the Diffusion Policy / DP3 denoiser).

Input ``x`` (B, T, D): T poses of D channels; ``t`` (B,) diffusion steps; ``cond`` (B, G) a
global conditioning vector (observation features). The diffusion step is embedded
(sinusoidal -> Linear -> Mish -> Linear) and concatenated with ``cond``; every residual block
modulates its first convolution's output with FiLM, ``scale * h + shift`` from a Linear of
that vector. Convolutions have kernel 5 with GroupNorm (8 groups) and Mish. Down-sampling
is a stride-2 convolution; up-sampling interpolates to the matching skip connection's length
(nearest) and convolves, so any horizon works, T = 1 (a single keypose) included. At T = 1
GroupNorm normalises each group's channels alone: with 2 channels per group every output is
+-1 and no gradient passes (measured: a 16-wide U-Net could not fit two keyposes), so keep
at least 8 channels per group (widths >= 64).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from maniskill_dda.nn.attention import sinusoidal_embedding

__all__ = ["ConditionalUnet1D", "ConditionalResidualBlock1D"]


def _conv_block(in_ch: int, out_ch: int, kernel: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv1d(in_ch, out_ch, kernel, padding=kernel // 2), nn.GroupNorm(8, out_ch), nn.Mish())


class ConditionalResidualBlock1D(nn.Module):
    """Two convolution blocks with FiLM (per-channel scale and shift from ``cond``) between them, residual."""

    def __init__(self, in_ch: int, out_ch: int, cond_dim: int, kernel: int = 5) -> None:
        super().__init__()
        self.block1, self.block2 = _conv_block(in_ch, out_ch, kernel), _conv_block(out_ch, out_ch, kernel)
        self.film = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * out_ch))
        self.residual = nn.Conv1d(in_ch, out_ch, 1) if in_ch != out_ch else nn.Identity()

    def forward(self, x: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """``x`` (B, C_in, T), ``cond`` (B, cond_dim) -> (B, C_out, T)."""
        scale, shift = self.film(cond)[..., None].chunk(2, dim=1)
        return self.block2(scale * self.block1(x) + shift) + self.residual(x)


class _Upsample(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv1d(channels, channels, 3, padding=1)

    def forward(self, x: torch.Tensor, length: int) -> torch.Tensor:
        return self.conv(F.interpolate(x, size=length, mode="nearest"))


class ConditionalUnet1D(nn.Module):
    """The denoiser: ``forward(x (B, T, D), t (B,), cond (B, G)) -> (B, T, out_dim)``.

    Args:
        in_dim: channels D of the noisy sequence.
        cond_dim: width G of the global conditioning vector.
        out_dim: output channels (default ``in_dim``).
        down_dims: channels of each resolution level (DP3: 512, 1024, 2048; "simple" DP3: 128, 256, 384).
        step_dim: width of the diffusion-step embedding.
    """

    def __init__(self, in_dim: int, cond_dim: int, out_dim: int | None = None,
                 down_dims: Sequence[int] = (128, 256, 384), step_dim: int = 128) -> None:
        super().__init__()
        if not down_dims or any(d % 8 for d in down_dims):
            raise ValueError(f"down_dims must be multiples of 8 (GroupNorm with 8 groups), got {list(down_dims)}")
        self.step_dim = step_dim
        self.step_mlp = nn.Sequential(nn.Linear(step_dim, 4 * step_dim), nn.Mish(), nn.Linear(4 * step_dim, step_dim))
        c = step_dim + cond_dim
        dims = [in_dim, *down_dims]
        self.down = nn.ModuleList(
            nn.ModuleList([ConditionalResidualBlock1D(a, b, c), ConditionalResidualBlock1D(b, b, c)])
            for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.downsample = nn.ModuleList(nn.Conv1d(d, d, 3, stride=2, padding=1) for d in down_dims[:-1])
        self.mid = nn.ModuleList([ConditionalResidualBlock1D(down_dims[-1], down_dims[-1], c) for _ in range(2)])
        ups = list(zip(reversed(down_dims[:-1]), reversed(down_dims[1:]), strict=True))  # (skip width, input width)
        self.upsample = nn.ModuleList(_Upsample(b) for _, b in ups)
        self.up = nn.ModuleList(
            nn.ModuleList([ConditionalResidualBlock1D(b + a, a, c), ConditionalResidualBlock1D(a, a, c)])
            for a, b in ups)
        self.final = nn.Sequential(_conv_block(down_dims[0], down_dims[0], 5),
                                   nn.Conv1d(down_dims[0], out_dim or in_dim, 1))

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """Denoiser output (B, T, out_dim) for the noisy sequence ``x`` (B, T, D) at steps ``t`` (B,)."""
        step = self.step_mlp(sinusoidal_embedding(t, self.step_dim).to(x.dtype))
        film = torch.cat([step, cond], -1)
        h = x.transpose(1, 2)
        skips = []
        for i, (block_a, block_b) in enumerate(self.down):
            h = block_b(block_a(h, film), film)
            if i < len(self.downsample):
                skips.append(h)
                h = self.downsample[i](h)
        for block in self.mid:
            h = block(h, film)
        for upsample, (block_a, block_b) in zip(self.upsample, self.up, strict=True):
            skip = skips.pop()
            h = upsample(h, skip.shape[-1])
            h = block_b(block_a(torch.cat([h, skip], 1), film), film)
        return self.final(h).transpose(1, 2)
