"""Where sweep jobs run: local processes (the default) or Ray tasks on a cluster.

A job is a plain dict (``kind`` "train" or "eval" plus its arguments) handed to
:func:`run_job`, the one function every backend calls, so a point gives the same result
whichever backend ran it. Each job runs in a process of its own with one torch thread; a
job that raises is returned as a failure record and the other jobs go on.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Sequence
from concurrent.futures import as_completed
from pathlib import Path
from typing import Any

from maniskill_dda.workers import process_pool

__all__ = ["run_job", "run_local", "run_ray", "BACKENDS"]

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
             sampler=job["sampler"], sampler_steps=job["sampler_steps"], env_kwargs=job.get("env_kwargs"))
    result = read_json(out, "evaluation result")
    result[job.get("record_key", "sweep")] = job["record"]
    write_json_atomic(out, result)


def _report(done: Callable[[dict[str, Any]], None] | None, rec: dict[str, Any]) -> dict[str, Any]:
    if done is not None:
        done(rec)
    return rec


def run_local(jobs: Sequence[dict[str, Any]], workers: int = 1,
              done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
    """Run ``jobs`` in a pool of ``workers`` fresh processes (one process per job); returns their records."""
    if workers < 1:
        raise ValueError(f"--jobs must be at least 1, got {workers}")
    if not jobs:
        return []
    records = []
    with process_pool(min(workers, len(jobs))) as pool:
        futures = {pool.submit(run_job, job): job for job in jobs}
        for fut in as_completed(futures):
            job = futures[fut]
            try:
                rec = fut.result()
            except Exception as e:  # noqa: BLE001  (a worker that died: record it, keep the others)
                rec = {"name": job["name"], "kind": job["kind"], "ok": False, "seconds": 0.0,
                       "error": f"worker process failed: {type(e).__name__}: {e}"}
            records.append(_report(done, rec))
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
