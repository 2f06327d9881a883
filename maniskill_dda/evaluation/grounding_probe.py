"""A controlled test of instruction grounding: can a policy learn to go to the object a colour word names?

Each synthetic scene is one ``front`` camera looking at a table plane that spans the
workspace, with two blocks that differ only in colour, each one token cell
(``stride`` x ``stride`` pixels) painted in its colour and lifted to its own 3D position. The
instruction names one of them (``"reach the red block"``); the target keypose is that
block's position (``layout="reach"``) or, as in SlideBlock, where a push of a third, grey
block towards it starts (``layout="push"``). The gripper history is the same in every scene.
Only the colour word says which of the two blocks is meant, so a policy that ignores it is at
chance (0.5).

Layouts, colours and the named block are drawn fresh for every training batch, so the probe
measures a rule learnt, not scenes memorised; held-out layouts come from another seed.
`referent_accuracy` asks each held-out layout once per block and counts the predictions nearer
the asked block's keypose than the other's: an instruction-blind policy scores exactly 0.5.
The scene is the real observation contract (``rgb``, ``xyz``, ``proprio``,
``instruction``), so any policy's `compute_loss` and `predict` run on it unchanged, with its
own text encoder and image backbone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

__all__ = ["PALETTE", "TEMPLATES", "GroundingScenes", "make_scenes", "referent_accuracy", "swapped", "table_plane",
           "train_on_scenes"]

#: colours (RGB in [0, 1]) the probe's blocks take, by the word that names them
PALETTE: dict[str, tuple[float, float, float]] = {
    "red": (0.9, 0.1, 0.1), "blue": (0.1, 0.2, 0.9), "green": (0.1, 0.75, 0.15), "yellow": (0.95, 0.9, 0.1),
}


@dataclass
class GroundingScenes:
    """A batch of probe scenes: the policy batch (keypose mode), the keypose of the named block and the one the
    other block would give (B, 3), and per scene the (named, other) colours."""

    batch: dict
    target: torch.Tensor
    distractor: torch.Tensor
    colours: list[tuple[str, str]]


def table_plane(lo: torch.Tensor, hi: torch.Tensor, size: int) -> torch.Tensor:
    """The xyz map (3, size, size) of a camera looking straight down at a plane spanning the workspace box
    [lo, hi] in x and y, 5 cm above its floor: the synthetic scenes' table."""
    u = (torch.arange(size) + 0.5) / size
    return torch.stack([lo[0] + u[None, :].expand(size, size) * (hi - lo)[0],
                        lo[1] + u[:, None].expand(size, size) * (hi - lo)[1],
                        torch.full((size, size), float(lo[2]) + 0.05)])


#: how far behind the grey block the "push" layout's keypose is (m)
PUSH_STANDOFF = 0.1
#: the grey block of the "push" layout
GREY = (0.6, 0.6, 0.6)
#: instructions per layout
TEMPLATES = {"reach": "reach the {} block", "push": "push the grey block to the {} target"}


