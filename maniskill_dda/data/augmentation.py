"""Image augmentation for training samples: a random rescale-and-crop that keeps rgb and xyz paired."""

from __future__ import annotations

import torch


def rescale_crop(rgb: torch.Tensor, xyz: torch.Tensor, scale_range: tuple[float, float] = (0.75, 1.25),
                 generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Random rescale of each view by s in `scale_range`, then a random crop (or pad) back to size.

    `rgb` and `xyz` are (V, C, H, W); each view draws its own scale and offset, applied to both
    maps through one nearest-neighbour gather, so every output pixel's rgb and xyz come from the
    same source pixel (bilinear xyz would invent points between foreground and background at
    depth edges). Where the rescaled image is smaller than the canvas (s < 1) the border is
    filled by repeating the edge pixels (rgb and xyz alike), so no fake points at the origin.
    """
    v, _, h, w = rgb.shape
    if xyz.shape[0] != v or xyz.shape[2:] != rgb.shape[2:]:
        raise ValueError(f"rgb {tuple(rgb.shape)} and xyz {tuple(xyz.shape)} must share views and size")
    lo, hi = scale_range
    both = torch.cat([rgb, xyz.to(rgb.dtype)], dim=1).reshape(v, -1, h * w)  # one gather for both maps
    out = torch.empty_like(both)
    for i in range(v):
        r = torch.rand(3, generator=generator)
        s = float(lo + (hi - lo) * r[0])
        flat = (_sample_index(h, s, float(r[1]))[:, None] * w + _sample_index(w, s, float(r[2]))[None, :]).reshape(-1)
        out[i] = both[i].index_select(1, flat)
    out = out.reshape(v, -1, h, w)
    c = rgb.shape[1]
    return out[:, :c].contiguous(), out[:, c:].to(xyz.dtype).contiguous()


def _sample_index(n: int, s: float, r: float) -> torch.Tensor:
    """Source index of each of the n output pixels for scale s and offset fraction r in [0, 1)."""
    extra = n * s - n  # > 0: crop window slides over the larger image; < 0: image slides inside the canvas
    offset = min(0.0, extra) + r * abs(extra)
    idx = torch.floor((torch.arange(n, dtype=torch.float64) + 0.5 + offset) / s).long()
    return idx.clamp_(0, n - 1)
