"""`mdda report`: a markdown success table generated from evaluation result JSONs only.

Results are grouped by evaluated policy (its name, preset, checkpoint, sampler, steps and
depth noise). Runs of the same policy on the same task are pooled: the success rate and its
95% Wilson interval are over all their episodes, and the std column is the standard
deviation of the per-run success rates (blank with a single run). The `mean` row of a policy
averages its per-task rates; its interval is the Wilson interval of all its episodes pooled.

Results whose episodes carry failure classes (:mod:`maniskill_dda.evaluation.taxonomy`) add a
table of them, one row per policy and task: the failed episodes, the main failure class, the
count of each class that occurs and the referent accuracy (:func:`failure_table`). Results from
before the taxonomy add nothing, so their text is what it was.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

from maniskill_dda.evaluation import RESULT_KIND, validate_result, wilson_interval
from maniskill_dda.evaluation.taxonomy import (
    FAILURE_CLASSES,
    carries_taxonomy,
    failure_counts,
    main_failure,
    referent_counts,
)
from maniskill_dda.io import atomic_output, read_json, write_text_atomic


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
    # the sampler actually used: the evaluation's override, else the checkpoint config's own
    cfg = pol.get("config") or {}
    sampler = st.get("sampler") or cfg.get("sampler")
    steps = st.get("steps") or ((cfg.get("ddim_steps") if sampler == "ddim" else cfg.get("diffusion_steps"))
                                if sampler else None)
    if sampler or steps:
        label += f" {sampler or 'default'}/{steps or 'default'}"
    if st.get("depth_noise"):
        label += f" depth-noise {st['depth_noise']:g} m"
    for key, value in sorted((st.get("env_kwargs") or {}).items()):
        label += f" {key}={value}"
    return label


def table_rows(results: Sequence[dict]) -> list[dict]:
    """One row per (policy, task), then a mean row per policy. Chained episodes (CALVIN) are left to
    :func:`chain_table`: their success is a whole chain's, not comparable with one instruction's."""
    groups: dict[str, dict[str, list[list[bool]]]] = {}
    commits: dict[str, set[str]] = {}
    for res in results:
        per_task: dict[str, list[bool]] = {}
        for ep in res["episodes"]:
            if "chain" not in ep:
                per_task.setdefault(ep["task"], []).append(bool(ep["success"]))
        if not per_task:
            continue
        commits.setdefault(policy_label(res), set()).add(short_commit(res["provenance"].get("git_commit")))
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
                         "episodes": n, "runs": len(runs), "commits": sorted(commits[label])})
            rates.append(k / n)
            k_all, n_all = k_all + k, n_all + n
        lo, hi = wilson_interval(k_all, n_all)
        rows.append({"policy": label, "task": "mean", "success": float(np.mean(rates)), "ci95": (lo, hi),
                     "std": None, "episodes": n_all, "runs": max(len(r) for r in tasks.values()),
                     "commits": sorted(commits[label])})
    return rows


def short_commit(commit: str | None) -> str:
    """A result's commit as 7 hex digits, with "+" when the work tree had uncommitted changes; "?" if unknown."""
    if not commit:
        return "?"
    sha, _, state = commit.partition("+")
    return sha[:7] + ("+" if state else "")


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


def short_task(task: str) -> str:
    """A task id without its family prefix and version (``RLB-OpenDrawer-v1`` -> ``OpenDrawer``)."""
    name = task.split("-", 1)[1] if "-" in task else task
    return name.rsplit("-v", 1)[0] if name.rsplit("-v", 1)[-1].isdigit() else name


