"""`mdda report`: a markdown success table generated from evaluation result JSONs only.

Results are grouped by evaluated policy (its name, preset, checkpoint, sampler, steps and
depth noise) and by the suite they were evaluated on (:func:`result_suite`). Runs of the same
policy on the same task of a suite are pooled: the success rate and its 95% Wilson interval are
over all their episodes, and the std column is the standard deviation of the per-run success
rates (blank with a single run). The `mean` row of a policy averages its per-task rates; its
interval is the Wilson interval of all its episodes pooled.

Generated blocks of a README lie between marker lines, and `report(readme=...)` fills every
block a README has: the summary (:data:`SUMMARY_START`, one row per policy and suite: mean and
worst task, :func:`summary_table`; the landing README's), the tables (:data:`README_START`,
:func:`results_text` without the per-task long table; ``leaderboard/README.md``'s) and the
comparison with the paper (:data:`PAPER_START`).

Results whose episodes carry failure classes (:mod:`maniskill_dda.evaluation.taxonomy`) add a
table of them, one row per policy and task: the failed episodes, the main failure class, the
count of each class that occurs and the referent accuracy (:func:`failure_table`). Results from
before the taxonomy add nothing, so their text is what it was.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterable, Sequence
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


def result_suite(result: dict) -> str:
    """The name of the suite a result was evaluated on.

    The suite its leaderboard record names (``leaderboard.eval_suite``, written by `mdda
    leaderboard run`; a suite file is named by its stem); else the first registered suite, in
    :data:`~maniskill_dda.tasks.SUITES` order, with the same set of tasks and the same
    ``env_kwargs``; else ``"N tasks"``.
    """
    named = (result.get("leaderboard") or {}).get("eval_suite")
    if isinstance(named, str) and named:
        return Path(named).stem if named.endswith(".toml") else named
    settings = result.get("settings") or {}
    tasks = set(settings.get("tasks") or (ep["task"] for ep in result.get("episodes", [])))
    env_kwargs = settings.get("env_kwargs") or {}
    from maniskill_dda.tasks import SUITES

    for suite in SUITES.values():
        if set(suite.tasks) == tasks and dict(suite.env_kwargs) == env_kwargs:
            return suite.name
    return f"{len(tasks)} task{'s' * (len(tasks) != 1)}"


def table_rows(results: Sequence[dict]) -> list[dict]:
    """One row per (policy, suite, task), then a mean row per policy and suite; each row names its
    ``suite`` (:func:`result_suite`). Chained episodes (CALVIN) are left to :func:`chain_table`: their
    success is a whole chain's, not comparable with one instruction's."""
    groups: dict[tuple[str, str], dict[str, list[list[bool]]]] = {}
    commits: dict[tuple[str, str], set[str]] = {}
    for res in results:
        per_task: dict[str, list[bool]] = {}
        for ep in res["episodes"]:
            if "chain" not in ep:
                per_task.setdefault(ep["task"], []).append(bool(ep["success"]))
        if not per_task:
            continue
        key = (policy_label(res), result_suite(res))
        commits.setdefault(key, set()).add(short_commit(res["provenance"].get("git_commit")))
        commits[key].update(short_commit(a.get("git_commit")) for a in res["provenance"].get("added_tasks", []))
        tasks = groups.setdefault(key, {})
        for task, outcomes in per_task.items():
            tasks.setdefault(task, []).append(outcomes)
    rows = []
    for key in sorted(groups):
        label, suite = key
        tasks = groups[key]
        rates, k_all, n_all = [], 0, 0
        for task in sorted(tasks):
            runs = tasks[task]
            k, n = sum(map(sum, runs)), sum(map(len, runs))
            lo, hi = wilson_interval(k, n)
            std = float(np.std([sum(r) / len(r) for r in runs], ddof=1)) if len(runs) > 1 else None
            rows.append({"policy": label, "suite": suite, "task": task, "success": k / n, "ci95": (lo, hi),
                         "std": std, "episodes": n, "runs": len(runs), "commits": sorted(commits[key])})
            rates.append(k / n)
            k_all, n_all = k_all + k, n_all + n
        lo, hi = wilson_interval(k_all, n_all)
        rows.append({"policy": label, "suite": suite, "task": "mean", "success": float(np.mean(rates)),
                     "ci95": (lo, hi), "std": None, "episodes": n_all, "runs": max(len(r) for r in tasks.values()),
                     "commits": sorted(commits[key])})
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
    """A task id without its family prefix, and without its version where that is v1 (``RLB-OpenDrawer-v1`` ->
    ``OpenDrawer``, ``RLB-PushButtons-v2`` -> ``PushButtons-v2``: a later version differs from the first)."""
    name = task.split("-", 1)[1] if "-" in task else task
    return name.removesuffix("-v1")


def comparison_table(rows: Sequence[dict]) -> str:
    """Policies x tasks: success % (95% Wilson interval) per cell, then the mean and the worst task.

    Rows evaluated on the same suite and set of tasks share a table, so that their means compare;
    each further suite gets its own table, headed by its name (when the rows carry their
    ``suite``, :func:`table_rows`) and task count, in order of size. The worst task is the one with
    the lowest success (ties: the first in task order), so an aggregate cannot hide it. When the
    rows carry their results' commits, a last column names the code each row was evaluated with
    (:func:`short_commit`).
    """
    by_policy: dict[tuple[str, str | None], dict[str, dict]] = {}
    for r in rows:
        by_policy.setdefault((r["policy"], r.get("suite")), {})[r["task"]] = r
    groups: dict[tuple[str | None, tuple[str, ...]], list[tuple[str, str | None]]] = {}
    for key, cells in by_policy.items():
        groups.setdefault((key[1], tuple(sorted(t for t in cells if t != "mean"))), []).append(key)
    code = any("commits" in r for r in rows)

    def cell(r: dict) -> str:
        return f"{100 * r['success']:.1f} ({100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f})"

    tables = []
    for (suite, tasks), keys in sorted(groups.items(), key=lambda kv: (len(kv[0][1]), kv[0][1], kv[0][0] or "")):
        count = f"{len(tasks)} task{'s' * (len(tasks) != 1)}"
        if suite is not None:
            lines = [f"Suite `{suite}`, {count}:" if suite != count else f"Evaluated on {count}:", ""]
        else:
            lines = [f"Evaluated on {count}:", ""] if len(groups) > 1 else []
        lines += ["| policy | " + " | ".join(short_task(t) for t in tasks) + " | **mean** | worst task |"
                  + (" code |" if code else ""),
                  "| --- |" + " ---: |" * (len(tasks) + 1) + " --- |" + (" --- |" if code else "")]
        for key in keys:
            cells = by_policy[key]
            worst = min((cells[t] for t in tasks), key=lambda r: r["success"])
            lines.append(f"| {key[0]} | " + " | ".join(cell(cells[t]) for t in tasks)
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


def failure_rows(results: Sequence[dict], label: Callable[[dict], str] | None = None) -> list[dict]:
    """One row per (policy, task) whose episodes carry failure classes (a chain's: its failed subtask's), runs pooled:
    the episodes, the failed ones, {class: count}, the main class, and the referent accuracy (None
    without predictions at which the referent matters) over `referent_predictions`. `label` names a
    result's row group (default :func:`policy_label`; a sweep passes its point)."""
    label = label or policy_label
    groups: dict[tuple[str, str], list[dict]] = {}
    for res in results:
        for ep in res["episodes"]:
            if carries_taxonomy(ep):
                groups.setdefault((label(res), ep["task"]), []).append(ep)
    rows = []
    for (label, task), eps in sorted(groups.items()):
        counts = failure_counts(eps)
        hits, n = referent_counts(eps)
        rows.append({"policy": label, "task": task, "episodes": len(eps),
                     "failed": sum(not e["success"] for e in eps), "classes": counts,
                     "main_failure": main_failure(counts), "referent_accuracy": hits / n if n else None,
                     "referent_predictions": n})
    return rows


