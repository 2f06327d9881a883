"""Our per-task success next to the published per-task figures, from a committed figures file.

``leaderboard/paper_figures.toml`` holds the published numbers as facts, each setting with its
source table::

    [settings.peract]
    source = "3D Diffuser Actor (Ke et al., CoRL 2024), Table: Evaluation on RLBench on the multi-view setup"
    views = "multi"            # results with more than one camera compare here; "single": one camera
    [settings.peract.methods.3dda]
    "RLB-OpenDrawer-v1" = 89.6 # success %, keyed by our task id
    ...

A result compares with a setting when its policy name has figures there, every task it was
evaluated on has a figure, and its number of cameras matches ``views``. The table then gives,
per task, our success with its 95% Wilson interval, the published figure and the difference,
and a last row with both means over the tasks evaluated (not the paper's all-task average,
which covers tasks we may not have run).

A setting with ``kind = "chains"`` holds CALVIN-style chained figures instead::

    [settings.calvin_abc_d]
    source = "..."
    views = "multi"
    kind = "chains"
    task = "CALVIN-PlayTable-v1"   # the chained task
    env_variant = "D"              # the environment evaluated on
    [settings.calvin_abc_d.methods.3dda]
    success_at = [93.8, 80.3, 66.2, 53.3, 41.2]   # % of chains with at least 1..5 subtasks done
    avg_len = 3.35

Its table compares a result's chains on that task and environment (from a trained checkpoint)
row by row: ours (with 95% Wilson intervals), the paper's, and the difference. Since the
average length is the sum of the success-at rates, the file's two must agree (within 0.05).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maniskill_dda.evaluation import wilson_interval
from maniskill_dda.io import read_toml

__all__ = ["load_paper_figures", "paper_comparison"]

_VIEWS = ("single", "multi")


def load_paper_figures(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Read and check a figures file; returns ``{setting: {"source", "views", "methods": {policy: {task: %}}}}``
    (a ``kind = "chains"`` setting: ``"methods": {policy: {"success_at": [%...], "avg_len"}}``).

    Raises ValueError naming the file and the bad entry: a missing source, an unknown
    ``views``, a task id that no registered task has, or a figure outside 0-100.
    """
    from maniskill_dda.tasks import TASKS

    path = Path(path)
    raw = read_toml(path, "paper figures file")
    settings = raw.get("settings")
    if not isinstance(settings, dict) or not settings or set(raw) - {"settings"}:
        raise ValueError(f"{path}: expected [settings.NAME] tables only")
    for name, s in settings.items():
        where = f"{path}: settings.{name}"
        if not isinstance(s.get("source"), str) or not s["source"].strip():
            raise ValueError(f"{where}: 'source' (the paper and table the figures come from) is required")
        if s.get("views") not in _VIEWS:
            raise ValueError(f"{where}: 'views' must be one of {list(_VIEWS)}, got {s.get('views')!r}")
        methods = s.get("methods")
        if not isinstance(methods, dict) or not methods:
            raise ValueError(f"{where}: no [settings.{name}.methods.POLICY] tables")
        kind = s.get("kind", "per_task")
        if kind == "chains":
            _check_chain_setting(where, s)
            continue
        if kind != "per_task":
            raise ValueError(f"{where}: 'kind' must be 'per_task' or 'chains', got {kind!r}")
        for method, figures in methods.items():
            for task, value in figures.items():
                if task not in TASKS:
                    raise ValueError(f"{where}.methods.{method}: unknown task id {task!r}")
                if not isinstance(value, (int, float)) or not 0 <= value <= 100:
                    raise ValueError(f"{where}.methods.{method}.{task}: a success % in 0-100, got {value!r}")
    return settings


def _check_chain_setting(where: str, setting: dict[str, Any]) -> None:
    from maniskill_dda.tasks import get_task

    try:
        chained = getattr(get_task(str(setting.get("task"))), "episode_kind", None) == "calvin_chain"
    except ValueError:
        chained = False
    if not chained:
        raise ValueError(f"{where}: 'task' must name a registered chained task, got {setting.get('task')!r}")
    if not isinstance(setting.get("env_variant"), str):
        raise ValueError(f"{where}: 'env_variant' (the environment the chains ran on) is required")
    for method, figures in setting["methods"].items():
        at, avg = figures.get("success_at"), figures.get("avg_len")
        if (not isinstance(at, list) or not at
                or not all(isinstance(v, (int, float)) and 0 <= v <= 100 for v in at)
                or any(b > a for a, b in zip(at, at[1:], strict=False))):
            raise ValueError(f"{where}.methods.{method}: 'success_at' must list non-increasing % in 0-100, got {at!r}")
        if not isinstance(avg, (int, float)) or abs(avg - sum(at) / 100) > 0.05:
            raise ValueError(f"{where}.methods.{method}: 'avg_len' {avg!r} must equal the sum of success_at / 100 "
                             f"({sum(at) / 100:.3f}): check the transcription")


