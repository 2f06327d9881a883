"""Differentiable torch rotation conversions: wxyz quaternions <-> matrices <-> 6D.

The torch counterparts of the numpy helpers in :mod:`maniskill_dda.geometry`, with the same
conventions: quaternions are **wxyz** (scalar first), unit quaternions are returned with a
non-negative scalar part, and the 6D representation is the first two matrix columns
concatenated, ``[m[:, 0], m[:, 1]]``, decoded by Gram-Schmidt. Every function accepts any
leading batch shape and keeps the input's dtype and device.
"""

from __future__ import annotations

import torch

__all__ = [
    "quat_normalize",
    "quat_to_matrix",
    "matrix_to_quat",
    "matrix_to_6d",
    "sixd_to_matrix",
    "quat_to_6d",
    "sixd_to_quat",
]

_EPS = 1e-12


def quat_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit wxyz quaternions (..., 4) with a non-negative scalar part (q and -q are one rotation)."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from wxyz quaternions (..., 4); the input need not be unit."""
    w, x, y, z = quat_normalize(q).unbind(-1)
    row0 = torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1)
    row1 = torch.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1)
    row2 = torch.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)
    return torch.stack([row0, row1, row2], -2)


def matrix_to_quat(m: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions (..., 4) from rotation matrices (..., 3, 3).

    Branch-free: builds the four candidate quaternions (one per choice of the largest
    component, as in Shepperd's method) and keeps, per matrix, the one whose largest
    component is best conditioned.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * component^2 for w, x, y, z.
    sq = torch.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], -1)
    # Unnormalised candidates: candidate k equals 4 * q_k * q (q_k the pivot component).
    cands = torch.stack(
        [
            torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, sq[..., 1], m10 + m01, m02 + m20], -1),
            torch.stack([m02 - m20, m10 + m01, sq[..., 2], m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, sq[..., 3]], -1),
        ],
        -2,
    )
    best = sq.argmax(dim=-1)
    idx = best[..., None, None].expand(*best.shape, 1, 4)
    q = torch.gather(cands, -2, idx).squeeze(-2)
    return quat_normalize(q)


def matrix_to_6d(m: torch.Tensor) -> torch.Tensor:
    """6D rotation representation (..., 6): the first two columns of the matrix, concatenated."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], -1)


def sixd_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """Rotation matrices (..., 3, 3) from 6D vectors by Gram-Schmidt (columns b1, b2, b1 x b2)."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], -1)


def quat_to_6d(q: torch.Tensor) -> torch.Tensor:
    """6D rotation representation (..., 6) of wxyz quaternions (..., 4)."""
    return matrix_to_6d(quat_to_matrix(q))


def sixd_to_quat(d6: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions (..., 4) from 6D rotation vectors (..., 6)."""
    return matrix_to_quat(sixd_to_matrix(d6))
