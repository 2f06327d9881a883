"""The precision budget: how a task's scripted expert degrades when its keypose positions are noisy.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/precision_budget.py [--suite peract18 | --tasks T ...] \
        [--sigmas 0 0.005 0.01 0.02 0.04] [--episodes 20] [--seed 0] [--noise-seed 0] [--first-only] \
        [--markdown] [--json OUT.json]

Each task's expert runs as a policy (the oracle, `maniskill_dda/policies/oracle.py`) through the
evaluation's own closed loop (`maniskill_dda.evaluation.TaskRunner.run_episode`: a reconfiguring
reset per episode, up to `max_keyposes` predictions, success checked after each one), but every
keypose it sends has zero-mean Gaussian noise of standard deviation sigma metres added to each
axis of its position (orientation and gripper untouched); with `--first-only`, only the first
keypose of an episode is perturbed. A learned keypose policy whose position error is about sigma
can at best reach the row of that sigma, so the table is the precision each task demands.

Episodes use held-out evaluation seeds `EVAL_SEED_START + seed + i` (`maniskill_dda/seeds.py`),
the same for every task and sigma. The noise of keypose k of the episode with seed s is
`sigma * z[k]`, where z is drawn from `numpy.random.default_rng([noise_seed, s])`: the same
directions at every sigma (only the scale changes), independent of the order of runs, so the
same arguments give the same table.

Output: one line per (task, sigma) cell while running, then the table (rows sigma, columns tasks
and their mean; success rate in percent), as markdown with `--markdown`. `--json` writes the
settings, the seeds, the table and every episode's outcome atomically.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import numpy as np
import tyro
from maniskill_dda.tasks import get_suite, get_task

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.evaluation import TaskRunner
from maniskill_dda.io import write_json_atomic
from maniskill_dda.observation import PosedObservation
from maniskill_dda.policies.oracle import OracleConfig, OraclePolicy
from maniskill_dda.seeds import EVAL_SEED_START

DEFAULT_SIGMAS: tuple[float, ...] = (0.0, 0.005, 0.01, 0.02, 0.04)
DEFAULT_EPISODES = 20


class NoisyOracle(OraclePolicy):
    """The scripted expert as a policy, with N(0, sigma^2) metres added to each axis of its keyposes' positions.

    Call `start_episode(seed)` before each episode: the noise of keypose k is `sigma * z[k]`, with z drawn
    from `default_rng([noise_seed, seed])`, so one episode sees the same directions at every sigma.
    """

    def __init__(self, sigma: float, first_only: bool = False, noise_seed: int = 0) -> None:
        super().__init__(OracleConfig())
        check_sigmas([sigma])
        self.sigma, self.first_only, self.noise_seed = float(sigma), bool(first_only), int(noise_seed)
        self._episode_seed = 0
        self._rng = np.random.default_rng([self.noise_seed, 0])
        self._sent = 0

    def start_episode(self, seed: int) -> None:
        """Draw the coming episode's noise from `default_rng([noise_seed, seed])`."""
        self._episode_seed = int(seed)
        self.reset()

    def reset(self) -> None:
        """Forget the expert's plan and restart this episode's noise stream."""
        super().reset()
        self._rng = np.random.default_rng([self.noise_seed, self._episode_seed])
        self._sent = 0

    def act(self, obs: PosedObservation) -> Keypose | Trajectory | None:
        """The expert's next keypose, its position perturbed (every keypose, or the first only)."""
        keypose = super().act(obs)
        if keypose is None:
            return None
        z = self._rng.standard_normal(3)  # drawn for every keypose, so keypose k's noise is z[k] either way
        k, self._sent = self._sent, self._sent + 1
        if self.sigma == 0.0 or (self.first_only and k > 0):
            return keypose
        return Keypose(keypose.position + self.sigma * z, keypose.quat, keypose.gripper_open)


def check_sigmas(sigmas: Sequence[float]) -> list[float]:
    """The sigmas as floats, or a ValueError naming the first that is negative or not finite."""
    out = []
    for s in sigmas:
        if not (math.isfinite(s) and s >= 0):
            raise ValueError(f"sigma must be a finite standard deviation >= 0 in metres, got {s}; "
                             "give --sigmas as non-negative metres, e.g. --sigmas 0 0.005 0.01")
        out.append(float(s))
    if not out:
        raise ValueError("give at least one sigma (--sigmas 0 0.005 ...)")
    return out


def resolve_tasks(suite: str | None, tasks: Sequence[str] | None) -> list[str]:
    """The tasks to measure: `tasks`, else the suite's; a ValueError names an unknown task or suite, or a
    task whose episodes are not single instructions (the expert of a CALVIN chain is not a keypose oracle)."""
    names = list(tasks) if tasks else list(get_suite(suite or "foundation5").tasks)
    for name in names:
        cls = get_task(name)  # ValueError naming the unknown task and listing the known ones
        if cls.episode_kind != "single_instruction":
            raise ValueError(f"task '{name}' runs {cls.episode_kind} episodes; the precision budget measures "
                             "single-instruction (RLBench-mirror) tasks only, e.g. --suite peract18")
    return list(dict.fromkeys(names))


def episode_seeds(episodes: int, seed: int = 0) -> list[int]:
    """The held-out evaluation seeds `EVAL_SEED_START + seed + i`, i < episodes (as `mdda evaluate --seed`)."""
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0 (episode seeds are {EVAL_SEED_START} + seed + i), got {seed}")
    return [EVAL_SEED_START + seed + i for i in range(episodes)]


def _episode_summary(rec: dict) -> dict:
    failure = rec["error"] or (rec["failures"][-1]["reason"] if rec["failures"] else None)
    return {"seed": rec["seed"], "success": bool(rec["success"]), "ended_by": rec["ended_by"],
            "num_predictions": rec["num_predictions"], "failure": failure}


