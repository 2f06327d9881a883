"""`mdda sweep run`: train and evaluate every point of a sweep file that is not done yet.

Layout of the output folder ``OUT``::

    OUT/sweep.toml            the sweep file, as run (a rerun must use the same file)
    OUT/data/                 a suite's collected demos and its training set, when the file names a suite
    OUT/runs/<point>/         one training run per training point (``last/``, ``best/``, ``sweep_point.json``)
    OUT/results/<point>.json  one result JSON per evaluation point, with its ``sweep`` record
    OUT/status.json           what each invocation did, the failures and the wall time

A training point is done when its run folder holds ``sweep_point.json``; one interrupted
mid-training resumes exactly from ``last/`` (``mdda train --resume``). An evaluation point
is done when its result holds every (task, episode); a partial one resumes per episode.
Rerunning a finished sweep therefore does no work.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from maniskill_dda.io import exclusive_folder_lock, read_json, read_toml, write_json_atomic, write_text_atomic
from maniskill_dda.sweeps.executors import BACKENDS, describe, run_local, run_ray
from maniskill_dda.sweeps.spec import EvalPoint, SweepSpec, TrainPoint, load_sweep, parse_sampler

__all__ = ["run_sweep", "pending_jobs"]


def _prepare_data(spec: SweepSpec, out: Path, data: tuple[str, ...] | None = None,
                  jobs: int = 1) -> tuple[str, ...] | None:
    """A suite's training set (collected and built once, resumably); None when the file lists data.

    ``data`` (``--data``) replaces both: existing training sets or demo folders to train on.
    ``jobs`` collects that many tasks of the suite at once (the sweep's ``--jobs``).
    """
    if data is not None:
        missing = [d for d in data if not Path(d).exists()]
        if missing:
            raise ValueError(f"--data path(s) not found: {missing}")
        return tuple(str(Path(d).expanduser().resolve()) for d in data)
    if spec.train is None or "suite" not in spec.train:
        return None
    from maniskill_dda.data.collect import collect_suite
    from maniskill_dda.data.training_set import build_training_set
    from maniskill_dda.tasks import get_suite

    suite, n = spec.train["suite"], int(spec.train.get("demos_per_task", get_suite(spec.train["suite"]).demos_per_task))
    demos = out / "data" / f"{suite}-{n}"
    built = out / "data" / f"{suite}-{n}.h5"
    if not built.is_file():
        collect_suite(suite, demos, episodes=n, jobs=jobs)
        build_training_set([demos / t for t in get_suite(suite).tasks], built, progress=False)
    return (str(built),)


def _train_job(p: TrainPoint, out: Path) -> dict[str, Any]:
    return {"kind": "train", "name": p.name, "run_dir": str(out / "runs" / p.name), "policy": p.policy,
            "preset": p.preset, "data": list(p.data), "steps": p.steps, "seed": p.seed, "overrides": p.overrides,
            "point": {**p.axes, "seed": p.seed}, "config": p.config()}


def _trained(p: TrainPoint, out: Path) -> bool:
    marker = out / "runs" / p.name / "sweep_point.json"
    return marker.is_file() and read_json(marker, "sweep point").get("config") == p.config()


def _recorded_data(out: Path) -> tuple[str, ...] | None:
    """The training data the sweep's finished runs were trained on (None: no runs, or runs on different
    data): a point's name depends on its data, so evaluating the runs again plans on the same paths,
    whether or not those files are still on this machine."""
    seen = {tuple(read_json(m, "sweep point")["config"]["data"]) for m in (out / "runs").glob("*/sweep_point.json")}
    return seen.pop() if len(seen) == 1 else None


def _eval_job(spec: SweepSpec, p: EvalPoint, out: Path) -> dict[str, Any]:
    sampler, steps = parse_sampler(p.sampler)
    checkpoint = str(out / "runs" / p.train.name / "best") if p.train is not None else \
        (os.path.expanduser(p.checkpoint) if p.checkpoint else None)
    return {"kind": "eval", "name": p.name, "out": str(out / "results" / f"{p.name}.json"), "checkpoint": checkpoint,
            "policy": p.policy, "preset": p.preset, "tasks": list(p.tasks), "episodes": p.episodes, "seed": p.seed,
            "sampler": sampler, "sampler_steps": steps, "depth_noise": p.depth_noise, "point": p.point(),
            "record": p.record(spec.name)}


def _evaluated(job: dict[str, Any]) -> bool:
    path = Path(job["out"])
    if not path.is_file():
        return False
    data = read_json(path, "evaluation result")
    done = {(e["task"], e["seed"]) for e in data.get("episodes", [])}
    return "sweep" in data and len(done) >= len(job["tasks"]) * job["episodes"] and \
        {t for t, _ in done} >= set(job["tasks"])


def pending_jobs(spec: SweepSpec, out: Path, data: tuple[str, ...] | None = None,
                 everything: bool = False) -> tuple[list, list, list]:
    """(training jobs to run, evaluation jobs to run, evaluation jobs waiting on those trainings);
    ``everything`` lists the evaluations that have a complete result too."""
    train_points = spec.train_points(data)
    tasks = spec.eval_tasks()
    train_jobs = [_train_job(p, out) for p in train_points if not _trained(p, out)]
    waiting = {j["name"] for j in train_jobs}
    ready, blocked = [], []
    for p in spec.eval_points(train_points, tasks):
        job = _eval_job(spec, p, out)
        if not everything and _evaluated(job):
            continue
        (blocked if p.train is not None and p.train.name in waiting else ready).append(job)
    return train_jobs, ready, blocked


def _check_same_sweep(spec_path: Path, out: Path) -> None:
    copy = out / "sweep.toml"
    text = spec_path.read_text()
    if copy.is_file() and copy.read_text() != text:
        raise ValueError(f"{out} holds another sweep file (see {copy}); run it into a new --out, "
                         "or copy the changed file over it if the change is meant")
    write_text_atomic(copy, text)
    _copy_suite_files(spec_path, out)


def _copy_suite_files(spec_path: Path, out: Path) -> None:
    """Copy the suite files the sweep names by a relative path next to ``OUT/sweep.toml``, at the same relative
    paths, so that `mdda sweep report OUT` (which reads the copy) finds them; a relative path that leaves the
    sweep file's folder is a ValueError (use an absolute path or a file below the sweep file)."""
    raw = read_toml(spec_path, "sweep file")
    for section in ("train", "eval"):
        value = (raw.get(section) or {}).get("suite")
        if not isinstance(value, str) or not value.endswith(".toml") or Path(value).is_absolute():
            continue
        destination = (out / value).resolve()
        if not destination.is_relative_to(out.resolve()):
            raise ValueError(f"{spec_path}: [{section}] suite = {value!r} leaves the sweep file's folder; give an "
                             "absolute path or put the suite file below the sweep file")
        destination.parent.mkdir(parents=True, exist_ok=True)
        write_text_atomic(destination, (spec_path.parent / value).read_text())


