"""`mdda sweep report`: tables, verdicts and a plot from a sweep's result JSONs only.

Results are grouped by configuration: the values of every sweep axis except the training
seed. Per configuration and task the success rate is pooled over seeds, with its 95% Wilson
interval; the overall rate pools every episode, and the mean and std over seeds come from
each seed's overall rate. A point that the sweep trained also shows its offline localisation:
the validation first- and later-keypose position errors of the weights evaluated, mean and
std over seeds. Each axis gets a table (its values, the other axes shown beside)
and a verdict per pair of its values whose other axes are equal: the difference in overall
success with a 95% bootstrap interval that resamples seeds, then episodes within each seed.
An arm of fewer than ``MIN_VERDICT_EPISODES`` episodes makes its verdicts "too small to decide".

A sweep still running is reported as it stands, and says so: a configuration whose results
hold fewer episodes than their settings ask for shows "N of M" episodes and its verdicts are
marked provisional; with the sweep file beside the results (``FOLDER/sweep.toml``), the points
it declares that have no result yet are listed under "Not run yet".

For the README, :func:`readme_summary` condenses a sweep to one row per configuration (overall
success, worst task, validation first-keypose error) and the verdicts against each axis' best
value; :func:`write_readme_summary` splices it between the sweep's README markers.
"""

from __future__ import annotations

import itertools
import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from maniskill_dda.evaluation import validate_result, wilson_interval
from maniskill_dda.io import atomic_output, write_text_atomic
from maniskill_dda.provenance import describe_platform
from maniskill_dda.report import failure_rows, failure_table, find_results, short_task, splice_readme
from maniskill_dda.sweeps.spec import EvalPoint, load_sweep

__all__ = ["load_sweep_results", "configurations", "bootstrap_difference", "planned_points", "sweep_report",
           "readme_markers", "readme_summary", "write_readme_summary"]

BOOTSTRAP_SAMPLES = 2000
#: the fewest episodes an arm (a configuration, every task and seed pooled) needs for its verdicts to decide
MIN_VERDICT_EPISODES = 20


def load_sweep_results(folder: str | os.PathLike, points: Sequence[EvalPoint] = (),
                       sweep: str = "") -> list[dict]:
    """The validated results of a sweep folder (``OUT/results``) that carry a ``sweep`` record.

    A result still being written has no record yet; one named after one of ``points`` (the
    points of the sweep file named ``sweep``) is taken with that point's record.
    """
    folder = Path(folder)
    where = folder / "results" if (folder / "results").is_dir() else folder
    by_name = {p.name: p for p in points}
    results = []
    for f in find_results([where]):
        r = validate_result(f)
        if "sweep" not in r and f.stem in by_name:
            r = {**r, "sweep": by_name[f.stem].record(sweep)}
        if "sweep" in r and r["episodes"]:
            results.append(r)
    if not results:
        raise ValueError(f"no sweep results with episodes under {where}; run `mdda sweep run` first")
    return results


def _key(values: dict[str, Any]) -> str:
    return json.dumps(values, sort_keys=True)


def configurations(results: Sequence[dict]) -> list[dict]:
    """One entry per configuration: axis values, per-seed outcomes per task, pooled rates and intervals."""
    groups: dict[str, dict] = {}
    for res in results:
        point = dict(res["sweep"]["point"])
        seed = point.pop("seed", None)
        g = groups.setdefault(_key(point), {"axes": point, "seeds": {}, "planned_episodes": 0, "validation": {}})
        g["planned_episodes"] += len(res["settings"]["tasks"]) * int(res["settings"]["episodes"])
        if res["sweep"].get("validation"):
            g["validation"][seed] = res["sweep"]["validation"]
        per_task = g["seeds"].setdefault(seed, {})
        for ep in res["episodes"]:
            per_task.setdefault(ep["task"], []).append(bool(ep["success"]))
    out = []
    for g in groups.values():
        tasks = sorted({t for per in g["seeds"].values() for t in per})
        task_rows = {}
        for t in tasks:
            outcomes = [o for per in g["seeds"].values() for o in per.get(t, [])]
            k, n = sum(outcomes), len(outcomes)
            task_rows[t] = {"success": k / n, "ci95": wilson_interval(k, n), "episodes": n}
        every = [o for per in g["seeds"].values() for outs in per.values() for o in outs]
        seed_rates = [float(np.mean([o for outs in per.values() for o in outs])) for per in g["seeds"].values()]
        out.append({**g, "tasks": task_rows, "success": float(np.mean(every)),
                    "ci95": wilson_interval(sum(every), len(every)), "episodes": len(every),
                    "seed_mean": float(np.mean(seed_rates)),
                    "seed_std": float(np.std(seed_rates, ddof=1)) if len(seed_rates) > 1 else None})
    return out


