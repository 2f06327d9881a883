"""Augmentation for training samples: a random rescale-and-crop that keeps rgb and xyz paired
(:func:`rescale_crop`), or a random rigid motion of the whole scene in 3D (:func:`random_scene_motion`)."""

from __future__ import annotations

import math

import torch

from maniskill_dda.geometry import quat_multiply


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


#: Where a training sample is augmented: ``"image"`` (:func:`rescale_crop` of rgb and xyz) or
#: ``"scene"`` (:func:`random_scene_motion`: the images are untouched, so a frozen trunk's features
#: of them can be cached).
AUGMENT_SPACES: tuple[str, ...] = ("image", "scene")


class SceneMotion:
    """One rigid motion of the world: a rotation by ``yaw`` radians about the vertical axis through
    ``pivot``, then a translation by ``shift`` (metres).

    Applied alike to everything a sample holds in world coordinates (the xyz maps, the
    proprioception, the target poses, the referent position), it moves the whole scene and
    its labels together, so the sample stays consistent.
    """

    def __init__(self, yaw: float, shift: torch.Tensor, pivot: torch.Tensor) -> None:
        c, s = math.cos(yaw), math.sin(yaw)
        self.yaw = float(yaw)
        self.rotation = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
        self.quat = torch.tensor([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)], dtype=torch.float64)  # wxyz
        self.pivot = pivot.to(torch.float64)
        self.shift = shift.to(torch.float64)

    def points(self, p: torch.Tensor) -> torch.Tensor:
        """Moved positions of ``p`` (..., 3); NaN entries (an unknown referent) stay NaN."""
        q = (p.to(torch.float64) - self.pivot) @ self.rotation.T + self.pivot + self.shift
        return q.to(p.dtype)

    def xyz_maps(self, xyz: torch.Tensor) -> torch.Tensor:
        """Moved xyz maps (V, 3, H, W)."""
        return self.points(xyz.movedim(1, -1)).movedim(-1, 1).contiguous()

    def poses(self, poses: torch.Tensor) -> torch.Tensor:
        """Moved gripper poses (..., 8): position, wxyz quaternion (rotated in the world frame), openness."""
        out = poses.clone()
        out[..., :3] = self.points(poses[..., :3])
        rotated = quat_multiply(self.quat.numpy(), poses[..., 3:7].detach().cpu().numpy())
        out[..., 3:7] = torch.from_numpy(rotated).to(poses.dtype)
        return out


def random_scene_motion(max_yaw: float, max_shift: float, pivot: torch.Tensor,
                        generator: torch.Generator | None = None) -> SceneMotion:
    """A :class:`SceneMotion` with yaw uniform in [-max_yaw, max_yaw] radians and each shift axis
    uniform in [-max_shift, max_shift] metres (vertical included), about ``pivot`` (3,)."""
    r = torch.rand(4, generator=generator, dtype=torch.float64) * 2 - 1
    return SceneMotion(float(r[0]) * max_yaw, r[1:] * max_shift, pivot)
