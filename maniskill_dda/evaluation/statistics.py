"""Success statistics of evaluation episodes: Wilson intervals and the per-task summary of a result
(with the failure classes and referent accuracy of the episodes that carry them, :mod:`.taxonomy`)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from maniskill_dda.evaluation.taxonomy import carries_taxonomy, failure_counts, main_failure, referent_counts

Z95 = 1.959963984540054  # the standard normal's 97.5% quantile


def wilson_interval(successes: int, n: int, z: float = Z95) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default); (0, 1) when n = 0."""
    if n < 0 or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got {successes}/{n}")
    if n == 0:
        return 0.0, 1.0
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


_TIMING_KEYS = ("reset_s", "render_s", "inference_s", "planning_s", "physics_s", "video_s", "total_s")


def zero_timings() -> dict[str, float]:
    """Every timing key of an episode record at 0 s."""
    return dict.fromkeys(_TIMING_KEYS, 0.0)


def chain_metrics(episodes: Sequence[dict]) -> dict:
    """CALVIN's metrics of chained episodes: the rate of chains that completed at least 1, 2, ..., L
    subtasks (`success_at`, with 95% Wilson intervals), the average number completed (`avg_len`,
    with the std over chains), and per subtask how often it was given and done (`subtasks`), with
    the `worst_subtask`."""
    length = max(int(e["chain"]["length"]) for e in episodes)
    done = np.array([int(e["chain"]["completed"]) for e in episodes])
    n = len(done)
    at = [int((done >= i).sum()) for i in range(1, length + 1)]
    subtasks = subtask_counts(episodes)
    return {"length": length, "chains": n, "success_at": [k / n for k in at],
            "success_at_ci95": [list(wilson_interval(k, n)) for k in at],
            "avg_len": float(done.mean()), "avg_len_std": float(done.std()),
            "subtasks": subtasks, "worst_subtask": worst_subtask(subtasks)}


def subtask_counts(episodes: Sequence[dict]) -> dict[str, dict[str, int]]:
    """{subtask: {"attempts", "successes"}} over the chained episodes, by name. A subtask is attempted
    when its instruction was given: the subtasks after a chain's first failure never are."""
    counts: dict[str, dict[str, int]] = {}
    for ep in episodes:
        for r in ep["chain"]["results"]:
            c = counts.setdefault(r["subtask"], {"attempts": 0, "successes": 0})
            c["attempts"] += 1
            c["successes"] += bool(r["success"])
    return dict(sorted(counts.items()))


def worst_subtask(counts: dict[str, dict[str, int]]) -> str | None:
    """The subtask with the lowest success rate; of equal rates the most attempted (the surer one),
    then the first by name. None when nothing was attempted."""
    if not counts:
        return None
    return min(counts, key=lambda s: (counts[s]["successes"] / counts[s]["attempts"], -counts[s]["attempts"], s))


def taxonomy_summary(episodes: Sequence[dict]) -> dict:
    """The failure classes of a task's failed episodes (`failure_classes`: {class: count}; `main_failure`:
    the most frequent, None without failures) and its referent accuracy (`referent_accuracy`, None
    without predictions at which the referent matters, over `referent_predictions` of them)."""
    counts = failure_counts(episodes)
    hits, n = referent_counts(episodes)
    return {"failure_classes": counts, "main_failure": main_failure(counts),
            "referent_accuracy": hits / n if n else None, "referent_predictions": n}


def summarize(episodes: Sequence[dict]) -> dict:
    """Per-task success, 95% Wilson interval, std, seeds and mean timings (and the chain metrics of
    chained tasks, the failure classes and referent accuracy of tasks whose episodes carry them);
    the mean over tasks."""
    by_task: dict[str, list[dict]] = {}
    for ep in episodes:
        by_task.setdefault(ep["task"], []).append(ep)
    tasks = {}
    for task, eps in by_task.items():
        eps = sorted(eps, key=lambda e: e["seed"])
        n, k = len(eps), sum(bool(e["success"]) for e in eps)
        p = k / n
        lo, hi = wilson_interval(k, n)
        mean_t = {key: float(np.mean([e["timings"][key] for e in eps])) for key in _TIMING_KEYS}
        tasks[task] = {
            "episodes": n, "successes": k, "success_rate": p, "ci95": [lo, hi], "std": math.sqrt(p * (1 - p)),
            "seeds": [e["seed"] for e in eps],
            "mean_predictions": float(np.mean([e["num_predictions"] for e in eps])),
            "errors": sum(e["error"] is not None for e in eps),
            "seconds_per_episode": mean_t["total_s"], "timings_mean": mean_t,
        }
        if any("chain" in e for e in eps):
            tasks[task]["chain"] = chain_metrics(eps)
        if any(carries_taxonomy(e) for e in eps):
            tasks[task].update(taxonomy_summary(eps))
    total = zero_timings()
    for ep in episodes:
        for key in _TIMING_KEYS:
            total[key] += ep["timings"][key]
    mean = float(np.mean([t["success_rate"] for t in tasks.values()])) if tasks else None
    return {"tasks": tasks, "mean_success": mean, "episodes": len(episodes), "timings_total": total}