def run_sweep(spec_path: str | os.PathLike, out: str | os.PathLike, jobs: int = 1, backend: str = "local",
              address: str | None = None, gpus_per_job: float = 0.0, dry_run: bool = False,
              data: tuple[str, ...] | None = None, evaluate_only: bool = False,
              reevaluate: bool = False) -> dict[str, Any]:
    """Run what is missing of the sweep at ``spec_path`` into ``out``; returns this invocation's status.

    ``data`` replaces the file's training data (e.g. a training set already built for its suite).
    ``evaluate_only`` runs only the evaluations whose training point has finished; the status lists
    the evaluations left waiting for their training under ``waiting_for_training``.
    ``reevaluate`` evaluates every evaluation point again with today's code, from the trained
    points' weights (or the file's checkpoint), and trains nothing (it implies ``evaluate_only``);
    each previous result is put back if its new evaluation fails
    (:mod:`maniskill_dda.sweeps.set_aside`).
    """
    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {BACKENDS}, got '{backend}'")
    spec_path, out = Path(spec_path), Path(out)
    spec = load_sweep(spec_path)
    t0 = time.perf_counter()
    evaluate_only = evaluate_only or reevaluate
    if reevaluate and data is None:
        data = _recorded_data(out)
    planned = tuple(data) if data is not None else _planned_data(spec, out)
    if dry_run:
        train_jobs, ready, blocked = pending_jobs(spec, out, planned, everything=reevaluate)
        if evaluate_only:
            train_jobs, blocked = [], []
        print(describe([*train_jobs, *ready, *blocked]) or "nothing to do")
        return {"train": len(train_jobs), "eval": len(ready) + len(blocked), "failed": []}
    with exclusive_folder_lock(out, "sweep folder"):
        if not reevaluate:
            return _run_unlocked(spec, spec_path, out, jobs, backend, address, gpus_per_job, data, t0, evaluate_only)
        from maniskill_dda.sweeps.set_aside import set_aside, settle

        _, ready, _ = pending_jobs(spec, out, planned, everything=True)
        waiting = set_aside(Path(j["out"]) for j in ready)
        entry = {"failed": [], "jobs_run": 0}
        try:
            entry = _run_unlocked(spec, spec_path, out, jobs, backend, address, gpus_per_job, data, t0, True)
        finally:
            failed = {f["name"] for f in entry["failed"]}
            evaluated = {Path(j["out"]).stem for j in ready if j["name"] not in failed and _evaluated(j)}
            settle(waiting, evaluated, {Path(j["out"]).stem for j in ready})
        return entry