def _chain_results(result: dict, setting: dict) -> list[dict]:
    """The result's chained episodes that compare with a chains setting (none for an untrained policy)."""
    if result["policy"]["name"] not in setting["methods"] or result["policy"].get("checkpoint") is None:
        return []
    if (result["settings"].get("env_kwargs") or {}).get("env_variant") != setting["env_variant"]:
        return []
    return [ep for ep in result["episodes"] if ep["task"] == setting["task"] and "chain" in ep]


def _chain_comparison(result: dict, episodes: list[dict], figures: dict[str, Any]) -> str:
    from maniskill_dda.evaluation.statistics import chain_metrics
    from maniskill_dda.report import policy_label

    m = chain_metrics(episodes)
    paper_at = [float(v) for v in figures["success_at"]]
    n = min(len(paper_at), m["length"])
    head = " | ".join(f"{i}/{m['length']}" for i in range(1, n + 1))
    ours = [f"{100 * p:.1f} ({100 * lo:.1f}-{100 * hi:.1f})"
            for p, (lo, hi) in zip(m["success_at"][:n], m["success_at_ci95"][:n], strict=True)]
    diff = [f"{100 * p - q:+.1f}" for p, q in zip(m["success_at"][:n], paper_at[:n], strict=True)]
    avg = float(figures["avg_len"])
    lines = [f"**{policy_label(result)}** ({m['chains']} chains) against the paper's `{result['policy']['name']}`:",
             "", f"| | {head} | avg. length |", "| --- |" + " ---: |" * (n + 1),
             f"| ours % (95% Wilson) | {' | '.join(ours)} | {m['avg_len']:.2f} |",
             f"| paper % | {' | '.join(f'{q:.1f}' for q in paper_at[:n])} | {avg:.2f} |",
             f"| ours - paper | {' | '.join(diff)} | {m['avg_len'] - avg:+.2f} |"]
    return "\n".join(lines) + "\n"


def _per_task(result: dict) -> dict[str, tuple[int, int]]:
    counts: dict[str, tuple[int, int]] = {}
    for ep in result["episodes"]:
        k, n = counts.get(ep["task"], (0, 0))
        counts[ep["task"]] = (k + bool(ep["success"]), n + 1)
    return counts


def _matches(result: dict, setting: dict) -> bool:
    figures = setting["methods"].get(result["policy"]["name"])
    if figures is None or not result["episodes"]:
        return False
    cameras = (result["policy"].get("config") or {}).get("cameras") or []
    views = "single" if len(cameras) == 1 else "multi"
    return views == setting["views"] and set(_per_task(result)) <= set(figures)


def paper_comparison(results: Sequence[dict], settings: dict[str, dict[str, Any]]) -> str:
    """Markdown: one table per (setting, matching result) with ours, the paper's figure and the difference.

    Empty when no result matches any setting. Results are labelled as in the leaderboard table.
    """
    from maniskill_dda.report import policy_label, short_task

    blocks = []
    for name, setting in settings.items():
        if setting.get("kind") == "chains":
            chained = [(res, eps) for res in results if (eps := _chain_results(res, setting))]
            if chained:
                blocks.append(f"Setting `{name}`, figures from {setting['source']}.\n")
            blocks += [_chain_comparison(res, eps, setting["methods"][res["policy"]["name"]]) for res, eps in chained]
            continue
        matching = [res for res in results if _matches(res, setting)]
        if matching:
            blocks.append(f"Setting `{name}`, figures from {setting['source']}.\n")
        for res in matching:
            figures = setting["methods"][res["policy"]["name"]]
            counts = _per_task(res)
            lines = [f"**{policy_label(res)}** against the paper's `{res['policy']['name']}`:", "",
                     "| task | ours % (95% Wilson) | paper % | ours - paper |", "| --- | ---: | ---: | ---: |"]
            ours_all, paper_all = [], []
            for task in sorted(counts, key=lambda t: list(figures).index(t)):
                k, n = counts[task]
                lo, hi = wilson_interval(k, n)
                ours, paper = 100 * k / n, float(figures[task])
                ours_all.append(ours)
                paper_all.append(paper)
                lines.append(f"| {short_task(task)} | {ours:.1f} ({100 * lo:.1f}-{100 * hi:.1f}) | {paper:.1f} "
                             f"| {ours - paper:+.1f} |")
            mo, mp = sum(ours_all) / len(ours_all), sum(paper_all) / len(paper_all)
            lines.append(f"| **mean of these {len(ours_all)}** | **{mo:.1f}** | **{mp:.1f}** | **{mo - mp:+.1f}** |")
            blocks.append("\n".join(lines) + "\n")
    return "\n".join(blocks)
