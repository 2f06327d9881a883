"""Seconds per demo and peak memory of `mdda collect`, per task, with 4 cameras at 128x128.

Each task runs in its own process so its peak RSS is its own. Usage:
    python benchmarks/collect_speed.py [--episodes 5] [--tasks RLB-OpenDrawer-v1 ...]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
import time
from typing import Annotated

import tyro


def worker(task: str, episodes: int, image_size: int) -> None:
    """Collect `episodes` demos of `task` into a temporary folder and print its JSON row (one process per task)."""
    from maniskill_dda.data.collect import CollectRequest, collect_task

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        s = collect_task(CollectRequest(task=task, episodes=episodes, seed=0, image_size=image_size), out,
                         progress=False)
        wall = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps({"task": task, "succeeded": s["succeeded"], "attempted": s["attempted"],
                      "seconds_per_demo": s["seconds_per_demo"], "wall_s": wall, "peak_rss_mb": peak_mb}))


def main(
    episodes: int = 5,
    image_size: int = 128,
    tasks: tuple[str, ...] = (),
    worker_task: Annotated[str | None, tyro.conf.arg(name="worker")] = None,
) -> None:
    """Collect --episodes demos of each task, one subprocess per task, and print the table.

    Args:
        episodes: successful demos per task (seeds from 0).
        image_size: square image side in pixels.
        tasks: the tasks to collect; none given: every single-instruction task.
        worker_task: internal: collect this one task in this process and print its JSON row.
    """
    if worker_task:
        worker(worker_task, episodes, image_size)
        return
    import maniskill_dda.tasks as registry

    rows = []
    for task in tasks or sorted(registry.TASKS):
        proc = subprocess.run([sys.executable, __file__, "--worker", task, "--episodes", str(episodes),
                               "--image-size", str(image_size)], capture_output=True, text=True)
        line = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
        if proc.returncode != 0 or not line:
            print(f"{task}: failed\n{proc.stderr[-1500:]}", file=sys.stderr)
            continue
        rows.append(json.loads(line[-1]))
    print(f"4 cameras at {image_size}x{image_size}, {episodes} demos per task "
          "(seconds per demo include rendering at every keypose; the first demo pays the renderer warm-up)")
    print(f"{'task':<26} {'ok/tried':>9} {'s/demo':>8} {'wall s':>8} {'peak RSS MB':>12}")
    for r in rows:
        print(f"{r['task']:<26} {r['succeeded']:>4}/{r['attempted']:<4} {r['seconds_per_demo']:>8.2f} "
              f"{r['wall_s']:>8.1f} {r['peak_rss_mb']:>12.0f}")
    if rows:
        print(f"{'total':<26} {'':>9} {sum(r['wall_s'] for r in rows) / sum(r['succeeded'] for r in rows):>8.2f} "
              f"{sum(r['wall_s'] for r in rows):>8.1f}")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