def make_scenes(n: int, workspace_min, workspace_max, gen: torch.Generator, size: int = 32, stride: int = 8,
                colours: tuple[str, ...] = ("red", "blue"), layout: str = "reach") -> GroundingScenes:
    """`n` scenes of `size` px, each with two blocks of two distinct `colours` (named: the first of the pair).

    The blocks sit on distinct cells of the stride-`stride` grid, at 3D positions at least 10%
    of the workspace inside it and at least 15 cm apart; the rest of the image is dim noise.
    ``layout="reach"``: the keypose is the named block. ``layout="push"`` (as in SlideBlock): a
    third, grey block is the object, and the keypose is `PUSH_STANDOFF` behind it on the side
    away from the named block, where a push towards the named block starts; the two possible
    keyposes are at least 6 cm apart. Nothing coloured marks that keypose: the colour word
    only says from which side to approach.
    """
    if len(colours) < 2 or any(c not in PALETTE for c in colours):
        raise ValueError(f"colours must be at least two of {sorted(PALETTE)}, got {colours}")
    if size % stride:
        raise ValueError(f"size ({size}) must be a multiple of stride ({stride})")
    if layout not in TEMPLATES:
        raise ValueError(f"layout must be one of {sorted(TEMPLATES)}, got '{layout}'")
    lo, hi = torch.tensor(workspace_min, dtype=torch.float32), torch.tensor(workspace_max, dtype=torch.float32)
    margin = 0.1 * (hi - lo)
    xyz = table_plane(lo, hi, size).expand(n, 1, 3, size, size).clone()
    rgb = 0.3 * torch.rand(n, 1, 3, size, size, generator=gen)
    grid = size // stride
    blocks = 3 if layout == "push" else 2
    target, distractor, named = torch.zeros(n, 3), torch.zeros(n, 3), torch.zeros(n, 3)
    pairs = []
    for i in range(n):
        while True:
            p = lo + margin + torch.rand(blocks, 3, generator=gen) * (hi - lo - 2 * margin)
            if layout == "reach":
                goal, other = p[0], p[1]
                if float((p[0] - p[1]).norm()) >= 0.15:
                    break
                continue
            away = [(p[2] - p[k]) / (p[2] - p[k]).norm() for k in (0, 1)]
            goal, other = p[2] + PUSH_STANDOFF * away[0], p[2] + PUSH_STANDOFF * away[1]
            if (min(float(torch.cdist(p, p)[j, k]) for j in range(3) for k in range(j)) >= 0.15
                    and float((goal - other).norm()) >= 0.06 and bool((goal >= lo).all() and (goal <= hi).all())
                    and bool((other >= lo).all() and (other <= hi).all())):
                break
        target[i], distractor[i], named[i] = goal, other, p[0]
        pick = torch.randperm(len(colours), generator=gen)[:2].tolist()
        pair = (colours[pick[0]], colours[pick[1]])
        pairs.append(pair)
        cells = torch.randperm(grid * grid, generator=gen)[:blocks].tolist()
        paint = [PALETTE[pair[0]], PALETTE[pair[1]], GREY][:blocks]
        for k, (cell, colour) in enumerate(zip(cells, paint, strict=True)):
            r, c = divmod(cell, grid)
            rows, cols = slice(stride * r, stride * (r + 1)), slice(stride * c, stride * (c + 1))
            xyz[i, 0, :, rows, cols] = p[k].view(3, 1, 1)
            rgb[i, 0, :, rows, cols] = torch.tensor(colour).view(3, 1, 1)
    rgb = (rgb * 255).round() / 255  # exactly what a uint8 image gives
    start = lo + 0.5 * (hi - lo)
    proprio = torch.cat([start.expand(2, 3), torch.tensor([[1.0, 0, 0, 0]] * 2), torch.ones(2, 1)], -1)
    action = torch.cat([target, torch.tensor([[0.0, 1.0, 0.0, 0.0]]).expand(n, 4), torch.ones(n, 1)], -1)
    batch = {"rgb": rgb, "xyz": xyz, "proprio": proprio.expand(n, 2, 8).clone(), "action": action[:, None],
             "instruction": [TEMPLATES[layout].format(a) for a, _ in pairs], "referent_position": named}
    return GroundingScenes(batch, target, distractor, pairs)


def train_on_scenes(policy, steps: int, batch_size: int, lr: float, gen: torch.Generator,
                    **scene_kwargs) -> list[float]:
    """Train `policy` for `steps` AdamW steps (one-cycle schedule) on fresh probe scenes of its image size
    (`make_scenes` arguments in `scene_kwargs`); returns the losses."""
    scene_kwargs.setdefault("size", policy.config.image_size)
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


def swapped(scenes: GroundingScenes, layout: str = "reach") -> GroundingScenes:
    """The same scenes with the instruction naming the other block: same images, same positions, the
    keyposes exchanged."""
    pairs = [(b, a) for a, b in scenes.colours]
    batch = {**scenes.batch, "instruction": [TEMPLATES[layout].format(a) for a, _ in pairs],
             "action": torch.cat([scenes.distractor[:, None], scenes.batch["action"][:, :, 3:]], -1)}
    batch.pop("referent_position")  # the other block's position is not kept; predictions do not read it
    return GroundingScenes(batch, scenes.distractor.clone(), scenes.target.clone(), pairs)


def referent_accuracy(policy, scenes: GroundingScenes, seed: int = 0,
                      layout: str = "reach") -> tuple[float, np.ndarray]:
    """The same-layout, per-instruction protocol: each scene is asked once per block, and a prediction
    counts when it is nearer the asked block's keypose than the other's. A policy that ignores the
    instruction predicts the same under both and scores exactly 0.5. Returns the share and the
    distance (m) of each prediction to its asked keypose (2B,)."""
    policy.eval()
    right, dist = [], []
    for asked in (scenes, swapped(scenes, layout)):
        torch.manual_seed(seed)
        with torch.no_grad():
            predicted = np.stack([a.position for a in policy.predict(asked.batch)])
        to_target = np.linalg.norm(predicted - asked.target.numpy(), axis=1)
        right.append(to_target < np.linalg.norm(predicted - asked.distractor.numpy(), axis=1))
        dist.append(to_target)
    return float(np.mean(np.concatenate(right))), np.concatenate(dist)
