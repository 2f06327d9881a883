"""Where sweep jobs run: local processes (the default) or Ray tasks on a cluster.

A job is a plain dict (``kind`` "train" or "eval" plus its arguments) handed to
:func:`run_job`, the one function every backend calls, so a point gives the same result
whichever backend ran it. Each job runs in a process of its own with one torch thread; a
job that raises is returned as a failure record and the other jobs go on.

The local executor keeps its workers busy: when there are fewer jobs than workers, an
evaluation is split by task into shards that run side by side and are merged into the one
result a single process would write (`maniskill_dda.evaluation.merge`; an episode depends only
on its seed and the checkpoint, so the episodes are the same). A rerun resumes the shards.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

from maniskill_dda.workers import process_pool

__all__ = ["run_job", "run_local", "run_ray", "shard_counts", "shard_jobs", "BACKENDS"]

BACKENDS = ("local", "ray")


def run_job(job: dict[str, Any]) -> dict[str, Any]:
    """Run one sweep job in this process; returns ``{"name", "kind", "ok", "seconds", "error"}``."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import torch

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        if job["kind"] == "train":
            _train(job)
        elif job["kind"] == "eval":
            _evaluate(job)
        else:
            raise ValueError(f"unknown job kind {job['kind']!r}")
        error = None
    except Exception as e:  # noqa: BLE001  (a failed point is recorded, the sweep goes on)
        error = f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=8)}"
    return {"name": job["name"], "kind": job["kind"], "ok": error is None,
            "seconds": time.perf_counter() - t0, "error": error}


def _train(job: dict[str, Any]) -> None:
    from maniskill_dda.io import write_json_atomic
    from maniskill_dda.train import resolve_training_data, train

    run = Path(job["run_dir"])
    data = resolve_training_data([Path(p) for p in job["data"]], run)
    t0 = time.perf_counter()
    result = train(job["policy"], data, run, preset=job["preset"], steps=job["steps"],
                   resume=(run / "last" / "config.json").is_file(), seed=job["seed"],
                   overrides=job["overrides"], progress=False)
    # Written last: its presence is what marks the point as trained.
    write_json_atomic(run / "sweep_point.json", {"point": job["point"], "config": job["config"],
                                                 "step": result.step, "seconds_this_call": time.perf_counter() - t0})


def _evaluate(job: dict[str, Any]) -> None:
    from maniskill_dda.evaluation import evaluate, make_policy
    from maniskill_dda.io import read_json, write_json_atomic

    target = job["checkpoint"] if job["checkpoint"] else make_policy(job["policy"], job["preset"])
    out = Path(job["out"])
    evaluate(target, job["tasks"], job["episodes"], job["seed"], out, depth_noise=job["depth_noise"],
             sampler=job["sampler"], sampler_steps=job["sampler_steps"], env_kwargs=job.get("env_kwargs"),
             add_tasks=bool(job.get("add_tasks", False)))
    result = read_json(out, "evaluation result")
    result[job.get("record_key", "sweep")] = {**job["record"], **_training_record(job)}
    write_json_atomic(out, result)


def _training_record(job: dict[str, Any]) -> dict[str, Any]:
    """For a point trained by the sweep: the validation row of the weights evaluated (first and later
    keypose errors), so that the report can show localisation beside success from result JSONs alone."""
    from maniskill_dda.io import read_json
    from maniskill_dda.train import best_validation

    history = Path(job["checkpoint"]).parent / "validation.json" if job.get("checkpoint") else None
    if job.get("record_key", "sweep") != "sweep" or not job["record"].get("train") or history is None \
            or not history.is_file():
        return {}
    return {"validation": best_validation(read_json(history, "validation history"))}


def _report(done: Callable[[dict[str, Any]], None] | None, rec: dict[str, Any]) -> dict[str, Any]:
    if done is not None:
        done(rec)
    return rec


def shard_counts(jobs: Sequence[dict[str, Any]], workers: int) -> list[int]:
    """How many shards each job runs as, so that ``workers`` processes have work (1 = unsplit).

    Only an evaluation whose result file does not exist yet is split (a partial result resumes
    as it is), into at most one shard per task; the job with the most tasks per shard is split
    further first."""
    counts = [1] * len(jobs)
    while sum(counts) < workers:
        open_ = [i for i, j in enumerate(jobs) if j["kind"] == "eval" and counts[i] < len(j["tasks"])
                 and not Path(j["out"]).exists()]
        if not open_:
            break
        counts[max(open_, key=lambda i: len(jobs[i]["tasks"]) / counts[i])] += 1
    return counts


