"""`mdda report`: a markdown success table generated from evaluation result JSONs only.

Results are grouped by evaluated policy (its name, preset, checkpoint, sampler, steps and
depth noise). Runs of the same policy on the same task are pooled: the success rate and its
95% Wilson interval are over all their episodes, and the std column is the standard
deviation of the per-run success rates (blank with a single run). The `mean` row of a policy
averages its per-task rates; its interval is the Wilson interval of all its episodes pooled.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from maniskill_dda.evaluate import RESULT_KIND, validate_result, wilson_interval
from maniskill_dda.io import read_json


def find_results(paths: Iterable[str | os.PathLike]) -> list[Path]:
    """Result files: every named file, and every JSON under a named folder whose `kind` is a result."""
    files: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir():
            for f in sorted(p.rglob("*.json")):
                try:
                    data = read_json(f)
                except ValueError:
                    continue
                if isinstance(data, dict) and data.get("kind") == RESULT_KIND:
                    files.append(f)
        elif p.is_file():
            files.append(p)
        else:
            raise ValueError(f"no such result file or folder: {p}")
    if not files:
        raise ValueError(f"no evaluation results found in {[str(p) for p in paths]}")
    return files


def policy_label(result: dict) -> str:
    """A short name of what was evaluated."""
    pol, st = result["policy"], result["settings"]
    label = pol["name"] + (f" [{pol['preset']}]" if pol["preset"] not in ("custom", "") else "")
    if pol["checkpoint"]:
        label += f" {Path(pol['checkpoint']).name}"
    if st.get("sampler") or st.get("steps"):
        label += f" {st.get('sampler') or 'default'}/{st.get('steps') or 'default'}"
    if st.get("depth_noise"):
        label += f" depth-noise {st['depth_noise']:g} m"
    return label


def table_rows(results: Sequence[dict]) -> list[dict]:
    """One row per (policy, task), then a mean row per policy."""
    groups: dict[str, dict[str, list[list[bool]]]] = {}
    for res in results:
        per_task: dict[str, list[bool]] = {}
        for ep in res["episodes"]:
            per_task.setdefault(ep["task"], []).append(bool(ep["success"]))
        tasks = groups.setdefault(policy_label(res), {})
        for task, outcomes in per_task.items():
            tasks.setdefault(task, []).append(outcomes)
    rows = []
    for label in sorted(groups):
        tasks = groups[label]
        rates, k_all, n_all = [], 0, 0
        for task in sorted(tasks):
            runs = tasks[task]
            k, n = sum(map(sum, runs)), sum(map(len, runs))
            lo, hi = wilson_interval(k, n)
            std = float(np.std([sum(r) / len(r) for r in runs], ddof=1)) if len(runs) > 1 else None
            rows.append({"policy": label, "task": task, "success": k / n, "ci95": (lo, hi), "std": std,
                         "episodes": n, "runs": len(runs)})
            rates.append(k / n)
            k_all, n_all = k_all + k, n_all + n
        lo, hi = wilson_interval(k_all, n_all)
        rows.append({"policy": label, "task": "mean", "success": float(np.mean(rates)), "ci95": (lo, hi),
                     "std": None, "episodes": n_all, "runs": max(len(r) for r in tasks.values())})
    return rows


def markdown_table(rows: Sequence[dict]) -> str:
    """The rows as a markdown table (percentages with one decimal)."""
    def pct(x: float) -> str:
        return f"{100 * x:.1f}"

    lines = ["| policy | task | success % | 95% interval | std over runs | episodes | runs |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        task = f"**{r['task']}**" if r["task"] == "mean" else r["task"]
        std = "" if r["std"] is None or math.isnan(r["std"]) else pct(r["std"])
        lines.append(f"| {r['policy']} | {task} | {pct(r['success'])} | {pct(r['ci95'][0])}-{pct(r['ci95'][1])} "
                     f"| {std} | {r['episodes']} | {r['runs']} |")
    return "\n".join(lines) + "\n"


def report(paths: Iterable[str | os.PathLike], out: str | os.PathLike | None = None) -> str:
    """Validate every result, build the table, optionally write it to `out`; returns the markdown."""
    results = [validate_result(f) for f in find_results(paths)]
    if not any(r["episodes"] for r in results):
        raise ValueError("the result files hold no episodes yet")
    text = markdown_table(table_rows([r for r in results if r["episodes"]]))
    if out is not None:
        out = Path(out)
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.tmp")
        tmp.write_text(text)
        os.replace(tmp, out)
    return text
