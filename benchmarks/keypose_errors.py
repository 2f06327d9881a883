"""Open-loop position error of a checkpoint, broken down by keypose index and task.

Usage:
    python benchmarks/keypose_errors.py --checkpoint RUN --data data/train.h5 [--split val] [--max-samples 200]

The training loop's validation reports one median over all samples; that median is
dominated by the easy predictions (keyposes close to the current gripper). This prints the
median and mean error per keypose index (0 = the first prediction of an episode, which has
to find the object in the images) and per task, with DDIM/DDPM sampling as configured in the
checkpoint and torch seeded per sample. Beside each median, *stay* is the median distance from
the current gripper to the target: the error of a policy that does not move, which a trained
one must beat. On play data (CALVIN), where one episode holds several instructions, the
samples that start a new instruction are also grouped apart ("segment start").
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Literal

import h5py
import numpy as np
import torch
import tyro

from maniskill_dda.policies.checkpoint import load_policy
from maniskill_dda.train import final_position, load_datasets, predict_sample


def main(
    checkpoint: Path,
    data: Path,
    which: Literal["best", "last"] = "best",
    split: Literal["train", "val"] = "val",
    max_samples: int = 200,
) -> None:
    """Predict evenly spaced samples of --split open loop and print the position error per keypose index and task.

    Args:
        checkpoint: a run folder or checkpoint folder.
        data: a training set built by `mdda build-dataset` (.h5).
        which: the run's best or last checkpoint.
        split: the split of --data to predict.
        max_samples: samples to predict, evenly spaced over the split.
    """
    policy = load_policy(checkpoint, which=which)
    dataset, _, _ = load_datasets([data], split, policy.config, augment=False)
    with h5py.File(data, "r") as f:
        ids = f["splits"][split][:]
        keypose_index = f["samples"]["keypose_index"][:][ids]
        episode = f["samples"]["episode"][:][ids]
        folders = [x.decode() if isinstance(x, bytes) else str(x) for x in f["episodes"]["folder"][:]]
        instruction = f["samples"]["instruction"][:][ids]
    segment_start = np.r_[True, (instruction[1:] != instruction[:-1]) | (episode[1:] != episode[:-1])]
    play = bool(np.any(segment_start & (keypose_index != 0)))
    by_index, by_task, by_segment = defaultdict(list), defaultdict(list), defaultdict(list)
    picks = np.unique(np.linspace(0, len(dataset) - 1, min(max_samples, len(dataset))).round().astype(int))
    for j in picks:
        sample = dataset[int(j)]
        torch.manual_seed(int(j))
        position = final_position(predict_sample(policy, sample))
        target = sample["action"][-1, :3].numpy()
        err = 100 * float(np.linalg.norm(position - target))
        stay = 100 * float(np.linalg.norm(sample["proprio"][-1, :3].numpy() - target))
        by_index[min(int(keypose_index[j]), 4)].append((err, stay))
        task = folders[episode[j]].rstrip("/").split("/")[-1]
        by_task[(task, "first" if keypose_index[j] == 0 else "later")].append((err, stay))
        if play and keypose_index[j] != 0:
            by_segment["segment start" if segment_start[j] else "within segment"].append((err, stay))
    print(f"{checkpoint} ({which}), {split} split, {len(picks)} samples; position error in cm")

    def row(label: str, e: list[tuple[float, float]]) -> None:
        err, stay = np.array(e).T
        print(f"{label:<30} {len(e):>4} {np.median(err):>8.2f} {np.mean(err):>8.2f} {np.median(stay):>8.2f}")

    print(f"{'keypose index':<30} {'n':>4} {'median':>8} {'mean':>8} {'stay':>8}")
    for k in sorted(by_index):
        row(str(k) if k < 4 else "4+", by_index[k])
    if by_segment:
        print(f"{'later keyposes of play data':<30} {'n':>4} {'median':>8} {'mean':>8} {'stay':>8}")
        for key in sorted(by_segment, reverse=True):
            row(key, by_segment[key])
    print(f"{'task / keypose':<30} {'n':>4} {'median':>8} {'mean':>8} {'stay':>8}")
    for key in sorted(by_task):
        row(key[0] + " " + key[1], by_task[key])
    row("all", [x for e in by_index.values() for x in e])


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