def failure_table(rows: Sequence[dict], header: str = "policy") -> str:
    """The failure rows as a markdown table: failed/episodes, the main failure class, the count of every
    class that occurs in some row, and the referent accuracy % (its predictions in brackets); `header`
    names the first column. Empty without rows."""
    if not rows:
        return ""
    shown = [c for c in FAILURE_CLASSES if any(c in r["classes"] for r in rows)]
    lines = [f"| {header} | task | failed | main failure | " + " | ".join(shown) + (" | " if shown else "")
             + "referent accuracy % |",
             "| --- | --- | ---: | --- |" + " ---: |" * len(shown) + " ---: |"]
    for r in rows:
        acc = r["referent_accuracy"]
        acc = "" if acc is None else f"{100 * acc:.1f} ({r['referent_predictions']})"
        cells = [str(r["classes"].get(c, "")) for c in shown]
        lines.append(f"| {r['policy']} | {r['task']} | {r['failed']}/{r['episodes']} | {r['main_failure'] or ''} | "
                     + " | ".join(cells) + (" | " if cells else "") + f"{acc} |")
    return "\n".join(lines) + "\n"


def leaderboard_text(rows: Sequence[dict], chains: str = "", per_task: bool = True) -> str:
    """What `mdda report` writes: the policies x tasks comparison, the per-task table (unless not
    `per_task`: it repeats the comparison's cells), then the chain table of chained (CALVIN) results if any."""
    text = (comparison_table(rows) + ("\n" + markdown_table(rows) if per_task else "")) if rows else ""
    if chains:
        text += ("\n" if text else "") + "Chained instructions (CALVIN protocol):\n\n" + chains
    return text


