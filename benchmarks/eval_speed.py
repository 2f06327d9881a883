"""Seconds per evaluation episode, split into reset, rendering, inference, planning and physics.

Usage:
    python benchmarks/eval_speed.py [--episodes 3] [--tasks ...] [--policy oracle [--preset trajectory]]
    python benchmarks/eval_speed.py --checkpoint RUN [--sampler ddim --sampler-steps 10] [--tasks ...]
    python benchmarks/eval_speed.py --ab [--tasks ...] [--episodes 2]
Runs `maniskill_dda.evaluation.evaluate` on held-out seeds into a temporary result file and
prints one row per task plus the mean (seconds per episode; planning = executor time outside
`env.step`, physics = `env.step`). --json OUT keeps the rows.

--ab instead plays the same episodes three ways in one process and prints s/episode and the
ratio to the first: ManiSkill's defaults (success tested at every step, a full garbage
collection walking the whole heap at every reset), the per-step success test skipped, and that
plus a frozen heap (`maniskill_dda.heap`), which is what `evaluate` does. The outcomes must agree.
"""

from __future__ import annotations

import argparse
import gc
import tempfile
import time
from pathlib import Path

import numpy as np
from maniskill_dda.tasks import TASKS

import maniskill_dda.data.collect as collect
from maniskill_dda.evaluation import evaluate, load_checkpoint_policy, make_policy
from maniskill_dda.heap import freeze_heap
from maniskill_dda.io import write_json_atomic

COLUMNS = ("reset_s", "render_s", "inference_s", "planning_s", "physics_s", "total_s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="*")
    ap.add_argument("--policy", default="oracle")
    ap.add_argument("--preset")
    ap.add_argument("--checkpoint")
    ap.add_argument("--sampler", choices=("ddpm", "ddim"))
    ap.add_argument("--sampler-steps", type=int)
    ap.add_argument("--json")
    ap.add_argument("--ab", action="store_true", help="compare the evaluator's shortcuts with ManiSkill's defaults")
    args = ap.parse_args()
    if args.ab:
        return ab(args.tasks or ["RLB-PlaceCups-v1", "RLB-StackCups-v1", "RLB-OpenDrawer-v1"], args.episodes, args.seed)
    target = args.checkpoint if args.checkpoint else make_policy(args.policy, args.preset)
    # a checkpoint runs on the tasks it was trained on unless told otherwise
    tasks = args.tasks or (list(load_checkpoint_policy(args.checkpoint).stats.tasks) if args.checkpoint
                           else sorted(TASKS))
    with tempfile.TemporaryDirectory() as tmp:
        result = evaluate(target, tasks, args.episodes, args.seed, Path(tmp) / "result.json",
                          sampler=args.sampler, sampler_steps=args.sampler_steps)
    name = result["policy"]["name"] + (f" ({args.checkpoint})" if args.checkpoint else "")
    print(f"policy: {name}; s/episode over {args.episodes} episode(s) per task")
    print(f"{'task':<26} {'success':>8} " + " ".join(f"{c[:-2]:>9}" for c in COLUMNS))
    rows = []
    for task in tasks:
        s = result["summary"]["tasks"][task]
        t = s["timings_mean"]
        rows.append({"task": task, "success_rate": s["success_rate"], **{c: t[c] for c in COLUMNS}})
        print(f"{task:<26} {s['successes']:>4}/{s['episodes']:<3} " + " ".join(f"{t[c]:>9.3f}" for c in COLUMNS))
    mean = {c: float(np.mean([r[c] for r in rows])) for c in COLUMNS}
    print(f"{'mean':<26} {result['summary']['mean_success']:>8.2f} " + " ".join(f"{mean[c]:>9.3f}" for c in COLUMNS))
    if args.json:
        write_json_atomic(args.json, {"policy": result["policy"], "settings": result["settings"], "rows": rows,
                                      "mean": mean, "provenance": result["provenance"]})


def ab(tasks: list[str], episodes: int, seed: int) -> None:
    """Time the oracle on `tasks` with and without the evaluator's two shortcuts (see the module doc)."""
    variants = {"maniskill defaults": ({"success_every_step": True}, False),
                "success when asked": (None, False),
                "+ frozen heap": (None, True)}
    outcomes, seconds = {}, {}
    for name, (env_kwargs, frozen) in variants.items():
        gc.unfreeze()
        collect.freeze_heap = freeze_heap if frozen else (lambda: 0)
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            res = evaluate(make_policy("oracle"), tasks, episodes, seed, Path(tmp) / "r.json", env_kwargs=env_kwargs)
            seconds[name] = (time.perf_counter() - t0) / len(res["episodes"])
        outcomes[name] = [(e["task"], e["seed"], e["success"], len(e["steps"])) for e in res["episodes"]]
    base = next(iter(seconds.values()))
    print(f"oracle on {tasks}, {episodes} episode(s) each")
    for name, sec in seconds.items():
        print(f"{name:<20} {sec:7.2f} s/episode  {base / sec:5.2f}x  same outcomes: "
              f"{outcomes[name] == next(iter(outcomes.values()))}")


if __name__ == "__main__":
    main()
