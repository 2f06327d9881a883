"""Scripted-expert success rate, seconds per demo (no rendering) and keypose counts per task.

Usage: python benchmarks/expert_success.py [--seeds 50] [--tasks ...] [--json OUT.json]
Seeds 0..N-1 (the demo range). Prints one row per task.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated

import gymnasium as gym
import maniskill_dda.tasks as registry
import numpy as np
import tyro

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.expert import run_expert
from maniskill_dda.heap import freeze_heap
from maniskill_dda.io import write_json_atomic


def measure(task: str, seeds: int) -> dict:
    """Run the expert of `task` on seeds 0..seeds-1 (no rendering); returns its row (success, s/demo, keyposes)."""
    freeze_heap()  # see maniskill_dda.heap: cheaper resets
    env = gym.make(task, obs_mode="rgb+depth+segmentation", render_every_step=False,
                   success_every_step=False, reward_mode="none", cameras=("front",))
    executor = KeyposeExecutor(env)
    ok, secs, nkp, failures = 0, [], [], []
    for seed in range(seeds):
        env.reset(seed=seed)
        t0 = time.perf_counter()
        run = run_expert(env, executor)
        secs.append(time.perf_counter() - t0)
        if run.success:
            ok += 1
            nkp.append(len(run.keyposes))
        else:
            failures.append({"seed": seed, "reason": run.failure})
    env.close()
    return {"task": task, "seeds": seeds, "succeeded": ok, "success_rate": ok / seeds,
            "seconds_per_demo": float(np.mean(secs)), "keyposes_mean": float(np.mean(nkp)) if nkp else None,
            "keyposes_min": min(nkp) if nkp else None, "keyposes_max": max(nkp) if nkp else None,
            "failures": failures}


def main(
    seeds: int = 50,
    tasks: tuple[str, ...] = (),
    json_out: Annotated[Path | None, tyro.conf.arg(name="json")] = None,
) -> None:
    """Measure each task's expert on seeds 0..N-1 and print one row per task.

    Args:
        seeds: episodes per task, seeds 0..N-1.
        tasks: the tasks to measure; none given: every single-instruction task.
        json_out: also write the rows (with each failure's seed and reason) to this JSON.
    """
    rows = []
    print(f"{'task':<26} {'success':>9} {'s/demo':>7} {'keyposes (mean, range)':>24}")
    for task in tasks or sorted(registry.TASKS):
        r = measure(task, seeds)
        rows.append(r)
        print(f"{task:<26} {r['succeeded']:>4}/{r['seeds']:<4} {r['seconds_per_demo']:>7.2f} "
              f"{r['keyposes_mean']:>12.1f} ({r['keyposes_min']}-{r['keyposes_max']})", flush=True)
    if json_out:
        write_json_atomic(json_out, rows)


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
