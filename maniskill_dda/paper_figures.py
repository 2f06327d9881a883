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
    """Read and check a figures file; returns ``{setting: {"source", "views", "methods": {policy: {task: %}}}}``.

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
        for method, figures in methods.items():
            for task, value in figures.items():
                if task not in TASKS:
                    raise ValueError(f"{where}.methods.{method}: unknown task id {task!r}")
                if not isinstance(value, (int, float)) or not 0 <= value <= 100:
                    raise ValueError(f"{where}.methods.{method}.{task}: a success % in 0-100, got {value!r}")
    return settings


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