def comparison_table(rows: Sequence[dict]) -> str:
    """Policies x tasks: success % (95% Wilson interval) per cell, then the mean and the worst task.

    Rows evaluated on the same set of tasks share a table, so that their means compare; each further
    set of tasks (another suite) gets its own table, headed by its task count, in order of size. The
    worst task is the one with the lowest success (ties: the first in task order), so an aggregate
    cannot hide it. When the rows carry their results' commits (:func:`table_rows`), a last column
    names the code each row was evaluated with (:func:`short_commit`).
    """
    by_policy: dict[str, dict[str, dict]] = {}
    for r in rows:
        by_policy.setdefault(r["policy"], {})[r["task"]] = r
    groups: dict[tuple[str, ...], list[str]] = {}
    for label, cells in by_policy.items():
        groups.setdefault(tuple(sorted(t for t in cells if t != "mean")), []).append(label)
    code = any("commits" in r for r in rows)

    def cell(r: dict) -> str:
        return f"{100 * r['success']:.1f} ({100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f})"

    tables = []
    for tasks, labels in sorted(groups.items(), key=lambda kv: (len(kv[0]), kv[0])):
        lines = [f"Evaluated on {len(tasks)} task{'s' * (len(tasks) != 1)}:", ""] if len(groups) > 1 else []
        lines += ["| policy | " + " | ".join(short_task(t) for t in tasks) + " | **mean** | worst task |"
                  + (" code |" if code else ""),
                  "| --- |" + " ---: |" * (len(tasks) + 1) + " --- |" + (" --- |" if code else "")]
        for label in labels:
            cells = by_policy[label]
            worst = min((cells[t] for t in tasks), key=lambda r: r["success"])
            lines.append(f"| {label} | " + " | ".join(cell(cells[t]) for t in tasks)
                         + f" | **{cell(cells['mean'])}** | {short_task(worst['task'])} {100 * worst['success']:.1f} |"
                         + (f" {', '.join(cells['mean'].get('commits', []))} |" if code else ""))
        tables.append("\n".join(lines) + "\n")
    return "\n".join(tables)


def _chained_episodes(results: Sequence[dict]) -> list[tuple[dict, str, list[dict]]]:
    """(result, task, its chained episodes) for every result and task with chains, tasks sorted."""
    out = []
    for res in results:
        by_task: dict[str, list[dict]] = {}
        for ep in res["episodes"]:
            if "chain" in ep:
                by_task.setdefault(ep["task"], []).append(ep)
        out += [(res, task, eps) for task, eps in sorted(by_task.items())]
    return out


def chain_table(results: Sequence[dict]) -> str:
    """CALVIN's metrics of every result with chained episodes, one row per (policy, task): the chains,
    the rate of chains that completed at least 1..L subtasks (%), and the average length (std over chains).
    Empty when no result has chains."""
    from maniskill_dda.evaluation.statistics import chain_metrics

    rows = [(policy_label(res), task, chain_metrics(eps)) for res, task, eps in _chained_episodes(results)]
    if not rows:
        return ""
    length = max(m["length"] for _, _, m in rows)
    lines = ["| policy | task | chains | " + " | ".join(f"{i}/{length}" for i in range(1, length + 1))
             + " | **avg. length** | worst subtask (done/given) |",
             "| --- | --- | ---: |" + " ---: |" * (length + 1) + " --- |"]
    for label, task, m in rows:
        at = [f"{100 * p:.1f}" for p in m["success_at"]] + [""] * (length - m["length"])
        worst = m["worst_subtask"]
        w = m["subtasks"].get(worst, {})
        worst_cell = f"{worst} {w['successes']}/{w['attempts']}" if worst else ""
        lines.append(f"| {label} | {short_task(task)} | {m['chains']} | " + " | ".join(at)
                     + f" | **{m['avg_len']:.2f}** ({m['avg_len_std']:.2f}) | {worst_cell} |")
    return "\n".join(lines) + "\n"


