"""3D rotary position encoding (RoPE extended to xyz), used by the relative attention layers.

The ``dim`` channels of a query or key vector are split into three equal blocks, one per
axis (x, y, z), each of ``d = dim / 3`` channels. Inside a block, channels ``(2i, 2i + 1)``
form a pair (interleaved layout) that is rotated in its plane by the angle

    angle_i = position_scale * coordinate * base ** (-2 i / d),   i = 0 .. d/2 - 1.

Because rotations compose, ``R(p_q)^T R(p_k) = R(p_k - p_q)``, so the dot product of a
rotated query and a rotated key depends on the positions only through ``p_q - p_k``: the
attention built on it is translation invariant.

Position scale. The project feeds positions normalised to [-1, 1] by the workspace bounds
(about 1 m of workspace per 2 units). With the plain RoPE frequencies (1 down to ~1/base)
and no scaling, even the fastest pair would turn by at most 2 rad across the whole
workspace and every other pair would hardly move, so nearby points would be almost
indistinguishable. ``position_scale`` multiplies the coordinates before the angles are
taken; the default, 100, gives the fastest pair a wavelength of 2 pi / 100 ~ 0.063
normalised units (~3 cm in a 1 m workspace) and the slowest ones wavelengths far beyond the
workspace, so the frequencies span centimetres to the whole scene. Pass 1.0 for the plain
formula on raw coordinates (e.g. metres with a different range).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["DEFAULT_POSITION_SCALE", "RotaryPositionEncoding3D", "apply_rotary", "rotate_pairs"]

#: Default multiplier on [-1, 1]-normalised coordinates before computing rotary angles.
DEFAULT_POSITION_SCALE = 100.0


def rotate_pairs(x: torch.Tensor) -> torch.Tensor:
    """For interleaved pairs ``(a, b)`` along the last axis, return ``(-b, a)`` (a 90-degree turn)."""
    pairs = x.unflatten(-1, (-1, 2))
    return torch.stack([-pairs[..., 1], pairs[..., 0]], -1).flatten(-2)


def apply_rotary(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate each interleaved channel pair of ``x`` by the angle whose cos/sin are given.

    ``cos`` and ``sin`` come from :class:`RotaryPositionEncoding3D` (each value repeated for
    both channels of its pair) and must broadcast against ``x``, e.g. ``x`` of shape
    (B, H, N, dim) with ``cos``/``sin`` of shape (B, 1, N, dim).
    """
    return x * cos + rotate_pairs(x) * sin


class RotaryPositionEncoding3D(nn.Module):
    """Cos/sin tables of the 3D rotary encoding for a set of xyz positions.

    Args:
        dim: number of channels the encoding is applied to (in the attention layers: the
            per-head dimension). Must be divisible by 3 with an even per-axis block
            (``dim % 6 == 0``).
        base: RoPE base; the per-axis frequencies are ``base ** (-2 i / d)``.
        position_scale: multiplier on the coordinates before the angles are taken (see the
            module docstring for the choice of the default).
    """

    def __init__(self, dim: int, base: float = 10000.0, position_scale: float = DEFAULT_POSITION_SCALE) -> None:
        super().__init__()
        if dim % 3 != 0 or (dim // 3) % 2 != 0:
            raise ValueError(f"rotary dim must split into 3 even per-axis blocks (dim % 6 == 0), got {dim}")
        self.dim = dim
        self.axis_dim = dim // 3
        self.base = float(base)
        self.position_scale = float(position_scale)
        i = torch.arange(self.axis_dim // 2, dtype=torch.float64)
        freqs = self.base ** (-2.0 * i / self.axis_dim)
        self.register_buffer("freqs", freqs, persistent=False)

    def angles(self, positions: torch.Tensor) -> torch.Tensor:
        """Per-pair rotation angles (..., dim / 2) for positions (..., 3): blocks x, y, z in order."""
        if positions.shape[-1] != 3:
            raise ValueError(f"positions must end with 3 coordinates, got shape {tuple(positions.shape)}")
        freqs = self.freqs.to(device=positions.device, dtype=positions.dtype)
        ang = (self.position_scale * positions)[..., :, None] * freqs  # (..., 3, d/2)
        return ang.flatten(-2)

    def forward(self, positions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return ``(cos, sin)``, each (..., dim), for positions (..., 3), ready for :func:`apply_rotary`."""
        ang = self.angles(positions).repeat_interleave(2, dim=-1)
        return ang.cos(), ang.sin()

    def extra_repr(self) -> str:
        """Summary shown when the module is printed."""
        return f"dim={self.dim}, base={self.base}, position_scale={self.position_scale}"
