"""DP3's point-cloud step: crop + FPS of a batch (cache miss) against the memoised cloud (cache hit).

Usage: python benchmarks/dp3_point_clouds.py --data data/foundation50.h5 [--batch 8]
Prints milliseconds per batch for both and their ratio (one torch thread).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
import tyro
from maniskill_dda.baselines.dp3 import DP3

from maniskill_dda.data.keypose_dataset import KeyposeDataset, collate
from maniskill_dda.policies.base import make_config


def main(data: Path, batch: int = 8) -> None:
    """Time one cache miss and the median of five cache hits on the first `--batch` samples.

    Args:
        data: a training set built by `mdda build-dataset` (.h5).
        batch: samples in the batch (the first ones of the train split).
    """
    torch.set_num_threads(1)
    config = make_config("dp3", "cpu")
    ds = KeyposeDataset(data, cameras=list(config.cameras))
    xyz = collate([ds[i] for i in range(batch)])["xyz"].float()
    model = DP3(config, ds.stats)
    t0 = time.perf_counter()
    model._point_clouds(xyz)
    miss = time.perf_counter() - t0
    hits = []
    for _ in range(5):
        t0 = time.perf_counter()
        model._point_clouds(xyz)
        hits.append(time.perf_counter() - t0)
    hit = sorted(hits)[2]
    print(f"batch {batch}, {len(config.cameras)} cameras, point_stride {config.point_stride}: "
          f"miss {1000 * miss:.0f} ms, hit {1000 * hit:.1f} ms, ratio {miss / hit:.0f}x")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