def results_text(results: Sequence[dict], per_task: bool = True) -> str:
    """The leaderboard text of validated results: :func:`leaderboard_text` of their rows and chain table,
    then the failure classes of the results that carry them (:func:`failure_table`)."""
    kept = [r for r in results if r["episodes"]]
    text = leaderboard_text(table_rows(kept), chain_table(kept), per_task)
    failures = failure_table(failure_rows(kept))
    if failures:
        text += ("\n" if text else "") + ("Why episodes failed (failure classes, `maniskill_dda/evaluation/"
                                          "taxonomy.py`; main failure: the most frequent):\n\n") + failures
    return text


def summary_rows(results: Sequence[dict]) -> list[dict]:
    """One row per (suite, policy) of validated results: ``suite``, ``policy``, ``tasks`` (their count),
    ``mean`` (the per-task success averaged, with ``ci95`` over all episodes pooled) and the ``worst``
    task with its ``worst_success`` (ties: the first alphabetically) and ``worst_failure``, its main
    failure class (None when its episodes carry no failure classes, or none failed). Chained (CALVIN) results give rows
    with ``chains`` and ``length`` instead of ``tasks``: ``mean`` is then the average number of
    instructions completed per chain, ``worst`` the subtask done least often (``worst_done`` of
    ``worst_given``). Suites come in order of task count, chained ones last; within a suite the
    best mean first (ties: by policy)."""
    from maniskill_dda.evaluation.statistics import chain_metrics

    kept = [r for r in results if r["episodes"]]
    failure_of = {(f["policy"], f["task"]): f["main_failure"] for f in failure_rows(kept)}
    by_key: dict[tuple[str, str], dict[str, dict]] = {}
    for r in table_rows(kept):
        by_key.setdefault((r["policy"], r["suite"]), {})[r["task"]] = r
    out = []
    for (label, suite), cells in by_key.items():
        mean = cells.pop("mean")
        worst = min((cells[t] for t in sorted(cells)), key=lambda t: t["success"])
        out.append({"suite": suite, "policy": label, "tasks": len(cells), "mean": mean["success"],
                    "ci95": mean["ci95"], "worst": worst["task"], "worst_success": worst["success"],
                    "worst_failure": failure_of.get((label, worst["task"]))})
    out.sort(key=lambda r: (r["tasks"], r["suite"], -r["mean"], r["policy"]))
    chained: dict[tuple[str, str], list[dict]] = {}
    for res, _, eps in _chained_episodes(kept):
        chained.setdefault((result_suite(res), policy_label(res)), []).extend(eps)
    chain_out = []
    for (suite, label), eps in chained.items():
        m = chain_metrics(eps)
        worst = m["worst_subtask"]
        w = m["subtasks"].get(worst, {})
        chain_out.append({"suite": suite, "policy": label, "chains": m["chains"], "length": m["length"],
                          "mean": m["avg_len"], "worst": worst, "worst_done": w.get("successes"),
                          "worst_given": w.get("attempts")})
    chain_out.sort(key=lambda r: (r["suite"], -r["mean"], r["policy"]))
    return out + chain_out


def summary_table(results: Sequence[dict]) -> str:
    """The landing README's table (:func:`summary_rows`): per suite and policy, the mean success
    (95% Wilson interval) and the worst task with its success and, where recorded, its main failure
    class in brackets; for chained suites the average
    chain length and the worst subtask. Empty without results."""
    rows = summary_rows(results)
    if not rows:
        return ""
    lines = ["| suite | policy | tasks | mean success % (95% interval) | worst task |",
             "| --- | --- | ---: | ---: | --- |"]
    for r in rows:
        if "chains" in r:
            worst = f"{r['worst']} {r['worst_done']}/{r['worst_given']}" if r["worst"] else ""
            lines.append(f"| `{r['suite']}` | {r['policy']} | {r['chains']} chains of {r['length']} "
                         f"| avg. length **{r['mean']:.2f}** of {r['length']} | {worst} |")
        else:
            lines.append(f"| `{r['suite']}` | {r['policy']} | {r['tasks']} | **{100 * r['mean']:.1f}** "
                         f"({100 * r['ci95'][0]:.1f}-{100 * r['ci95'][1]:.1f}) "
                         f"| {short_task(r['worst'])} {100 * r['worst_success']:.1f}"
                         + (f" ({r['worst_failure']})" if r.get("worst_failure") else "") + " |")
    return "\n".join(lines) + "\n"


#: the landing README's summary block (:func:`summary_table`)
SUMMARY_START = ("<!-- summary:start (generated by `mdda report --results leaderboard/results --readme README.md`; "
                 "do not edit) -->")
