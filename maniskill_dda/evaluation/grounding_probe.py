"""A controlled test of instruction grounding: can a policy learn to go to the object a colour word names?

Each synthetic scene is one ``front`` camera looking at a table plane that spans the
workspace, with two blocks that differ only in colour, each one token cell
(``stride`` x ``stride`` pixels) painted in its colour and lifted to its own 3D position. The
instruction names one of them (``"reach the red block"``); the target keypose is that
block's position, and the gripper history is the same in every scene. Only the colour word
says which of the two blocks is meant, so a policy that ignores it is at chance (0.5).

Layouts, colours and the named block are drawn fresh for every training batch, so the probe
measures a rule learnt, not scenes memorised; held-out layouts come from another seed.
`referent_accuracy` is the share of held-out predictions nearer the named block than the
other one. The scene is the real observation contract (``rgb``, ``xyz``, ``proprio``,
``instruction``), so any policy's `compute_loss` and `predict` run on it unchanged, with its
own text encoder and image backbone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["PALETTE", "GroundingScenes", "make_scenes", "referent_accuracy", "train_on_scenes"]

#: colours (RGB in [0, 1]) the probe's blocks take, by the word that names them
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.9, 0.1, 0.1), "blue": (0.1, 0.2, 0.9), "green": (0.1, 0.75, 0.15), "yellow": (0.95, 0.9, 0.1),
}


@dataclass
class GroundingScenes:
    """A batch of probe scenes: the policy batch (keypose mode), and per scene the named and the other block (B, 3)."""

    batch: dict
    target: torch.Tensor
    distractor: torch.Tensor
    colours: list[tuple[str, str]]


def make_scenes(n: int, workspace_min, workspace_max, gen: torch.Generator, size: int = 32, stride: int = 8,
                colours: tuple[str, ...] = ("red", "blue"), template: str = "reach the {} block") -> GroundingScenes:
    """`n` scenes of `size` px, each with two blocks of two distinct `colours` (named: the first of the pair).

    The blocks sit on distinct cells of the stride-`stride` grid, at 3D positions at least 10%
    of the workspace inside it and at least 15 cm apart; the rest of the image is dim noise.
    """
    if len(colours) < 2 or any(c not in PALETTE for c in colours):
        raise ValueError(f"colours must be at least two of {sorted(PALETTE)}, got {colours}")
    if size % stride:
        raise ValueError(f"size ({size}) must be a multiple of stride ({stride})")
    lo, hi = torch.tensor(workspace_min, dtype=torch.float32), torch.tensor(workspace_max, dtype=torch.float32)
    margin = 0.1 * (hi - lo)
    u = (torch.arange(size) + 0.5) / size
    plane = torch.stack([lo[0] + u[None, :].expand(size, size) * (hi - lo)[0],
                         lo[1] + u[:, None].expand(size, size) * (hi - lo)[1],
                         torch.full((size, size), float(lo[2]) + 0.05)])
    xyz = plane.expand(n, 1, 3, size, size).clone()
    rgb = 0.3 * torch.rand(n, 1, 3, size, size, generator=gen)
    grid = size // stride
    positions = torch.zeros(n, 2, 3)
    pairs = []
    for i in range(n):
        while True:
            p = lo + margin + torch.rand(2, 3, generator=gen) * (hi - lo - 2 * margin)
            if float((p[0] - p[1]).norm()) >= 0.15:
                break
        positions[i] = p
        pick = torch.randperm(len(colours), generator=gen)[:2].tolist()
        pair = (colours[pick[0]], colours[pick[1]])
        pairs.append(pair)
        cells = torch.randperm(grid * grid, generator=gen)[:2].tolist()
        for k, (cell, colour) in enumerate(zip(cells, pair, strict=True)):
            r, c = divmod(cell, grid)
            rows, cols = slice(stride * r, stride * (r + 1)), slice(stride * c, stride * (c + 1))
            xyz[i, 0, :, rows, cols] = p[k].view(3, 1, 1)
            rgb[i, 0, :, rows, cols] = torch.tensor(PALETTE[colour]).view(3, 1, 1)
    rgb = (rgb * 255).round() / 255  # exactly what a uint8 image gives
    start = lo + 0.5 * (hi - lo)
    proprio = torch.cat([start.expand(2, 3), torch.tensor([[1.0, 0, 0, 0]] * 2), torch.ones(2, 1)], -1)
    action = torch.cat([positions[:, 0], torch.tensor([[0.0, 1.0, 0.0, 0.0]]).expand(n, 4), torch.ones(n, 1)], -1)
    batch = {"rgb": rgb, "xyz": xyz, "proprio": proprio.expand(n, 2, 8).clone(), "action": action[:, None],
             "instruction": [template.format(a) for a, _ in pairs]}
    return GroundingScenes(batch, positions[:, 0].clone(), positions[:, 1].clone(), pairs)


def train_on_scenes(policy, steps: int, batch_size: int, lr: float, gen: torch.Generator,
                    **scene_kwargs) -> list[float]:
    """Train `policy` for `steps` AdamW steps (one-cycle schedule) on fresh probe scenes; returns the losses."""
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=0.1)
    stats = policy.stats
    policy.train()
    losses = []
    for _ in range(steps):
        scenes = make_scenes(batch_size, stats.workspace_min, stats.workspace_max, gen, **scene_kwargs)
        loss, _ = policy.compute_loss(scenes.batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(float(loss.detach()))
    return losses


def referent_accuracy(policy, scenes: GroundingScenes, seed: int = 0) -> tuple[float, np.ndarray]:
    """Share of `scenes` whose predicted position is nearer the named block than the other one, and
    the prediction's distance (m) to the named block per scene."""
    policy.eval()
    torch.manual_seed(seed)
    with torch.no_grad():
        predicted = np.stack([a.position for a in policy.predict(scenes.batch)])
    to_target = np.linalg.norm(predicted - scenes.target.numpy(), axis=1)
    to_other = np.linalg.norm(predicted - scenes.distractor.numpy(), axis=1)
    return float(np.mean(to_target < to_other)), to_target
