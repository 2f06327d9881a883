"""Seconds per demo and peak memory of `mdda collect`, per task, with 4 cameras at 128x128.

Each task runs in its own process so its peak RSS is its own. Usage:
    python benchmarks/collect_speed.py [--episodes 5] [--tasks RLB-OpenDrawer-v1 ...]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time


def worker(task: str, episodes: int, image_size: int) -> None:
    from maniskill_dda.data.collect import CollectRequest, collect_task

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        s = collect_task(CollectRequest(task=task, episodes=episodes, seed=0, image_size=image_size), out,
                         progress=False)
        wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"task": task, "succeeded": s["succeeded"], "attempted": s["attempted"],
                      "seconds_per_demo": s["seconds_per_demo"], "wall_s": wall, "peak_rss_mb": peak_mb}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--tasks", nargs="*")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args.worker, args.episodes, args.image_size)
        return
    import maniskill_dda.tasks as tasks

    rows = []
    for task in args.tasks or sorted(tasks.TASKS):
        proc = subprocess.run([sys.executable, __file__, "--worker", task, "--episodes", str(args.episodes),
                               "--image-size", str(args.image_size)], capture_output=True, text=True)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not line:
            print(f"{task}: failed\n{proc.stderr[-1500:]}", file=sys.stderr)
            continue
        rows.append(json.loads(line[-1]))
    print(f"4 cameras at {args.image_size}x{args.image_size}, {args.episodes} demos per task "
          "(seconds per demo include rendering at every keypose; the first demo pays the renderer warm-up)")
    print(f"{'task':<26} {'ok/tried':>9} {'s/demo':>8} {'wall s':>8} {'peak RSS MB':>12}")
    for r in rows:
        print(f"{r['task']:<26} {r['succeeded']:>4}/{r['attempted']:<4} {r['seconds_per_demo']:>8.2f} "
              f"{r['wall_s']:>8.1f} {r['peak_rss_mb']:>12.0f}")
    if rows:
        print(f"{'total':<26} {'':>9} {sum(r['wall_s'] for r in rows) / sum(r['succeeded'] for r in rows):>8.2f} "
              f"{sum(r['wall_s'] for r in rows):>8.1f}")


if __name__ == "__main__":
    main()