def planned_points(spec_path: str | os.PathLike) -> tuple[str, list[EvalPoint]]:
    """The sweep's name and every evaluation point its file declares."""
    spec = load_sweep(spec_path)
    return spec.name, spec.eval_points(spec.train_points(), spec.eval_tasks())


def _seeds(c: dict) -> str:
    n, planned = len(c["seeds"]), c.get("planned_seeds", 0)
    return str(n) if n >= planned else f"{n} of {planned}"


def _episodes(c: dict) -> str:
    n, planned = c["episodes"], c["planned_episodes"]
    return str(n) if n >= planned else f"{n} of {planned}"


def _label(values: dict[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in values.items()) or "base"


def _point_label(result: dict) -> str:
    """A result's sweep point without its training seed: the row label its seeds share."""
    return _label({k: v for k, v in result["sweep"]["point"].items() if k != "seed"})


def bootstrap_difference(a: dict, b: dict, samples: int = BOOTSTRAP_SAMPLES,
                         seed: int = 0) -> tuple[float, float, float]:
    """Overall success of configuration ``a`` minus ``b``, with a 95% hierarchical bootstrap interval.

    Each draw resamples the training seeds of each configuration with replacement, then the
    episodes of each drawn seed with replacement; deterministic for a given ``seed``.
    """
    rng = np.random.default_rng(seed)

    def per_seed(cfg: dict) -> list[np.ndarray]:
        return [np.array([o for outs in per.values() for o in outs], dtype=float) for per in cfg["seeds"].values()]

    sa, sb = per_seed(a), per_seed(b)

    def draw(seeds: list[np.ndarray]) -> float:
        picked = rng.integers(0, len(seeds), size=len(seeds))
        return float(np.mean(np.concatenate([rng.choice(seeds[i], size=len(seeds[i])) for i in picked])))

    diffs = np.array([draw(sa) - draw(sb) for _ in range(samples)])
    point = float(np.mean(np.concatenate(sa)) - np.mean(np.concatenate(sb)))
    lo, hi = np.percentile(diffs, [2.5, 97.5])
    return point, float(lo), float(hi)


def _fmt(x: float) -> str:
    return f"{100 * x:.1f}"


def _order(value: Any) -> tuple:
    """Sort key of an axis value: numbers by value (0.0 < 0.01 < 0.03), before text, which sorts with its
    digit runs as numbers (ddim-2 < ddim-10 < ddpm-100)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (0, float(value), ())
    parts = re.split(r"(\d+)", str(value))
    return (1, 0.0, tuple((0, int(p), "") if p.isdigit() else (1, 0, p) for p in parts))


VALIDATION_COLUMNS = (("val/first_position_error_cm", "val. first keypose (cm)"),
                      ("val/later_position_error_cm", "val. later keyposes (cm)"))


def _mean_std(values: list[float]) -> str:
    if not values:
        return "-"
    std = f" ± {np.std(values, ddof=1):.1f}" if len(values) > 1 else ""
    return f"{np.mean(values):.1f}{std}"


def _validation_columns(configs: list[dict]) -> list[tuple[str, str]]:
    """The validation columns (key, header) that at least one configuration has values for."""
    return [(k, h) for k, h in VALIDATION_COLUMNS if any(k in v for c in configs for v in c["validation"].values())]


def _success_cells(c: dict) -> list[str]:
    """A configuration's overall success (with its Wilson interval) and its mean ± std over seeds."""
    std = "" if c["seed_std"] is None else f" ± {_fmt(c['seed_std'])}"
    return [f"**{_fmt(c['success'])}** ({_fmt(c['ci95'][0])}-{_fmt(c['ci95'][1])})", f"{_fmt(c['seed_mean'])}{std}"]


def _validation_cell(c: dict, key: str) -> str:
    return _mean_std([v[key] for v in c["validation"].values() if key in v])


def _axis_table(configs: list[dict], axis: str, tasks: list[str]) -> str:
    others = sorted({k for c in configs for k in c["axes"] if k != axis})
    val_cols = _validation_columns(configs)
    head = f"| {axis} | " + "".join(f"{o} | " for o in others) + "".join(f"{short_task(t)} | " for t in tasks) + \
        "overall (95% Wilson) | mean ± std over seeds | " + "".join(f"{h} | " for _, h in val_cols) + \
        "seeds | episodes |"
    lines = [head, "| --- |" + " --- |" * len(others) + " ---: |" * (len(tasks) + len(val_cols) + 4)]
    for c in sorted(configs, key=lambda c: ([_order(c["axes"].get(o)) for o in others], _order(c["axes"].get(axis)))):
        cells = [f"{c['axes'].get(axis)}", *(str(c["axes"].get(o)) for o in others)]
        for t in tasks:
            r = c["tasks"].get(t)
            cells.append("-" if r is None else f"{_fmt(r['success'])} ({_fmt(r['ci95'][0])}-{_fmt(r['ci95'][1])})")
        cells += _success_cells(c)
        cells += [_validation_cell(c, k) for k, _ in val_cols]
        cells += [_seeds(c), _episodes(c)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _groups_by_rest(configs: list[dict], axis: str) -> list[tuple[str, list[dict]]]:
    """The configurations that set ``axis``, grouped by their other axes' values (comparable ones together)."""
    by_rest: dict[str, list[dict]] = {}
    for c in configs:
        if axis in c["axes"]:
            by_rest.setdefault(_key({k: v for k, v in c["axes"].items() if k != axis}), []).append(c)
    return sorted(((rest, sorted(group, key=lambda c: _order(c["axes"][axis]))) for rest, group in by_rest.items()),
                  key=lambda kv: [_order(v) for v in json.loads(kv[0]).values()])


def _verdict(a: dict, b: dict, axis: str, rest: str) -> str:
    """One verdict line: overall success of ``a`` minus ``b`` with its bootstrap interval and any caveat.

    An arm with fewer than `MIN_VERDICT_EPISODES` episodes decides nothing: the line gives the
    interval but says that the comparison is too small to decide."""
    d, lo, hi = bootstrap_difference(a, b)
    small = [c for c in (a, b) if c["episodes"] < MIN_VERDICT_EPISODES]
    if small:
        counts = [f"{c['axes'][axis]} has {c['episodes']} episode{'s' * (c['episodes'] != 1)}" for c in small]
        word = (f"too small to decide ({', '.join(counts)}; a verdict needs at least {MIN_VERDICT_EPISODES} "
                "per arm: evaluate more episodes)")
    elif lo > 0:
        word = f"**{a['axes'][axis]}** is better"
    elif hi < 0:
        word = f"**{b['axes'][axis]}** is better"
    else:
        word = "no clear difference (the interval contains 0)"
    ctx = "" if rest == "{}" else f" (with {', '.join(f'{k}={v}' for k, v in json.loads(rest).items())})"
    short = [f"{c['axes'][axis]} has {_episodes(c)} episodes" for c in (a, b)
             if c["episodes"] < c["planned_episodes"]]
    short += [f"{c['axes'][axis]} has {_seeds(c)} training seeds" for c in (a, b)
              if len(c["seeds"]) < c.get("planned_seeds", 0)]
    caveat = "" if not short else " Provisional: " + "; ".join(short) + "."
    return (f"- {axis}: {a['axes'][axis]} - {b['axes'][axis]}{ctx}: {100 * d:+.1f} points, "
            f"95% bootstrap interval [{100 * lo:+.1f}, {100 * hi:+.1f}] over seeds and episodes: {word}.{caveat}")


def _verdicts(configs: list[dict], axis: str) -> list[str]:
    return [_verdict(a, b, axis, rest) for rest, group in _groups_by_rest(configs, axis)
            for a, b in itertools.combinations(group, 2)]


def plot_configurations(configs: list[dict], out: str | os.PathLike, title: str) -> Path:
    """Overall success per configuration with its Wilson interval and each seed's rate as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    labels = [_label(c["axes"]) for c in configs]
    fig, ax = plt.subplots(figsize=(max(4.0, 1.2 * len(configs) + 2), 3.6))
    x = np.arange(len(configs))
    rates = np.array([c["success"] for c in configs])
    err = np.array([[c["success"] - c["ci95"][0], c["ci95"][1] - c["success"]] for c in configs]).T
    ax.bar(x, 100 * rates, yerr=100 * err, capsize=4, color="#4c72b0", alpha=0.8)
    for i, c in enumerate(configs):
        seed_rates = [np.mean([o for outs in per.values() for o in outs]) for per in c["seeds"].values()]
        ax.scatter(np.full(len(seed_rates), i), 100 * np.array(seed_rates), color="black", s=12, zorder=3)
    ax.set_xticks(x, labels, rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success % (95% Wilson; dots: seeds)")
    ax.set_ylim(0, 100)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    try:
        with atomic_output(out) as tmp:
            fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".") or "png",
                        metadata={"Software": None} if out.suffix == ".png" else None)
    finally:
        plt.close(fig)
    return out


def _sweep(folder: Path) -> tuple[str, list[dict], list[dict], list[EvalPoint], list[str], list[str]]:
    """A sweep folder's name, results, configurations (with their planned seeds), planned points,
    tasks and axes."""
    sweep, planned = planned_points(folder / "sweep.toml") if (folder / "sweep.toml").is_file() else ("", [])
    results = load_sweep_results(folder, planned, sweep)
    configs = configurations(results)
    for c in configs:  # seeds the sweep file plans for this configuration, evaluated or not
        c["planned_seeds"] = len({p.point().get("seed") for p in planned
                                  if {k: v for k, v in p.point().items() if k != "seed"} == c["axes"]})
    tasks = sorted({t for c in configs for t in c["tasks"]})
    axes = list(dict.fromkeys(k for c in configs for k in c["axes"]))
    return results[0]["sweep"]["sweep"], results, configs, planned, tasks, axes


def _varied(configs: list[dict], axes: list[str]) -> tuple[dict[str, Any], list[str]]:
    """The axes with one value across the sweep (and that value), and the axes that vary."""
    fixed = {a: configs[0]["axes"][a] for a in axes
             if len({json.dumps(c["axes"].get(a)) for c in configs}) == 1}
    return fixed, [a for a in axes if a not in fixed]


def sweep_report(folder: str | os.PathLike, out: str | os.PathLike | None = None,
                 plot: str | os.PathLike | None = None) -> str:
    """The sweep's markdown report (default: written to FOLDER/table.md and FOLDER/plot.png)."""
    folder = Path(folder)
    name, results, configs, planned, tasks, axes = _sweep(folder)
    train = results[0]["sweep"].get("train")
    lines = [f"# Sweep `{name}`", ""]
    if train is not None:
        lines.append(f"Training: policy `{train['policy']}`, preset `{train['preset']}`, {train['steps']} steps per "
                     f"run, data {', '.join(Path(d).name for d in train['data'])}.")
    ev = results[0]["sweep"]["eval"]
    what = " of each point's best weights (its lowest validation error)" if train is not None else \
        f" of checkpoint `{results[0]['sweep']['checkpoint']}`" if results[0]["sweep"].get("checkpoint") else ""
    lines += [f"Evaluation{what}: {ev['episodes']} held-out episodes per task and point, evaluation seed "
              f"{ev['seed']}.", ""]
    platforms = sorted({json.dumps(r["provenance"].get("platform"), sort_keys=True) for r in results})
    if platforms != ["null"]:
        records = [json.loads(p) for p in platforms]
        fields = "CPU, torch kernels, renderer" if any((r or {}).get("torch_cpu_capability") for r in records) \
            else "CPU, renderer"
        lines += [f"Platform ({fields}): " + "; ".join(describe_platform(r) for r in records) + ".", ""]
    fixed, varied = _varied(configs, axes)
    if fixed:
        lines += ["Fixed across the sweep: " + ", ".join(f"{a} = {v}" for a, v in fixed.items()) + ".", ""]
    for axis in varied or ["(none)"]:
        lines += [f"## {axis}", "", _axis_table(configs, axis, tasks)]
        lines += _verdicts(configs, axis) or ["- one value only: nothing to compare."]
        lines.append("")
    failures = failure_table(failure_rows(results, label=_point_label), header="point")
    if failures:
        lines += ["## Why episodes failed", "", "Failure classes of the failed episodes, training seeds pooled "
                  "(`maniskill_dda/evaluation/taxonomy.py`; referent accuracy: the share of predictions at which "
                  "the named object matters that go to it):", "", failures]
    done = {_key(r["sweep"]["point"]) for r in results}
    missing = [p.point() for p in planned if _key(p.point()) not in done]
    if missing:
        verb = "has" if len(missing) == 1 else "have"
        lines += ["## Not run yet", "", f"{len(missing)} of the {len(planned)} points of `sweep.toml` {verb} "
                  "no result yet:", "", *(f"- {_label(p)}" for p in missing), ""]
    text = "\n".join(lines)
    write_text_atomic(Path(out) if out is not None else folder / "table.md", text)
    configs = sorted(configs, key=lambda c: [_order(c["axes"].get(a)) for a in axes])
    plot_configurations(configs, Path(plot) if plot is not None else folder / "plot.png", f"sweep {name}")
    return text


def readme_markers(name: str) -> tuple[str, str]:
    """The two README lines between which ``mdda sweep report --readme`` writes sweep ``name``'s summary."""
    return (f"<!-- sweep:{name}:start (generated by `mdda sweep report FOLDER --readme README.md`; do not edit) -->",
            f"<!-- sweep:{name}:end -->")


def _worst_task(c: dict) -> str:
    worst = min(sorted(c["tasks"]), key=lambda t: c["tasks"][t]["success"])
    return f"{short_task(worst)} {_fmt(c['tasks'][worst]['success'])}"


def readme_summary(folder: str | os.PathLike, readme: str | os.PathLike) -> tuple[str, str]:
    """The name of the sweep in FOLDER and its short summary for a README.

    Per configuration: the overall success (95% Wilson), its mean and std over seeds, the worst
    task and the validation first-keypose error; then the bootstrap verdict of every other value
    of each axis against its best value (the same line as in ``table.md``, which is linked
    relative to ``readme``)."""
    folder = Path(folder)
    name, results, configs, _, _, axes = _sweep(folder)
    fixed, varied = _varied(configs, axes)
    train, ev = results[0]["sweep"].get("train"), results[0]["sweep"]["eval"]
    what = f"`{train['policy']}`, preset `{train['preset']}`, {train['steps']} training steps per run" \
        if train is not None else f"checkpoint `{results[0]['sweep'].get('checkpoint')}`"
    link = Path(os.path.relpath(folder.resolve() / "table.md", Path(readme).resolve().parent)).as_posix()
    lines = [f"**Sweep `{name}`**: {what}; {ev['episodes']} held-out episodes per task and point"
             + ("; fixed: " + ", ".join(f"{a} = {v}" for a, v in fixed.items()) if fixed else "")
             + f". Full table: [{link}]({link}).", ""]
    val_cols = _validation_columns(configs)[:1]  # the first keypose only: where a policy finds the object
    for axis in varied or axes[:1]:
        others = [a for a in varied if a != axis]
        lines += [f"| {axis} | " + "".join(f"{o} | " for o in others) + "overall (95% Wilson) | mean ± std over seeds"
                  " | worst task | " + "".join(f"{h} | " for _, h in val_cols) + "seeds |",
                  "| --- |" + " --- |" * len(others) + " ---: | ---: | --- |" + " ---: |" * (1 + len(val_cols))]
        for _, group in _groups_by_rest(configs, axis):
            for c in group:
                cells = [str(c["axes"][axis]), *(str(c["axes"].get(o)) for o in others), *_success_cells(c),
                         _worst_task(c), *(_validation_cell(c, k) for k, _ in val_cols), _seeds(c)]
                lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
        for rest, group in _groups_by_rest(configs, axis):
            best = max(group, key=lambda c: c["success"])
            # in the group's order, so that each line is the very line of table.md for that pair
            lines += [_verdict(*sorted((best, c), key=group.index), axis, rest) for c in group if c is not best]
        lines.append("")
    return name, "\n".join(lines).rstrip("\n") + "\n"


def write_readme_summary(folder: str | os.PathLike, readme: str | os.PathLike) -> str:
    """Replace sweep FOLDER's block in ``readme`` (between :func:`readme_markers`) by :func:`readme_summary`;
    atomic. Returns the summary."""
    readme = Path(readme)
    name, summary = readme_summary(folder, readme)
    write_text_atomic(readme, splice_readme(readme.read_text(), summary, *readme_markers(name)))
    return summary