def subtask_table(results: Sequence[dict]) -> str:
    """Every subtask given in the chained results: one row per subtask, one column per (policy, task),
    each cell 'done/given' (the chains' instructions, up to each chain's first failure). Empty when no
    result has chains."""
    from maniskill_dda.evaluation.statistics import subtask_counts

    columns = [(f"{policy_label(res)} {short_task(task)}", subtask_counts(eps))
               for res, task, eps in _chained_episodes(results)]
    if not columns:
        return ""
    names = sorted({name for _, counts in columns for name in counts})
    lines = ["| subtask | " + " | ".join(label for label, _ in columns) + " |",
             "| --- |" + " ---: |" * len(columns)]
    for name in names:
        cells = [f"{c[name]['successes']}/{c[name]['attempts']}" if name in c else "" for _, c in columns]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def failure_rows(results: Sequence[dict]) -> list[dict]:
    """One row per (policy, task) whose single-instruction episodes carry failure classes, runs pooled:
    the episodes, the failed ones, {class: count}, the main class, and the referent accuracy (None
    without predictions at which the referent matters) over `referent_predictions`."""
    groups: dict[tuple[str, str], list[dict]] = {}
    for res in results:
        for ep in res["episodes"]:
            if "chain" not in ep and carries_taxonomy(ep):
                groups.setdefault((policy_label(res), ep["task"]), []).append(ep)
    rows = []
    for (label, task), eps in sorted(groups.items()):
        counts = failure_counts(eps)
        hits, n = referent_counts(eps)
        rows.append({"policy": label, "task": task, "episodes": len(eps),
                     "failed": sum(not e["success"] for e in eps), "classes": counts,
                     "main_failure": main_failure(counts), "referent_accuracy": hits / n if n else None,
                     "referent_predictions": n})
    return rows


def failure_table(rows: Sequence[dict]) -> str:
    """The failure rows as a markdown table: failed/episodes, the main failure class, the count of every
    class that occurs in some row, and the referent accuracy % (its predictions in brackets). Empty
    without rows."""
    if not rows:
        return ""
    shown = [c for c in FAILURE_CLASSES if any(c in r["classes"] for r in rows)]
    lines = ["| policy | task | failed | main failure | " + " | ".join(shown) + (" | " if shown else "")
             + "referent accuracy % |",
             "| --- | --- | ---: | --- |" + " ---: |" * len(shown) + " ---: |"]
    for r in rows:
        acc = r["referent_accuracy"]
        acc = "" if acc is None else f"{100 * acc:.1f} ({r['referent_predictions']})"
        cells = [str(r["classes"].get(c, "")) for c in shown]
        lines.append(f"| {r['policy']} | {r['task']} | {r['failed']}/{r['episodes']} | {r['main_failure'] or ''} | "
                     + " | ".join(cells) + (" | " if cells else "") + f"{acc} |")
    return "\n".join(lines) + "\n"


def leaderboard_text(rows: Sequence[dict], chains: str = "") -> str:
    """What `mdda report` writes: the policies x tasks comparison, the per-task table, then the chain
    table of chained (CALVIN) results if any."""
    text = (comparison_table(rows) + "\n" + markdown_table(rows)) if rows else ""
    if chains:
        text += ("\n" if text else "") + "Chained instructions (CALVIN protocol):\n\n" + chains
    return text


def results_text(results: Sequence[dict]) -> str:
    """The leaderboard text of validated results: :func:`leaderboard_text` of their rows and chain table,
    then the failure classes of the results that carry them (:func:`failure_table`)."""
    kept = [r for r in results if r["episodes"]]
    text = leaderboard_text(table_rows(kept), chain_table(kept))
    failures = failure_table(failure_rows(kept))
    if failures:
        text += ("\n" if text else "") + ("Why episodes failed (failure classes, `maniskill_dda/evaluation/"
                                          "taxonomy.py`; main failure: the most frequent):\n\n") + failures
    return text


README_START = "<!-- leaderboard:start (generated by `mdda report --readme README.md`; do not edit) -->"
README_END = "<!-- leaderboard:end -->"
PAPER_START = "<!-- paper:start (generated by `mdda report --paper FIGURES --readme README.md`; do not edit) -->"
PAPER_END = "<!-- paper:end -->"


def splice_readme(readme_text: str, table: str, start_marker: str = README_START,
                  end_marker: str = README_END) -> str:
    """`readme_text` with the block between two markers (the leaderboard's by default) replaced by `table`."""
    start, end = readme_text.find(start_marker), readme_text.find(end_marker)
    if start < 0 or end < start:
        kind = "leaderboard" if start_marker == README_START else "generated"
        raise ValueError(f"the README has no {kind} block; add the two lines\n{start_marker}\n{end_marker}\n"
                         "where the table should go")
    return readme_text[: start + len(start_marker)] + "\n" + table + readme_text[end:]