SUMMARY_END = "<!-- summary:end -->"
#: the tables block of leaderboard/README.md (:func:`results_text` without the per-task long table)
README_START = ("<!-- leaderboard:start (generated by `mdda report --results leaderboard/results --readme "
                "leaderboard/README.md`; do not edit) -->")
README_END = "<!-- leaderboard:end -->"
#: the comparison with the paper's figures (:func:`maniskill_dda.paper_figures.paper_comparison`)
PAPER_START = ("<!-- paper:start (generated by `mdda report --results leaderboard/results --paper "
               "leaderboard/paper_figures.toml --readme leaderboard/README.md`; do not edit) -->")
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
    series = list(dict.fromkeys((r["policy"], r.get("suite")) for r in rows))
    several = {p for p, _ in series if sum(q == p for q, _ in series) > 1}  # a policy shown on several suites
    tasks = sorted({r["task"] for r in rows if r["task"] != "mean"}) + ["mean"]
    by_key = {(r["policy"], r.get("suite"), r["task"]): r for r in rows}
    width = 0.8 / len(series)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(tasks) + 2), 4.0))
    for i, (pol, suite) in enumerate(series):
        xs, ys, errs = [], [], [[], []]
        for j, task in enumerate(tasks):
            r = by_key.get((pol, suite, task))
            if r is None:
                continue
            xs.append(j - 0.4 + width * (i + 0.5))
            ys.append(100 * r["success"])
            errs[0].append(100 * max(r["success"] - r["ci95"][0], 0.0))
            errs[1].append(100 * max(r["ci95"][1] - r["success"], 0.0))
        ax.bar(xs, ys, width, yerr=errs, capsize=3, label=f"{pol} ({suite})" if pol in several else pol)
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


def readme_blocks(results: Sequence[dict], comparison: str | None = None) -> list[tuple[str, str, str]]:
    """(start marker, end marker, text) of every block a README can hold: the summary, the tables
    without the per-task long table, and, when `comparison` is given, the paper block."""
    blocks = [(SUMMARY_START, SUMMARY_END, summary_table(results)),
              (README_START, README_END, results_text(results, per_task=False))]
    if comparison is not None:
        blocks.append((PAPER_START, PAPER_END, comparison))
    return blocks


def spliced_readme(readme: str | os.PathLike, blocks: Sequence[tuple[str, str, str]]) -> str:
    """The text of `readme` with every block of `blocks` whose start marker it has filled in; a
    ValueError when the file is missing or holds none of them."""
    readme = Path(readme)
    if not readme.is_file():
        raise ValueError(f"README not found: {readme}")
    text = original = readme.read_text()
    for start, end, block in blocks:
        if start in original:
            text = splice_readme(text, block, start, end)
    if not any(start in original for start, _, _ in blocks):
        raise ValueError(f"{readme} has no generated block: add the lines {SUMMARY_START} and {SUMMARY_END} "
                         f"(the summary) or {README_START} and {README_END} (the tables) where they should go")
    return text


def report(paths: Iterable[str | os.PathLike], out: str | os.PathLike | None = None,
           readme: str | os.PathLike | Sequence[str | os.PathLike] | None = None,
           plot: str | os.PathLike | None = None, paper: str | os.PathLike | None = None) -> str:
    """Validate every result and build the tables (policies x tasks, then one row per policy
    and task with the std over runs); optionally write it to `out`, fill the generated blocks of
    `readme` (one README or several: :func:`spliced_readme`), and draw a bar chart to `plot`. With
    `paper` (a figures file, see :mod:`maniskill_dda.paper_figures`) the per-task comparison with
    the published numbers follows, in `out` and in a README's paper block.

    Returns the markdown. Every write is atomic; a README keeps everything outside its
    generated blocks.
    """
    results = [validate_result(f) for f in find_results(paths)]
    if not any(r["episodes"] for r in results):
        raise ValueError("the result files hold no episodes yet")
    readmes = [] if readme is None else [readme] if isinstance(readme, (str, os.PathLike)) else list(readme)
    rows = table_rows([r for r in results if r["episodes"]])
    text = results_text(results)
    comparison = None
    if paper is not None:
        from maniskill_dda.paper_figures import load_paper_figures, paper_comparison

        comparison = paper_comparison(results, load_paper_figures(paper)) or "No result matches the figures.\n"
    blocks = readme_blocks(results, comparison) if readmes else []
    spliced = [(Path(path), spliced_readme(path, blocks)) for path in readmes]  # a bad README fails before any write
    if plot is not None:
        plot_success(rows, plot)
    if out is not None:
        subtasks = subtask_table(results)
        if subtasks:
            subtasks = "\nChained instructions per subtask (done/given):\n\n" + subtasks
        write_text_atomic(Path(out), text + subtasks + ("\n" + comparison if comparison else ""))
    for path, filled in spliced:
        write_text_atomic(path, filled)
    return text + ("\n" + comparison if comparison else "")
