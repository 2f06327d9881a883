"""Seconds per CALVIN play sequence, and what the state snapshot costs in it.

A chain tracks its subtasks at every control step, and each tracking step takes a
`PlayTableEnv.snapshot()`, so the snapshot's cost is paid at every control step of collection
and of chained evaluation. Prints ms per snapshot, then for a short collection the
seconds per sequence, snapshots per sequence and the share of the time spent in them. Usage:
    python benchmarks/calvin_play_speed.py [--variant B] [--sequences 2] [--snapshots 300]
"""

from __future__ import annotations

import json
import tempfile
import time
from typing import Literal

import tyro


def main(variant: Literal["A", "B", "C", "D"] = "B", sequences: int = 2, snapshots: int = 300, seed: int = 5) -> None:
    """Time --snapshots state snapshots, then a collection of --sequences play sequences, and print one JSON line.

    Args:
        variant: the CALVIN environment.
        sequences: successful play sequences to collect (timed, snapshots counted).
        snapshots: snapshots to time after 20 warm-up ones.
        seed: the reset seed of the snapshot timing and the first sequence seed of the collection.
    """

    import gymnasium as gym
    import maniskill_dda.tasks  # noqa: F401  (registers the task)
    from maniskill_dda.tasks.calvin.play_table import PlayTableEnv

    from maniskill_dda.data.collect_play import collect_play

    env = gym.make("CALVIN-PlayTable-v1", env_variant=variant, obs_mode="state_dict",
                   render_every_step=False, success_every_step=False, reward_mode="none")
    env.reset(seed=seed)
    base = env.unwrapped
    for _ in range(20):  # warm-up
        base.snapshot()
    t0 = time.perf_counter()
    for _ in range(snapshots):
        base.snapshot()
    ms_per_snapshot = 1000 * (time.perf_counter() - t0) / snapshots
    env.close()

    spent = {"calls": 0, "seconds": 0.0}
    original = PlayTableEnv.snapshot

    def timed(self):
        t = time.perf_counter()
        try:
            return original(self)
        finally:
            spent["calls"] += 1
            spent["seconds"] += time.perf_counter() - t

    PlayTableEnv.snapshot = timed
    try:
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            summary = collect_play(out, variant, sequences, seed=seed)
            wall = time.perf_counter() - t0
    finally:
        PlayTableEnv.snapshot = original
    n = summary["succeeded"]
    print(json.dumps({"variant": variant, "ms_per_snapshot": round(ms_per_snapshot, 2),
                      "sequences": n, "attempted": summary["attempted"],
                      "seconds_per_sequence": round(summary["seconds_per_sequence"], 2),
                      "snapshots_per_sequence": round(spent["calls"] / max(n, 1)),
                      "snapshot_share": round(spent["seconds"] / wall, 3), "wall_s": round(wall, 1)}))


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
