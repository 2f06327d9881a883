"""Seconds per evaluation episode, split into reset, rendering, inference, planning and physics.

Usage:
    python benchmarks/eval_speed.py [--episodes 3] [--tasks ...] [--policy oracle [--preset trajectory]]
    python benchmarks/eval_speed.py --checkpoint RUN [--sampler ddim --sampler-steps 10] [--tasks ...]
    python benchmarks/eval_speed.py --ab [--tasks ...] [--episodes 2]
Runs `maniskill_dda.evaluation.evaluate` on held-out seeds into a temporary result file and
prints one row per task plus the mean (seconds per episode; planning = executor time outside
`env.step`, physics = `env.step`), then milliseconds per prediction of inference (`act` on the
rendered observation: the observation path, the text encoder and the sampler) and of rendering,
from the real observations of those episodes. The first render of a process warms up the
renderer (about 13 s on a 2-core CPU machine, once per process, not per task); it is printed apart
and left out of the per-prediction render figure. --json OUT keeps the rows.

--ab instead plays the same episodes three ways in one process and prints s/episode and the
ratio to the first: ManiSkill's defaults (success tested at every step, a full garbage
collection walking the whole heap at every reset), the per-step success test skipped, and that
plus a frozen heap (`maniskill_dda.heap`), which is what `evaluate` does. The outcomes must agree.
"""

from __future__ import annotations

import gc
import tempfile
import time
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import tyro
from maniskill_dda.tasks import TASKS

import maniskill_dda.data.collect as collect
from maniskill_dda.evaluation import evaluate, load_checkpoint_policy, make_policy
from maniskill_dda.heap import freeze_heap
from maniskill_dda.io import write_json_atomic

COLUMNS = ("reset_s", "render_s", "inference_s", "planning_s", "physics_s", "total_s")


def main(
    episodes: int = 3,
    seed: int = 0,
    tasks: tuple[str, ...] = (),
    policy: str = "oracle",
    preset: str | None = None,
    checkpoint: Path | None = None,
    sampler: Literal["ddpm", "ddim"] | None = None,
    sampler_steps: int | None = None,
    json_out: Annotated[Path | None, tyro.conf.arg(name="json")] = None,
    ab_mode: Annotated[bool, tyro.conf.arg(name="ab")] = False,
) -> None:
    """Evaluate --policy (or --checkpoint) on held-out seeds and print its time per episode, split by phase.

    Args:
        episodes: episodes per task.
        seed: episode seeds are the evaluation's held-out seeds from this offset (as `mdda eval --seed`).
        tasks: tasks to evaluate; none given: a checkpoint's own tasks, else every single-instruction task
            (with --ab: RLB-PlaceCups-v1, RLB-StackCups-v1, RLB-OpenDrawer-v1).
        policy: a registered policy to evaluate (see `mdda eval --help`); not with --checkpoint.
        preset: the --policy's preset.
        checkpoint: a run folder to evaluate instead of --policy.
        sampler: the diffusion sampler of the policy or checkpoint, if not its own.
        sampler_steps: denoising steps of the sampler, if not the policy's own.
        json_out: also write the rows, the mean and the settings to this JSON.
        ab_mode: compare the evaluator's shortcuts with ManiSkill's defaults instead (oracle only; see above).
    """
    if ab_mode:
        return ab(list(tasks) or ["RLB-PlaceCups-v1", "RLB-StackCups-v1", "RLB-OpenDrawer-v1"], episodes, seed)
    target = checkpoint if checkpoint else make_policy(policy, preset)
    # a checkpoint runs on the tasks it was trained on unless told otherwise
    tasks = list(tasks) or (list(load_checkpoint_policy(checkpoint).stats.tasks) if checkpoint else sorted(TASKS))
    with tempfile.TemporaryDirectory() as tmp:
        result = evaluate(target, tasks, episodes, seed, Path(tmp) / "result.json",
                          sampler=sampler, sampler_steps=sampler_steps)
    name = result["policy"]["name"] + (f" ({checkpoint})" if checkpoint else "")
    print(f"policy: {name}; s/episode over {episodes} episode(s) per task")
    print(f"{'task':<26} {'success':>8} " + " ".join(f"{c[:-2]:>9}" for c in COLUMNS))
    rows = []
    for task in tasks:
        s = result["summary"]["tasks"][task]
        t = s["timings_mean"]
        rows.append({"task": task, "success_rate": s["success_rate"], **{c: t[c] for c in COLUMNS}})
        print(f"{task:<26} {s['successes']:>4}/{s['episodes']:<3} " + " ".join(f"{t[c]:>9.3f}" for c in COLUMNS))
    mean = {c: float(np.mean([r[c] for r in rows])) for c in COLUMNS}
    print(f"{'mean':<26} {result['summary']['mean_success']:>8.2f} " + " ".join(f"{mean[c]:>9.3f}" for c in COLUMNS))
    per_prediction = per_prediction_ms(result["episodes"])
    print(f"per prediction ({per_prediction['predictions']} predictions): inference "
          f"{per_prediction['inference_ms']:.1f} ms, render {per_prediction['render_ms']:.1f} ms "
          f"(first episode's rendering, with the renderer's warm-up: {per_prediction['first_render_s']:.1f} s)")
    if json_out:
        write_json_atomic(json_out, {"policy": result["policy"], "settings": result["settings"], "rows": rows,
                                      "mean": mean, "per_prediction": per_prediction,
                                      "provenance": result["provenance"]})


def per_prediction_ms(episodes: list[dict]) -> dict:
    """Inference and render milliseconds per prediction over `episodes` (result records, in run order), the
    first episode's render seconds (which hold the renderer's one-time warm-up) left out of the render figure."""
    n = sum(e["num_predictions"] for e in episodes)
    later = episodes[1:]
    n_later = sum(e["num_predictions"] for e in later)
    return {"predictions": n,
            "inference_ms": 1000 * sum(e["timings"]["inference_s"] for e in episodes) / max(n, 1),
            "render_ms": 1000 * sum(e["timings"]["render_s"] for e in later) / max(n_later, 1),
            "first_render_s": episodes[0]["timings"]["render_s"] if episodes else 0.0}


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
    tyro.cli(main, description=__doc__)