def readme_table(readme_text: str, start_marker: str = README_START, end_marker: str = README_END) -> str:
    """The text currently between two README markers (the leaderboard's by default)."""
    start, end = readme_text.find(start_marker), readme_text.find(end_marker)
    if start < 0 or end < start:
        raise ValueError(f"the README has no block between {start_marker!r} and {end_marker!r}")
    return readme_text[start + len(start_marker): end].strip("\n") + "\n"


def plot_success(rows: Sequence[dict], out: str | os.PathLike) -> Path:
    """A grouped bar chart of success per task (and the mean) for every policy, with 95% Wilson
    intervals as error bars; written atomically to `out` (the format follows its suffix)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    tasks = sorted({r["task"] for r in rows if r["task"] != "mean"}) + ["mean"]
    by_key = {(r["policy"], r["task"]): r for r in rows}
    width = 0.8 / len(policies)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(tasks) + 2), 4.0))
    for i, pol in enumerate(policies):
        xs, ys, errs = [], [], [[], []]
        for j, task in enumerate(tasks):
            r = by_key.get((pol, task))
            if r is None:
                continue
            xs.append(j - 0.4 + width * (i + 0.5))
            ys.append(100 * r["success"])
            errs[0].append(100 * max(r["success"] - r["ci95"][0], 0.0))
            errs[1].append(100 * max(r["ci95"][1] - r["success"], 0.0))
        ax.bar(xs, ys, width, yerr=errs, capsize=3, label=pol)
    ax.set_xticks(range(len(tasks)), [t.removeprefix("RLB-").removesuffix("-v1") for t in tasks],
                  rotation=30, ha="right")
    ax.set_ylabel("success % (95% Wilson interval)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    try:
        with atomic_output(out) as tmp:
            fig.savefig(tmp, dpi=120, metadata={"Software": None} if out.suffix == ".png" else None)
    finally:
        plt.close(fig)
    return out


def report(paths: Iterable[str | os.PathLike], out: str | os.PathLike | None = None,
           readme: str | os.PathLike | None = None, plot: str | os.PathLike | None = None,
           paper: str | os.PathLike | None = None) -> str:
    """Validate every result and build the tables (policies x tasks, then one row per policy
    and task with the std over runs); optionally write it to `out`, into `readme`,
    and as a bar chart to `plot`. With `paper` (a figures file, see
    :mod:`maniskill_dda.paper_figures`) the per-task comparison with the published numbers
    follows, in `out` and in the README's paper block.

    Returns the markdown. Every write is atomic; the README keeps everything outside its
    generated blocks.
    """
    results = [validate_result(f) for f in find_results(paths)]
    if not any(r["episodes"] for r in results):
        raise ValueError("the result files hold no episodes yet")
    rows = table_rows([r for r in results if r["episodes"]])
    text = results_text(results)
    comparison = None
    if paper is not None:
        from maniskill_dda.paper_figures import load_paper_figures, paper_comparison

        comparison = paper_comparison(results, load_paper_figures(paper)) or "No result matches the figures.\n"
    if plot is not None:
        plot_success(rows, plot)
    if out is not None:
        subtasks = subtask_table(results)
        if subtasks:
            subtasks = "\nChained instructions per subtask (done/given):\n\n" + subtasks
        write_text_atomic(Path(out), text + subtasks + ("\n" + comparison if comparison else ""))
    if readme is not None:
        readme = Path(readme)
        if not readme.is_file():
            raise ValueError(f"README not found: {readme}")
        spliced = splice_readme(readme.read_text(), text)
        if comparison is not None:
            spliced = splice_readme(spliced, comparison, PAPER_START, PAPER_END)
        write_text_atomic(readme, spliced)
    return text + ("\n" + comparison if comparison else "")