def _run_unlocked(spec: SweepSpec, spec_path: Path, out: Path, jobs: int, backend: str, address: str | None,
                  gpus_per_job: float, data: tuple[str, ...] | None, t0: float,
                  evaluate_only: bool = False) -> dict[str, Any]:
    _check_same_sweep(spec_path, out)
    planned = _planned_data(spec, out) if data is None else None
    if evaluate_only:  # no training will run: evaluation needs no demos, so none are collected or checked
        data = planned if data is None else tuple(data)
    elif planned is not None and not pending_jobs(spec, out, planned)[0]:
        data = planned
    else:
        data = _prepare_data(spec, out, data, jobs)
    train_jobs, ready, blocked = pending_jobs(spec, out, data)
    waiting = [j["name"] for j in blocked] if evaluate_only else []
    if evaluate_only:
        train_jobs, blocked = [], []

    def execute(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
        def done(rec: dict[str, Any]) -> None:
            state = "done" if rec["ok"] else "FAILED"
            print(f"[sweep {spec.name}] {rec['kind']} {rec['name']}: {state} in {rec['seconds']:.0f} s", flush=True)

        if backend == "ray":
            return run_ray(batch, address=address, gpus_per_job=gpus_per_job, done=done)
        return run_local(batch, workers=jobs, done=done)

    records = execute(train_jobs)
    failed_train = {r["name"] for r in records if not r["ok"]}
    # An evaluation waits for its training point; one whose training failed is skipped and reported.
    runnable = ready + [j for j in blocked if Path(j["checkpoint"]).parent.name not in failed_train]
    skipped = [j["name"] for j in blocked if Path(j["checkpoint"]).parent.name in failed_train]
    records += execute(runnable)
    return _update_status(out, spec, records, skipped, time.perf_counter() - t0, backend, waiting)


def _planned_data(spec: SweepSpec, out: Path) -> tuple[str, ...] | None:
    if spec.train is None or "suite" not in spec.train:
        return None
    from maniskill_dda.tasks import get_suite

    suite = spec.train["suite"]
    n = int(spec.train.get("demos_per_task", get_suite(suite).demos_per_task))
    return (str(out / "data" / f"{suite}-{n}.h5"),)


def _update_status(out: Path, spec: SweepSpec, records: list[dict[str, Any]], skipped: list[str],
                   seconds: float, backend: str, waiting: list[str] = ()) -> dict[str, Any]:
    path = out / "status.json"
    status = read_json(path, "sweep status") if path.is_file() else {"sweep": spec.name, "invocations": []}
    failed = [{"name": r["name"], "kind": r["kind"], "error": r["error"]} for r in records if not r["ok"]]
    entry = {"finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "backend": backend,
             "wall_seconds": seconds, "jobs_run": len(records), "failed": failed,
             "skipped_after_failed_training": skipped, "waiting_for_training": list(waiting),
             "job_seconds": {r["name"]: r["seconds"] for r in records}}
    status["invocations"].append(entry)
    status["wall_seconds_total"] = sum(i["wall_seconds"] for i in status["invocations"])
    write_json_atomic(path, status)
    return entry
