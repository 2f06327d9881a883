"""Reset coverage: on how many seeds each task's reset raises, and how long a reset takes.

    .venv/bin/python benchmarks/reset_coverage.py [--demo-seeds 400] [--eval-seeds 100] [TASK ...]
    .venv/bin/python benchmarks/reset_coverage.py --calvin [--pinned] [--demo-seeds 400] [--eval-seeds 100]

Resets every single-instruction task (or the named ones) on the first demo seeds (0, 1, ...) and
on the first evaluation seeds (1 000 000, ...), with no cameras. `--calvin` resets the CALVIN play
desk instead, in each environment A-D, with the subtask the reset draws (as play collection and
the chained evaluation reset) and, with `--pinned`, also pinned to each subtask
(`options={"subtask": name}`, as the expert sweep and set-ups do; 34x the resets). A reset that raises (a layout
that could not be drawn, say) loses that seed for collection and costs an evaluation episode, so
every count here should be 0. Prints, per task, the failing seeds and the milliseconds per
reset. Prints figures; not a test.
"""

from __future__ import annotations

import time
from typing import Annotated

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import tyro
from maniskill_dda.tasks import TASKS

from maniskill_dda.seeds import EVAL_SEED_START


def _coverage(label: str, env: gym.Env, seeds: list[int], options: dict | None = None) -> None:
    failed = []
    t0 = time.perf_counter()
    for seed in seeds:
        try:
            env.reset(seed=seed, options=options)
        except Exception as e:  # counted: the figure is how often this happens
            failed.append((seed, f"{type(e).__name__}: {e}"))
    ms = 1000 * (time.perf_counter() - t0) / len(seeds)
    first = ", ".join(f"{s} ({why[:60]})" for s, why in failed[:3])
    print(f"| {label} | {len(failed)} | {ms:.1f} | {first} |", flush=True)


def _calvin(seeds: list[int], pinned: bool) -> None:
    from maniskill_dda.tasks.calvin.constants import VARIANTS
    from maniskill_dda.tasks.calvin.subtasks import SUBTASK_NAMES

    for variant in sorted(VARIANTS):
        env = gym.make("CALVIN-PlayTable-v1", env_variant=variant, obs_mode="state_dict", render_every_step=False)
        _coverage(f"{variant}, drawn subtask", env, seeds)
        for name in SUBTASK_NAMES if pinned else ():
            _coverage(f"{variant}, {name}", env, seeds, {"subtask": name})
        env.close()


def main(
    tasks: Annotated[tuple[str, ...], tyro.conf.Positional, tyro.conf.arg(metavar="[TASK ...]")] = (),
    demo_seeds: int = 400,
    eval_seeds: int = 100,
    calvin: bool = False,
    pinned: bool = False,
) -> None:
    """Reset each task on the first demo and evaluation seeds and print the failing resets and ms per reset.

    Args:
        tasks: task ids; none given: every single-instruction task.
        demo_seeds: demo seeds to reset, 0, 1, ...
        eval_seeds: evaluation seeds to reset, 1 000 000, 1 000 001, ...
        calvin: the CALVIN play desk's environments and subtasks instead of the tasks.
        pinned: with --calvin: also each subtask pinned.
    """
    seeds = [*range(demo_seeds), *range(EVAL_SEED_START, EVAL_SEED_START + eval_seeds)]
    print(f"| task | failed resets of {len(seeds)} | ms per reset | first failing seeds |")
    print("| --- | ---: | ---: | --- |")
    if calvin:
        _calvin(seeds, pinned)
        return
    for task in tasks or sorted(TASKS):
        env = gym.make(task, obs_mode="state_dict", render_every_step=False)
        _coverage(task, env, seeds)
        env.close()


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
