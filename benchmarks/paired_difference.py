"""Difference in success between two evaluation results on the same tasks and episode seeds, with intervals.

    python benchmarks/paired_difference.py leaderboard/results/A.json leaderboard/results/B.json [B2.json ...]

Prints A - B in points with two 95% bootstrap intervals, both stratified by task (each task
keeps its episode count): unpaired (episodes of A and B resampled independently) and paired
(the same (task, seed) episodes drawn for both, which removes the scene-to-scene variance both
runs share). Seeded, so the figures are reproducible. Only episodes present in both results
count; a result made on another platform (see its provenance) is still paired by seed, but
its renders differ slightly, so read the paired interval as approximate then.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Annotated, NoReturn

import numpy as np
import tyro

from maniskill_dda.evaluation import validate_result


def outcomes(path: str | os.PathLike) -> dict[tuple[str, int], float]:
    """(task, seed) -> 1.0 for a success, 0.0 otherwise."""
    return {(e["task"], e["seed"]): float(e["success"]) for e in validate_result(path)["episodes"]}


def difference(a: dict, b: dict, samples: int = 10_000, seed: int = 0) -> dict[str, float]:
    """A - B over their shared episodes, with unpaired and paired stratified bootstrap 95% intervals."""
    shared = sorted(set(a) & set(b))
    if not shared:
        raise ValueError("the two results share no (task, seed) episode")
    tasks = sorted({t for t, _ in shared})
    rows = [[k for k in shared if k[0] == t] for t in tasks]
    rng = np.random.default_rng(seed)
    unpaired, paired = np.empty(samples), np.empty(samples)
    for i in range(samples):
        ua, ub, pd = [], [], []
        for keys in rows:
            n = len(keys)
            ia, ib = rng.integers(0, n, n), rng.integers(0, n, n)
            ua += [a[keys[j]] for j in ia]
            ub += [b[keys[j]] for j in ib]
            pd += [a[keys[j]] - b[keys[j]] for j in ia]
        unpaired[i], paired[i] = np.mean(ua) - np.mean(ub), np.mean(pd)
    d = float(np.mean([a[k] for k in shared]) - np.mean([b[k] for k in shared]))
    return {"difference": d, "episodes": len(shared), "unpaired": tuple(np.percentile(unpaired, [2.5, 97.5])),
            "paired": tuple(np.percentile(paired, [2.5, 97.5]))}


def _usage_error(message: str) -> NoReturn:
    print(f"{Path(__file__).name}: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(
    a: Annotated[Path, tyro.conf.Positional, tyro.conf.arg(metavar="A")],
    b: Annotated[tuple[Path, ...], tyro.conf.Positional, tyro.conf.arg(metavar="B [B ...]")],
    samples: int = 10_000,
) -> None:
    """Print A - B, with its intervals, for each result B.

    Args:
        a: the result JSON to compare (A).
        b: the result JSONs to compare it with (B), at least one; one line each.
        samples: bootstrap resamples per interval.
    """
    if not b:
        _usage_error("give the result A and at least one result B to compare it with")
    outcomes_a = outcomes(a)
    for path in b:
        r = difference(outcomes_a, outcomes(path), samples)
        (ulo, uhi), (plo, phi) = r["unpaired"], r["paired"]
        print(f"{a} - {path}: {100 * r['difference']:+.1f} points over {r['episodes']} episodes; 95% "
              f"unpaired [{100 * ulo:+.1f}, {100 * uhi:+.1f}], paired [{100 * plo:+.1f}, {100 * phi:+.1f}]")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