def measure_task(task: str, sigmas: Sequence[float], seeds: Sequence[int], first_only: bool = False,
                 noise_seed: int = 0, log=None) -> dict[float, list[dict]]:
    """Run the noisy expert of `task` on `seeds` at every sigma; returns {sigma: [episode summary, ...]}.

    One env serves all cells of the task; each episode's reconfiguring reset makes its outcome depend on
    its seed, sigma and noise seed only. `log(line)`, if given, gets one line per finished cell."""
    policy = NoisyOracle(0.0, first_only, noise_seed)
    runner = TaskRunner(task, policy, depth_noise=0.0, video_dir=None, reconfigure=True)
    out: dict[float, list[dict]] = {}
    try:
        for sigma in sigmas:
            policy.sigma = float(sigma)
            t0 = time.perf_counter()
            cell = []
            for i, s in enumerate(seeds):
                policy.start_episode(s)
                cell.append(_episode_summary(runner.run_episode(i, s)))
            out[float(sigma)] = cell
            if log is not None:
                ok = sum(e["success"] for e in cell)
                log(f"{task:<32} sigma={sigma:<6g} {ok:>3}/{len(cell):<3} "
                    f"({(time.perf_counter() - t0) / len(cell):.1f} s/episode)")
    finally:
        runner.close()
    return out


def precision_budget(tasks: Sequence[str], sigmas: Sequence[float] = DEFAULT_SIGMAS,
                     episodes: int = DEFAULT_EPISODES, seed: int = 0, noise_seed: int = 0,
                     first_only: bool = False, log=None) -> dict[str, Any]:
    """Measure the success rate of each task's noisy expert at each sigma; returns the result record
    (settings with the seeds, `table[sigma][task]` success rates, `mean[sigma]`, episodes per cell)."""
    tasks = resolve_tasks(None, tasks)
    sigmas = check_sigmas(sigmas)
    seeds = episode_seeds(episodes, seed)
    t0 = time.perf_counter()
    cells = {task: measure_task(task, sigmas, seeds, first_only, noise_seed, log) for task in tasks}
    table = {str(s): {t: float(np.mean([e["success"] for e in cells[t][s]])) for t in tasks} for s in sigmas}
    return {
        "kind": "precision_budget",
        "settings": {"tasks": tasks, "sigmas": sigmas, "episodes": episodes, "seed": seed,
                     "seed_start": seeds[0], "seeds": seeds, "noise_seed": noise_seed,
                     "noise_on": "first keypose" if first_only else "every keypose"},
        "table": table,
        "mean": {s: float(np.mean(list(row.values()))) for s, row in table.items()},
        "episodes": {t: {str(s): cells[t][s] for s in sigmas} for t in tasks},
        "seconds": round(time.perf_counter() - t0, 1),
    }


def _short(task: str) -> str:
    return task.removeprefix("RLB-").removesuffix("-v1")


def format_table(result: dict[str, Any], markdown: bool = True) -> str:
    """The result as a table: rows sigma (cm), columns tasks and their mean, success rates in percent."""
    tasks = result["settings"]["tasks"]
    header = ["sigma (cm)", *(_short(t) for t in tasks), "mean"]
    rows = [[f"{float(s) * 100:g}", *(f"{100 * row[t]:.0f}" for t in tasks), f"{100 * result['mean'][s]:.0f}"]
            for s, row in result["table"].items()]
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---:" for _ in header) + "|"]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(h), *(len(r[j]) for r in rows)) for j, h in enumerate(header)]
    return "\n".join(" ".join(c.rjust(w) for c, w in zip(line, widths, strict=True)) for line in [header, *rows])


def _usage_error(message: str) -> NoReturn:
    print(f"{Path(__file__).name}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(
    suite: str | None = None,
    tasks: tuple[str, ...] = (),
    sigmas: tuple[float, ...] = DEFAULT_SIGMAS,
    episodes: int = DEFAULT_EPISODES,
    seed: int = 0,
    noise_seed: int = 0,
    first_only: bool = False,
    markdown: bool = False,
    json_out: Annotated[Path | None, tyro.conf.arg(name="json")] = None,
) -> None:
    """Measure each task's noisy expert at each sigma, print the table, optionally write the JSON.

    Args:
        suite: a suite of tasks/suites.py; neither it nor --tasks given: foundation5.
        tasks: task ids (instead of --suite).
        sigmas: noise standard deviations, metres per axis.
        episodes: episodes per (task, sigma) cell.
        seed: episode seeds are EVAL_SEED_START (maniskill_dda/seeds.py) + seed + i.
        noise_seed: seed of the keypose noise.
        first_only: perturb only the first keypose of each episode.
        markdown: print the table as markdown.
        json_out: write the result here (atomically).
    """
    if suite and tasks:
        _usage_error("give --suite or --tasks, not both")
    try:
        task_ids = resolve_tasks(suite, tasks)
        check_sigmas(sigmas)
        episode_seeds(episodes, seed)
    except ValueError as e:
        _usage_error(str(e))
    result = precision_budget(task_ids, sigmas, episodes, seed, noise_seed, first_only,
                              log=lambda line: print(line, file=sys.stderr, flush=True))
    st = result["settings"]
    print(f"\n{st['episodes']} episodes per cell, seeds {st['seeds'][0]}..{st['seeds'][-1]}, noise seed "
          f"{st['noise_seed']}, noise on {st['noise_on']}; success rate (%), {result['seconds']:.0f} s\n")
    print(format_table(result, markdown=markdown))
    if json_out:
        write_json_atomic(json_out, result)


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
