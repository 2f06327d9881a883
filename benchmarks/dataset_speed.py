"""Training-set speed: build (samples/s) and read (samples/s), plus keypose discovery vs the experts.

    .venv/bin/python benchmarks/dataset_speed.py --demos demos/              # existing `mdda collect` output
    .venv/bin/python benchmarks/dataset_speed.py --tasks RLB-OpenDrawer-v1 --episodes 3 --image-size 128 \
        --cameras front left_shoulder right_shoulder wrist                     # collect first (not timed)

Prints figures; not a test.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import h5py
import torch
from torch.utils.data import DataLoader

from maniskill_dda.data.keypose_dataset import KeyposeDataset, collate
from maniskill_dda.data.keyposes import KeyposeMatch, KeyposeParams, discover_keyposes_h5, match_keyposes
from maniskill_dda.data.training_set import build_training_set, find_demo_folders


def keypose_agreement(folders: list[Path], params: KeyposeParams, tolerance: int = 3) -> dict[str, KeyposeMatch]:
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
    ds = KeyposeDataset(path, "train", **kwargs)
    ds[0]  # open the file
    t0 = time.perf_counter()
    for i in range(reads):
        ds[i % len(ds)]
    return reads / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", type=Path, nargs="*", default=None, help="demo folders (else collect --tasks)")
    ap.add_argument("--tasks", nargs="*", default=["RLB-OpenDrawer-v1", "RLB-CloseJar-v1"])
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--cameras", nargs="*", default=["front", "wrist"])
    ap.add_argument("--reads", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    # DataLoader workers run with one torch thread each; measure the single process the same way
    # (on a busy machine extra intra-op threads make the small per-sample tensor ops several times slower).
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        demo_dirs = args.demos
        if not demo_dirs:
            from maniskill_dda.data.collect import CollectRequest, collect_task

            demo_dirs = [tmp / "demos"]
            for task in args.tasks:
                collect_task(CollectRequest(task=task, episodes=args.episodes, cameras=tuple(args.cameras),
                                            image_size=args.image_size), demo_dirs[0], progress=False)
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
            print(f"read ({label}, 1 process): {read_speed(out, args.reads, **kw):.0f} samples/s")
        if args.workers:
            loader = DataLoader(KeyposeDataset(out, "train", augment=True), batch_size=8, shuffle=True,
                                num_workers=args.workers, collate_fn=collate, persistent_workers=True)
            n = 0
            for batch in loader:  # warm-up epoch (worker start)
                n += len(batch["instruction"])
            t0, n = time.perf_counter(), 0
            while n < args.reads:
                for batch in loader:
                    n += len(batch["instruction"])
            print(f"read (augmented, DataLoader {args.workers} workers, batch 8): "
                  f"{n / (time.perf_counter() - t0):.0f} samples/s")


if __name__ == "__main__":
    main()