def shard_jobs(job: dict[str, Any], n: int) -> list[dict[str, Any]]:
    """`job` split into `n` evaluations of consecutive groups of its tasks.

    A shard's file is named by its tasks, under ``.shards/<name>/`` next to the job's result, so a
    rerun with another split starts its own shards instead of resuming one with other tasks."""
    tasks, size = list(job["tasks"]), math.ceil(len(job["tasks"]) / n)
    folder = Path(job["out"]).parent / ".shards" / job["name"]
    parts = [tasks[k:k + size] for k in range(0, len(tasks), size)]
    return [{**job, "tasks": part, "name": f"{job['name']} [{k + 1}/{len(parts)}]",
             "out": str(folder / f"{hashlib.sha256(json.dumps(part).encode()).hexdigest()[:8]}.json")}
            for k, part in enumerate(parts)]


def _merge_shards(job: dict[str, Any], shards: list[dict[str, Any]], recs: list[dict[str, Any]]) -> dict[str, Any]:
    """The job's record from its shards' records, after merging their results into the job's file."""
    from maniskill_dda.evaluation.merge import merge_results

    rec = {"name": job["name"], "kind": job["kind"], "ok": all(r["ok"] for r in recs),
           "seconds": sum(r["seconds"] for r in recs), "shards": len(shards),
           "error": "; ".join(f"{r['name']}: {r['error']}" for r in recs if not r["ok"]) or None}
    if rec["ok"]:
        try:
            merge_results([s["out"] for s in shards], job["out"])
            folder = Path(shards[0]["out"]).parent
            shutil.rmtree(folder, ignore_errors=True)
            if not any(folder.parent.iterdir()):
                folder.parent.rmdir()
        except Exception as e:  # noqa: BLE001  (the shards stay for a rerun to merge)
            rec.update(ok=False, error=f"merging the shards failed: {type(e).__name__}: {e}")
    return rec


def run_local(jobs: Sequence[dict[str, Any]], workers: int = 1,
              done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run ``jobs`` in a pool of ``workers`` fresh processes (one process per job or shard, see
    `shard_counts`); returns one record per job."""
    if workers < 1:
        raise ValueError(f"--jobs must be at least 1, got {workers}")
    if not jobs:
        return []
    units: list[tuple[int, dict[str, Any]]] = []  # (index of the job, what a process runs)
    shards: dict[int, list[dict[str, Any]]] = {}
    for i, (job, n) in enumerate(zip(jobs, shard_counts(jobs, workers), strict=True)):
        if n > 1:
            shards[i] = shard_jobs(job, n)
            units += [(i, s) for s in shards[i]]
        else:
            units.append((i, job))
    records, shard_recs = [], {i: [] for i in shards}
    with process_pool(min(workers, len(units))) as pool:
        futures = {pool.submit(run_job, unit): (i, unit) for i, unit in units}
        for fut in as_completed(futures):
            i, unit = futures[fut]
            try:
                rec = fut.result()
            except Exception as e:  # noqa: BLE001  (a worker that died: record it, keep the others)
                rec = {"name": unit["name"], "kind": unit["kind"], "ok": False, "seconds": 0.0,
                       "error": f"worker process failed: {type(e).__name__}: {e}"}
            if i not in shards:
                records.append(_report(done, rec))
                continue
            shard_recs[i].append(rec)
            if len(shard_recs[i]) == len(shards[i]):
                records.append(_report(done, _merge_shards(jobs[i], shards[i], shard_recs[i])))
    return records


def run_ray(jobs: Sequence[dict[str, Any]], address: str | None = None, gpus_per_job: float = 0.0,
            done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run ``jobs`` as Ray tasks (one CPU each, ``gpus_per_job`` GPUs) on the cluster at ``address``.

    Without an address, an already initialised Ray is used, else a local instance is started.
    Ray is the optional extra ``pip install maniskill-dda[distributed]``.
    """
    try:
        import ray
    except ImportError as e:
        raise ValueError("--backend ray needs Ray: pip install 'maniskill-dda[distributed]'") from e
    if not jobs:
        return []
    if not ray.is_initialized():
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1, num_gpus=gpus_per_job, max_retries=0)(run_job)
    pending = {remote.remote(job): job for job in jobs}
    records = []
    while pending:
        ready, _ = ray.wait(list(pending), num_returns=1)
        job = pending.pop(ready[0])
        try:
            rec = ray.get(ready[0])
        except Exception as e:  # noqa: BLE001
            rec = {"name": job["name"], "kind": job["kind"], "ok": False, "seconds": 0.0,
                   "error": f"ray task failed: {type(e).__name__}: {e}"}
        records.append(_report(done, rec))
    return records


def describe(jobs: Sequence[dict[str, Any]]) -> str:
    """One line per job, for `--dry-run`."""
    return "\n".join(f"{j['kind']:5s} {j['name']}  {json.dumps(j.get('point', {}))}" for j in jobs)
