"""Batched, deterministic farthest point sampling (FPS) in torch.

3D Diffuser Actor keeps a fraction of the scene tokens by FPS run on the token *feature
vectors* (its reference does so); sampling on the xyz positions is offered as an option.
The first sample is index ``start_index`` (0 by default) of every batch item; each next
sample is the point whose squared Euclidean distance to the already chosen set is largest
(ties go to the lowest index), so the result is fully deterministic.

An optional ``valid`` mask (B, N) keeps invalid points (e.g. pixels without depth, or points
outside the workspace) out of the sample: the first sample is then the first valid point,
and invalid points are chosen only once every valid point has been (when fewer than K are
valid), so a caller can mask them downstream.
"""

from __future__ import annotations

from typing import Literal

import torch

__all__ = ["farthest_point_sampling", "sample_tokens", "gather_tokens"]


@torch.no_grad()
def farthest_point_sampling(
    points: torch.Tensor, num_samples: int, start_index: int = 0, valid: torch.Tensor | None = None
) -> torch.Tensor:
    """Indices (B, K) of ``num_samples`` farthest-point samples of ``points`` (B, N, D), any D.

    The indices of one batch item are distinct as long as ``K <= N`` (required); the first
    one is ``start_index``, or the first valid point when ``valid`` (B, N) is given.
    Distances are computed in float32 at least (float64 inputs stay float64).
    """
    if points.dim() != 3:
        raise ValueError(f"points must be (B, N, D), got shape {tuple(points.shape)}")
    b, n, _ = points.shape
    if not 0 < num_samples <= n:
        raise ValueError(f"num_samples must be in 1..{n}, got {num_samples}")
    if not 0 <= start_index < n:
        raise ValueError(f"start_index must be in 0..{n - 1}, got {start_index}")
    if valid is not None:
        if valid.shape != (b, n):
            raise ValueError(f"valid must be (B, N) = {(b, n)}, got {tuple(valid.shape)}")
        valid = valid.to(device=points.device, dtype=torch.bool)
        counts = valid.sum(-1)
        most = int(counts.max())
        if bool((counts > 0).all()) and most < n:
            return _fps_over_valid_first(points, num_samples, valid, most)
    return _fps_dense(points, num_samples, start_index, valid)


def _fps_over_valid_first(points: torch.Tensor, num_samples: int, valid: torch.Tensor, most: int) -> torch.Tensor:
    """The same indices as :func:`_fps_dense`, computed over the ``most`` first points of a valid-first order.

    The dense loop costs O(K N); when most points are invalid (a workspace crop) only the
    valid ones can be chosen before the invalid ones, and those come in ascending index
    order, so running over the valid points (stable order, padded with the lowest invalid
    ones) and appending the remaining invalid indices gives exactly the dense result.
    """
    order = torch.sort((~valid).to(torch.uint8), dim=-1, stable=True).indices  # valid first, ascending
    head = order[:, :most]
    picked = _fps_dense(gather_tokens(points, head), min(num_samples, most), 0, gather_tokens(valid, head))
    idx = torch.gather(head, 1, picked)
    if num_samples > most:
        idx = torch.cat([idx, order[:, most:num_samples]], 1)
    return idx


@torch.no_grad()
def _fps_dense(points: torch.Tensor, num_samples: int, start_index: int, valid: torch.Tensor | None) -> torch.Tensor:
    """The FPS loop over every point (see :func:`farthest_point_sampling`)."""
    b, n, _ = points.shape
    pts = points if points.dtype == torch.float64 else points.float()
    idx = torch.empty(b, num_samples, dtype=torch.long, device=points.device)
    rows = torch.arange(b, device=points.device)
    current = torch.full((b,), start_index, dtype=torch.long, device=points.device)
    min_dist = torch.full((b, n), float("inf"), dtype=pts.dtype, device=points.device)
    if valid is not None:
        current = torch.where(valid.any(-1), valid.to(torch.uint8).argmax(-1), current)
        # Below every distance, above the chosen points' -1: picked only after all valid points.
        min_dist = min_dist.masked_fill(~valid, -0.5)
    for k in range(num_samples):
        idx[:, k] = current
        chosen = pts[rows, current]  # (B, D)
        dist = (pts - chosen[:, None, :]).square().sum(-1)
        min_dist = torch.minimum(min_dist, dist)
        # Already chosen points have distance 0; mark them so that duplicate points never get re-chosen.
        min_dist[rows, current] = -1.0
        current = min_dist.argmax(dim=-1)
    return idx


def gather_tokens(x: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Select tokens ``x`` (B, N, ...) at ``indices`` (B, K) -> (B, K, ...)."""
    idx = indices.reshape(*indices.shape, *([1] * (x.dim() - 2))).expand(-1, -1, *x.shape[2:])
    return torch.gather(x, 1, idx)


def sample_tokens(
    features: torch.Tensor,
    positions: torch.Tensor,
    num_samples: int,
    space: Literal["features", "xyz"] = "features",
    start_index: int = 0,
    valid: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """FPS-subsample scene tokens: returns ``(features (B, K, C), positions (B, K, 3), indices (B, K))``.

    ``space="features"`` (the 3D Diffuser Actor default) measures distances between feature
    vectors; ``space="xyz"`` between positions. ``valid`` (B, N) keeps invalid tokens out
    (see :func:`farthest_point_sampling`).
    """
    if space not in ("features", "xyz"):
        raise ValueError(f"space must be 'features' or 'xyz', got {space!r}")
    idx = farthest_point_sampling(features if space == "features" else positions, num_samples, start_index, valid)
    return gather_tokens(features, idx), gather_tokens(positions, idx), idx
