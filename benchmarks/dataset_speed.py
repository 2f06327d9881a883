"""Training-set speed: build (samples/s) and read (samples/s), plus keypose discovery vs the experts.

    .venv/bin/python benchmarks/dataset_speed.py --demos demos/              # existing `mdda collect` output
    .venv/bin/python benchmarks/dataset_speed.py --tasks RLB-OpenDrawer-v1 --episodes 3 --image-size 128 \
        --cameras front left_shoulder right_shoulder wrist                     # collect first (not timed)

Prints figures; not a test.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import h5py
import torch
import tyro
from torch.utils.data import DataLoader

from maniskill_dda.data.keypose_dataset import KeyposeDataset, collate
from maniskill_dda.data.keyposes import KeyposeMatch, KeyposeParams, discover_keyposes_h5, match_keyposes
from maniskill_dda.data.training_set import build_training_set, find_demo_folders


def keypose_agreement(folders: list[Path], params: KeyposeParams, tolerance: int = 3) -> dict[str, KeyposeMatch]:
    """Per task, how the keyposes `params` discover in each demo match the expert's `keypose_steps`."""
    per_task: dict[str, KeyposeMatch] = {}
    for folder in folders:
        ann = json.loads((folder / "annotations.json").read_text())
        with h5py.File(folder / "trajectory.h5", "r") as f:
            for ep in ann["episodes"]:
                found = discover_keyposes_h5(f[f"traj_{ep['episode_id']}"], params)
                m = match_keyposes(found, ep["keypose_steps"], tolerance)
                per_task[ann["task"]] = per_task.get(ann["task"], KeyposeMatch(0, 0, 0)) + m
    return per_task


def read_speed(path: Path, reads: int, **kwargs) -> float:
    """Training samples read per second from the file at `path` in this process (KeyposeDataset `kwargs`)."""
    ds = KeyposeDataset(path, "train", **kwargs)
    ds[0]  # open the file
    t0 = time.perf_counter()
    for i in range(reads):
        ds[i % len(ds)]
    return reads / (time.perf_counter() - t0)


def main(
    demos: tuple[Path, ...] = (),
    tasks: tuple[str, ...] = ("RLB-OpenDrawer-v1", "RLB-CloseJar-v1"),
    episodes: int = 2,
    image_size: int = 64,
    cameras: tuple[str, ...] = ("front", "wrist"),
    reads: int = 200,
    workers: int = 2,
) -> None:
    """Compare keypose discovery with the experts, build a training set of the demos and time reading it.

    Args:
        demos: demo folders (`mdda collect` output); none given: collect --tasks first (not timed).
        tasks: tasks to collect when no --demos.
        episodes: demos per task to collect when no --demos.
        image_size: square image side of the collected demos, pixels.
        cameras: cameras of the collected demos.
        reads: samples read per read timing.
        workers: DataLoader worker processes of the last timing; 0 skips it.
    """
    # DataLoader workers run with one torch thread each; measure the single process the same way
    # (on a busy machine extra intra-op threads make the small per-sample tensor ops several times slower).
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demo_dirs = list(demos)
        if not demo_dirs:
            from maniskill_dda.data.collect import CollectRequest, collect_task

            demo_dirs = [tmp / "demos"]
            for task in tasks:
                collect_task(CollectRequest(task=task, episodes=episodes, cameras=tuple(cameras),
                                            image_size=image_size), demo_dirs[0], progress=False)
        folders = find_demo_folders(demo_dirs)
        for name, params in (("command", KeyposeParams()), ("measured", KeyposeParams(velocity="measured"))):
            per_task = keypose_agreement(folders, params)
            total = sum(per_task.values(), KeyposeMatch(0, 0, 0))
            print(f"keypose discovery ({name} velocities) vs expert keypose_steps, +-3 steps: "
                  f"precision {total.precision:.3f} recall {total.recall:.3f} over {total.expected} keyposes")
            for task, m in sorted(per_task.items()):
                print(f"  {task:<26} precision {m.precision:.3f} recall {m.recall:.3f} ({m.expected})")

        out = tmp / "train.h5"
        s = build_training_set(demo_dirs, out, val_fraction=0.1)
        st = s["stats"]
        size_mb = out.stat().st_size / 2**20
        print(f"build: {s['num_samples']} samples ({len(st['cameras'])} cameras at {st['image_size']}px) in "
              f"{s['seconds']:.2f} s = {s['samples_per_s']:.1f} samples/s; file {size_mb:.1f} MiB "
              f"({size_mb * 1024 / s['num_samples']:.0f} KiB/sample)")
        for label, kw in (("keypose", {}), ("trajectory", {"traj_mode": True}), ("augmented", {"augment": True})):
            print(f"read ({label}, 1 process): {read_speed(out, reads, **kw):.0f} samples/s")
        if workers:
            loader = DataLoader(KeyposeDataset(out, "train", augment=True), batch_size=8, shuffle=True,
                                num_workers=workers, collate_fn=collate, persistent_workers=True)
            n = 0
            for batch in loader:  # warm-up epoch (worker start)
                n += len(batch["instruction"])
            t0, n = time.perf_counter(), 0
            while n < reads:
                for batch in loader:
                    n += len(batch["instruction"])
            print(f"read (augmented, DataLoader {workers} workers, batch 8): "
                  f"{n / (time.perf_counter() - t0):.0f} samples/s")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
