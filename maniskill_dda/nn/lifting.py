"""Lifting 2D feature maps to 3D scene tokens while keeping points without depth out.

A pixel whose depth is missing (ManiSkill renders depth 0 where nothing is hit within the
camera's range) unprojects to the camera origin. Plain bilinear downsampling of the xyz map
blends such pixels into their neighbours, and the resulting tokens float somewhere between
the camera and the table ("phantom tokens"; about a quarter of the front camera's pixels at
128 px in the RLBench-mirror scenes). Far background (walls, the floor beyond the table)
carries no task information either.

:func:`lift_valid_features` therefore treats a pixel as valid when its normalised position
lies inside the workspace box (``|normalize(p)| <= 1 + margin`` on every axis; the box is
the dataset's gripper-and-scene bounds, so camera origins and far background fall outside).
Each token's position is the bilinear average of the *valid* pixels only (same weights as
plain bilinear, renormalised), and a token with no valid pixel under it is marked invalid;
callers mask invalid tokens out of FPS and attention.

:func:`patch_colours` gives each token the mean colour of the valid pixels under it (the same
renormalised bilinear weights). A frozen ImageNet trunk's deeper features carry object
identity more than hue, and a 1x1 patch colour is what an instruction such as "the red jar"
has to be matched against.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from maniskill_dda.nn.backbone import WorkspaceNormalizer, lift_features

__all__ = ["pixel_validity", "masked_downsample_xyz", "lift_valid_features", "patch_colours", "lift_scene"]


def pixel_validity(xyz: torch.Tensor, normalizer: WorkspaceNormalizer, margin: float = 0.0) -> torch.Tensor:
    """(N, 1, H, W) float mask, 1 where the pixel's world xyz (N, 3, H, W) lies inside the workspace box."""
    norm = normalizer.normalize(xyz.permute(0, 2, 3, 1))
    inside = (norm.abs() <= 1.0 + margin).all(-1)
    return inside.to(xyz.dtype)[:, None]


def masked_downsample_xyz(
    xyz: torch.Tensor, valid: torch.Tensor, size: tuple[int, int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear resize of xyz (N, 3, H, W) to ``size`` using valid pixels only; returns (xyz, token_valid (N, h, w)).

    Any other per-pixel map (N, C, H, W), such as colours, resizes the same way.

    With every pixel valid the positions equal plain bilinear interpolation
    (``align_corners=False``, as :func:`maniskill_dda.nn.backbone.downsample_xyz`).
    """
    if tuple(xyz.shape[-2:]) == tuple(size):
        return xyz * valid, valid[:, 0] > 0
    weight = F.interpolate(valid, size=size, mode="bilinear", align_corners=False)
    summed = F.interpolate(xyz * valid, size=size, mode="bilinear", align_corners=False)
    return summed / weight.clamp_min(1e-6), weight[:, 0] > 1e-6


def lift_valid_features(
    features: torch.Tensor, xyz: torch.Tensor, num_views: int, normalizer: WorkspaceNormalizer, margin: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Scene tokens ``(tokens (B, V*h*w, C), positions (B, V*h*w, 3), valid (B, V*h*w))``.

    ``features`` (B*V, C, h, w) and world ``xyz`` (B*V, 3, H, W) as for
    :func:`maniskill_dda.nn.backbone.lift_features`; positions are normalised to [-1, 1].
    A sample with no valid token at all keeps every token valid (so attention never sees
    an all-masked row); invalid tokens keep their (meaningless) positions and must be masked.
    """
    bv, c, h, w = features.shape
    if bv % num_views or xyz.shape[0] != bv:
        raise ValueError(f"features ({bv}) and xyz ({xyz.shape[0]}) must both hold B * {num_views} camera maps")
    pix_valid = pixel_validity(xyz, normalizer, margin)
    down, tok_valid = masked_downsample_xyz(xyz, pix_valid, (h, w))
    b = bv // num_views
    pos = normalizer.normalize(down.permute(0, 2, 3, 1)).reshape(b, num_views * h * w, 3)
    valid = tok_valid.reshape(b, num_views * h * w)
    valid = valid | ~valid.any(-1, keepdim=True)
    tokens = features.permute(0, 2, 3, 1).reshape(b, num_views * h * w, c)
    return tokens, pos, valid


def patch_colours(
    rgb: torch.Tensor, xyz: torch.Tensor, size: tuple[int, int], num_views: int, normalizer: WorkspaceNormalizer,
    margin: float = 0.0,
) -> torch.Tensor:
    """Per-token mean colour (B, V*h*w, 3) in [-1, 1] of the valid pixels under each token.

    ``rgb`` (B*V, 3, H, W) in [0, 1] and world ``xyz`` (B*V, 3, H, W); ``size`` is the token
    grid (h, w). Validity is :func:`pixel_validity`'s, so the colour of a token on an object's
    edge is the object's, not the background's; a token without valid pixels gets 0.
    """
    bv = rgb.shape[0]
    if bv % num_views or xyz.shape[0] != bv:
        raise ValueError(f"rgb ({bv}) and xyz ({xyz.shape[0]}) must both hold B * {num_views} camera maps")
    pix_valid = pixel_validity(xyz, normalizer, margin)
    colour, tok_valid = masked_downsample_xyz(rgb * 2 - 1, pix_valid, size)
    colour = colour * tok_valid[:, None].to(colour.dtype)
    h, w = size
    return colour.permute(0, 2, 3, 1).reshape(bv // num_views, num_views * h * w, 3)


def lift_scene(
    features: torch.Tensor, rgb: torch.Tensor, xyz: torch.Tensor, num_views: int, normalizer: WorkspaceNormalizer,
    workspace_mask: bool = True, colour_proj: nn.Module | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The scene tokens of the 3D policies: ``(tokens (B, N, C), positions (B, N, 3), valid (B, N))``.

    ``features`` (B*V, C, h, w) from an image backbone, ``rgb`` (B*V, 3, H, W) in [0, 1] and
    world ``xyz`` (B*V, 3, H, W). With ``workspace_mask`` pixels outside the workspace box are
    left out (:func:`lift_valid_features`), otherwise every token is valid (plain bilinear
    lifting). ``colour_proj`` (a module mapping 3 -> C), when given, adds each token's
    :func:`patch_colours` through it.
    """
    if workspace_mask:
        tokens, positions, valid = lift_valid_features(features, xyz, num_views, normalizer)
    else:
        tokens, positions = lift_features(features, xyz, num_views, normalizer)
        valid = torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)
    if colour_proj is not None:
        margin = 0.0 if workspace_mask else float("inf")
        tokens = tokens + colour_proj(patch_colours(rgb, xyz, tuple(features.shape[-2:]), num_views, normalizer,
                                                    margin=margin))
    return tokens, positions, valid
