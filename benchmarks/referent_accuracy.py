"""Referent accuracy of a checkpoint on held-out scenes, same layout per variation (chance in its own column).

    OMP_NUM_THREADS=1 python benchmarks/referent_accuracy.py --checkpoint leaderboard/checkpoints/3dda_cpu_foundation \
        --task RLB-SlideBlock-v1 RLB-PushButtons-v1 RLB-CloseJar-v1 --seeds 8 [--json out.json]

The protocol is :mod:`maniskill_dda.evaluation.referent_protocol`: each held-out seed (from 777 400, a range no
demo uses) is reset once per variation, and the prediction at the first keypose whose expert target depends on
the variation is correct when it is nearest to that variation's target (or, where variations only repaint the
object at the seed's place, one scene is asked under each choice's instruction). `--policy oracle` runs the
scripted expert: 1.0 where the referent moves with the variation, chance where only the instruction changes (it
reads the env, not the instruction).
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
import tyro

from maniskill_dda.evaluation.policies import load_checkpoint_policy, make_policy
from maniskill_dda.evaluation.referent_protocol import referent_trials, summarize_trials
from maniskill_dda.io import write_json_atomic

#: held-out layouts: no demo (seeds from 0) and no leaderboard episode (from 1 000 000) uses these
HELD_OUT_SEED = 777_400


def main(task: tuple[str, ...] = ("RLB-SlideBlock-v1", "RLB-PushButtons-v1", "RLB-CloseJar-v1"),
         checkpoint: Path | None = None, policy: str | None = None, seeds: int = 8, first_seed: int = HELD_OUT_SEED,
         max_variations: int = 8, sampler: str | None = "ddim", sampler_steps: int | None = 10,
         json_out: Path | None = None) -> None:
    """Print accuracy, chance and median error per task.

    Args:
        task: the tasks to measure.
        checkpoint: a run or checkpoint folder written by `mdda train` (give it or --policy).
        policy: a registered policy that needs no weights, e.g. oracle.
        seeds: held-out seeds per task.
        first_seed: the first held-out seed.
        max_variations: variations reset per seed where the referent moves with the variation.
        sampler: diffusion sampler for a checkpoint that has one (ddim or ddpm).
        sampler_steps: DDIM steps.
        json_out: also write every trial and the summary to this JSON file.
    """
    if (checkpoint is None) == (policy is None):
        raise SystemExit("error: give exactly one of --checkpoint and --policy")
    torch.set_num_threads(1)
    model = load_checkpoint_policy(checkpoint) if checkpoint is not None else make_policy(policy)
    if checkpoint is not None and hasattr(model, "set_sampler"):
        model.set_sampler(sampler, sampler_steps)
    seed_list = list(range(first_seed, first_seed + seeds))
    print(f"{'task':<24} {'trials':>6} {'accuracy':>8} {'chance':>6} {'median cm':>9} {'s':>5}")
    out = {"checkpoint": str(checkpoint) if checkpoint else None, "policy": policy, "seeds": seed_list, "tasks": {}}
    for t in task:
        start = time.perf_counter()
        rows = referent_trials(model, t, seed_list, max_variations)
        s = summarize_trials(rows)
        out["tasks"][t] = {"summary": s, "trials": rows}
        acc = "-" if s["accuracy"] is None else f"{s['accuracy']:.2f}"
        chance = "-" if s["chance"] is None else f"{s['chance']:.2f}"
        err = "-" if s["median_error"] is None else f"{100 * s['median_error']:.1f}"
        print(f"{t:<24} {s['n']:>6} {acc:>8} {chance:>6} {err:>9} {time.perf_counter() - start:>5.0f}", flush=True)
    if json_out is not None:
        write_json_atomic(json_out, out)


if __name__ == "__main__":
    tyro.cli(main)
