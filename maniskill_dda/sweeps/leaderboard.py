"""`mdda leaderboard run`: the leaderboard as a sweep over its entries.

``leaderboard/leaderboard.toml`` states the protocol and one table per entry::

    [protocol]
    episodes = 25                 # held-out episodes per task
    seed = 0                      # evaluation seed offset
    runs = "~/mdda-runs/leaderboard"   # training runs go here, outside the work tree

    [entries.3dda_cpu_foundation]      # -> checkpoints/3dda_cpu_foundation, results/3dda_cpu_foundation.json
    policy = "3dda"
    preset = "cpu"
    train_suite = "foundation5"        # training data: the suite's demos (collected once per suite)
    demos_per_task = 50
    steps = 7000
    seed = 0
    eval_suite = "foundation5"
    sampler = "ddim-10"                # "default" when absent

    [entries.3dda_cpu_foundation_ddpm100]
    checkpoint_of = "3dda_cpu_foundation"   # evaluate another entry's checkpoint
    eval_suite = "foundation5"
    sampler = "ddpm-100"

    [entries.oracle_foundation]
    policy = "oracle"                   # a registered policy that is not trained
    eval_suite = "foundation5"

    [entries.oracle_mine]
    policy = "oracle"
    eval_suite = "suites/mine.toml"     # a suite file, relative to this file (train_suite too)
    # tasks = ["Example-PushCubeToGoal-v1"]   # or the evaluated tasks themselves, instead of eval_suite

An entry whose result holds every episode is done. One without a committed checkpoint is
trained first (resumably, in ``runs``), and its ``best/`` weights, ``run.json`` and
``validation.json`` are copied to ``checkpoints/NAME``. Then the table, the plot and the
generated blocks of the leaderboard's own ``README.md`` (the tables, the paper comparison) and of
the landing README (the summary) are regenerated from every result. A result that holds a task its
entry no longer lists (its suite moved to another version of the task) has that task's episodes moved
to ``retired/NAME.json`` before the entry's new tasks are evaluated into it (and back, as it was, if
that evaluation fails). ``--reevaluate`` evaluates
finished entries again with today's code (see :func:`run_leaderboard`).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from maniskill_dda.io import read_json, read_toml

__all__ = ["load_leaderboard", "selected_entries", "leaderboard_jobs", "run_leaderboard"]

_PROTOCOL_KEYS = {"episodes", "seed", "runs"}
_ENTRY_KEYS = {"policy", "preset", "train_suite", "demos_per_task", "steps", "seed", "set", "eval_suite",
               "tasks", "sampler", "checkpoint_of", "depth_noise", "episodes"}


def _entry_suite(board: dict[str, Any], entry: dict[str, Any], key: str, where: str):
    """(suite, what `get_suite` resolves it by) of an entry's ``eval_suite`` or ``train_suite``: a registered
    name, or a suite file relative to the leaderboard file's folder."""
    from maniskill_dda.tasks.suites import resolve_suite

    return resolve_suite(entry[key], board["folder"], f"{where}.{key}")


def _eval_tasks(board: dict[str, Any], entry: dict[str, Any], where: str) -> tuple[tuple[str, ...], dict]:
    """(the tasks an entry is evaluated on, their constructor arguments): its ``tasks``, or its eval suite's."""
    from maniskill_dda.tasks import get_task

    if "tasks" in entry:
        tasks = entry["tasks"]
        if not isinstance(tasks, list) or not tasks or not all(isinstance(t, str) for t in tasks) \
                or len(set(tasks)) != len(tasks):
            raise ValueError(f"{where}.tasks: must be a non-empty list of distinct task ids, got {tasks!r}")
        for t in tasks:
            try:
                get_task(t)
            except ValueError as e:
                raise ValueError(f"{where}.tasks: {e}") from None
        return tuple(tasks), {}
    suite, _ = _entry_suite(board, entry, "eval_suite", where)
    return suite.tasks, dict(suite.env_kwargs)


def load_leaderboard(path: str | os.PathLike) -> dict[str, Any]:
    """Read and check ``leaderboard.toml``; returns ``{"protocol": {...}, "entries": {name: {...}}, "folder": ...}``
    (the file's folder, which the suite files its entries name are relative to)."""
    from maniskill_dda.policies.base import get_policy_entry, make_configs
    from maniskill_dda.sweeps.spec import parse_sampler

    path = Path(path)
    raw = read_toml(path, "leaderboard file")
    board = {"folder": str(path.parent)}  # what suite files are relative to
    protocol, entries = raw.get("protocol", {}), raw.get("entries", {})
    unknown = sorted(set(raw) - {"protocol", "entries"}) + sorted(set(protocol) - _PROTOCOL_KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown key(s) {unknown}")
    if not entries:
        raise ValueError(f"{path}: no [entries.NAME] tables")
    for name, e in entries.items():
        where = f"{path}: entries.{name}"
        bad = sorted(set(e) - _ENTRY_KEYS)
        if bad:
            raise ValueError(f"{where}: unknown key(s) {bad}; allowed: {sorted(_ENTRY_KEYS)}")
        if "eval_suite" not in e and "tasks" not in e:
            raise ValueError(f"{where}: 'eval_suite' is required (a suite name or a suite file), or give the "
                             "evaluated 'tasks' = [...] instead")
        if "eval_suite" in e and "tasks" in e:
            raise ValueError(f"{where}: give one of 'eval_suite' or 'tasks', not both")
        _eval_tasks(board, e, where)
        parse_sampler(e.get("sampler", "default"))
        if "checkpoint_of" in e:
            if e["checkpoint_of"] not in entries or "checkpoint_of" in entries[e["checkpoint_of"]]:
                raise ValueError(f"{where}: checkpoint_of must name a trained entry, got {e['checkpoint_of']!r}")
            continue
        if "policy" not in e:
            raise ValueError(f"{where}: give 'policy' (or 'checkpoint_of')")
        entry = get_policy_entry(e["policy"])
        if entry.policy_cls.trainable:
            for key in ("train_suite", "steps"):
                if key not in e:
                    raise ValueError(f"{where}: a trained policy needs '{key}'")
            _entry_suite(board, e, "train_suite", where)
            make_configs(e["policy"], e.get("preset", "cpu"), **e.get("set", {}))
    return {"protocol": {"episodes": 25, "seed": 0, "runs": "~/mdda-runs/leaderboard", **protocol},
            "entries": entries, **board}


def _complete(path: Path, tasks: tuple[str, ...], episodes: int) -> bool:
    if not path.is_file():
        return False
    done = {(e["task"], e["seed"]) for e in read_json(path, "evaluation result").get("episodes", [])}
    return all(sum(t == task for t, _ in done) >= episodes for task in tasks)


def selected_entries(board: dict[str, Any], only: str | None = None, entries_only: tuple[str, ...] = ()) -> list[str]:
    """The entries of policy ``only`` (all policies if None) among ``entries_only`` (all if empty)."""
    entries = board["entries"]
    unknown = sorted(set(entries_only) - set(entries))
    if unknown:
        raise ValueError(f"unknown leaderboard entr{'y' if len(unknown) == 1 else 'ies'} {unknown}; "
                         f"the entries are {sorted(entries)}")
    names = []
    for name, e in entries.items():
        owner = entries[e["checkpoint_of"]] if "checkpoint_of" in e else e
        if (only is None or owner.get("policy") == only) and (not entries_only or name in entries_only):
            names.append(name)
    return names


def leaderboard_jobs(board: dict[str, Any], root: Path, only: str | None = None,
                     entries_only: tuple[str, ...] = (), reevaluate: bool = False) -> tuple[list, list]:
    """(training jobs, evaluation jobs) still missing.

    ``only`` keeps the entries of one policy; ``entries_only`` keeps the named entries (an entry
    evaluated from another's checkpoint brings that training job along). ``reevaluate`` lists
    the selected entries' evaluations even where a complete result exists.
    """
    from maniskill_dda.sweeps.spec import parse_sampler

    board = {"folder": str(root), **board}  # a board made without load_leaderboard: files relative to root
    protocol, entries = board["protocol"], board["entries"]
    runs = Path(os.path.expanduser(protocol["runs"]))
    train_jobs, eval_jobs = [], []
    for name in selected_entries(board, only, entries_only):
        e = entries[name]
        owner = entries[e["checkpoint_of"]] if "checkpoint_of" in e else e
        tasks, env_kwargs = _eval_tasks(board, e, f"entries.{name}")
        episodes = int(e.get("episodes", protocol["episodes"]))
        if not reevaluate and _complete(root / "results" / f"{name}.json", tasks, episodes):
            continue
        ckpt_name = e.get("checkpoint_of", name)
        trained = "train_suite" in owner
        checkpoint = root / "checkpoints" / ckpt_name
        if trained and not (checkpoint / "best").is_dir() and not any(j["name"] == ckpt_name for j in train_jobs):
            suite, reference = _entry_suite(board, owner, "train_suite", f"entries.{ckpt_name}")
            n = int(owner.get("demos_per_task", suite.demos_per_task))
            train_jobs.append({"kind": "train", "name": ckpt_name, "run_dir": str(runs / ckpt_name),
                               "policy": owner["policy"], "preset": owner.get("preset", "cpu"),
                               "data": [str(runs / "data" / f"{suite.name}-{n}.h5")], "train_suite": reference,
                               "demos_per_task": n, "steps": int(owner["steps"]), "seed": int(owner.get("seed", 0)),
                               "overrides": dict(owner.get("set", {})), "point": {"entry": ckpt_name},
                               "config": {"entry": ckpt_name, **owner}, "install_to": str(checkpoint)})
        sampler, steps = parse_sampler(e.get("sampler", "default"))
        eval_jobs.append({"kind": "eval", "name": name, "out": str(root / "results" / f"{name}.json"),
                          "checkpoint": str(checkpoint) if trained else None, "policy": owner.get("policy"),
                          "preset": owner.get("preset"), "tasks": list(tasks), "episodes": episodes,
                          "seed": protocol["seed"], "sampler": sampler, "sampler_steps": steps,
                          "depth_noise": float(e.get("depth_noise", 0.0)), "point": {"entry": name},
                          "env_kwargs": env_kwargs or None,
                          "record_key": "leaderboard", "record": {"entry": name, **e},
                          # the protocol owns the result's task list: a task added to the suite is evaluated into it
                          "add_tasks": True})
    return train_jobs, eval_jobs


def _prepare_suite_data(job: dict[str, Any], jobs: int = 1) -> None:
    from maniskill_dda.data.collect import collect_suite, suite_demo_folders
    from maniskill_dda.data.training_set import build_training_set

    built = Path(job["data"][0])
    if built.is_file():
        return
    demos = built.with_suffix("")
    collect_suite(job["train_suite"], demos, episodes=job["demos_per_task"], jobs=jobs)
    build_training_set(suite_demo_folders(job["train_suite"], demos, job["demos_per_task"]), built,
                       progress=False)


MAX_CHECKPOINT_BYTES = 50 * 2**20
"""The most a committed checkpoint folder may hold (50 MiB): checkpoints live in git."""


def _install(job: dict[str, Any]) -> None:
    """Copy a finished run's best weights and records into the leaderboard's checkpoint folder.

    ValueError, with nothing copied, when the best weights exceed :data:`MAX_CHECKPOINT_BYTES`;
    the run folder keeps them.
    """
    run, dest = Path(job["run_dir"]), Path(job["install_to"])
    size = sum(f.stat().st_size for f in (run / "best").rglob("*") if f.is_file())
    if size > MAX_CHECKPOINT_BYTES:
        raise ValueError(f"{run / 'best'} holds {size / 2**20:.1f} MiB, more than the "
                         f"{MAX_CHECKPOINT_BYTES / 2**20:.0f} MiB a committed checkpoint may take: "
                         "train the entry with a smaller preset; the weights stay in the run folder")
    tmp = dest.with_name(dest.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(run / "best", tmp / "best")
    for f in ("run.json", "validation.json"):
        if (run / f).is_file():
            shutil.copy2(run / f, tmp / f)
    tmp.rename(dest)


def _retire_for(job: dict[str, Any], root: Path) -> list[tuple[Path, str | None]]:
    """Move the tasks that an eval job's entry no longer lists out of its result into ``retired/NAME.json``;
    returns the two files as they were before (None: absent), to put back if the evaluation fails, or []
    when nothing was retired."""
    from maniskill_dda.evaluation.retire import retire_tasks

    out, retired_path = Path(job["out"]), root / "retired" / f"{job['name']}.json"
    if not out.is_file():
        return []
    before = [(p, p.read_text() if p.is_file() else None) for p in (out, retired_path)]
    retired = retire_tasks(out, job["tasks"], retired_path)
    if not retired:
        return []
    print(f"{job['name']}: {retired} no longer in its protocol, moved to retired/{job['name']}.json")
    return before


def run_leaderboard(path: str | os.PathLike, policy: str | None = None, jobs: int = 1, backend: str = "local",
                    address: str | None = None, readme: str | os.PathLike | None = "README.md",
                    dry_run: bool = False, entries: tuple[str, ...] = (), reevaluate: bool = False) -> dict[str, Any]:
    """Train and evaluate what the leaderboard at ``path`` lacks (of ``entries`` only, if given),
    then regenerate its table, plot and READMEs: the ``README.md`` beside ``path``, where there is
    one, and ``readme`` (the landing README; None: not that one).

    ``reevaluate`` evaluates the selected entries again with today's code, from their committed
    checkpoints: each result is set aside as ``results/.NAME.json.previous`` and removed once the
    new one is complete; if the evaluation fails, the previous result is put back. An
    interrupted re-evaluation resumes its new result when run again the same way
    (:mod:`maniskill_dda.sweeps.set_aside`).
    """
    from maniskill_dda.io import write_text_atomic
    from maniskill_dda.report import report
    from maniskill_dda.sweeps.executors import describe, run_local, run_ray
    from maniskill_dda.sweeps.set_aside import set_aside, settle

    path = Path(path)
    root = path.parent
    board = load_leaderboard(path)
    if dry_run:
        train_jobs, eval_jobs = leaderboard_jobs(board, root, policy, entries, reevaluate)
        print(describe([*train_jobs, *eval_jobs]) or "nothing to do")
        return {"train": len(train_jobs), "eval": len(eval_jobs), "failed": []}
    waiting = set_aside(root / "results" / f"{name}.json"
                        for name in selected_entries(board, policy, entries)) if reevaluate else []
    train_jobs, eval_jobs = leaderboard_jobs(board, root, policy, entries)

    def execute(batch: list[dict[str, Any]]) -> list[dict[str, Any]]:
        if backend == "ray":
            return run_ray(batch, address=address)
        return run_local(batch, workers=jobs)

    for job in train_jobs:
        _prepare_suite_data(job, jobs)
    records = execute(train_jobs)
    failed = {r["name"] for r in records if not r["ok"]}
    for job in train_jobs:
        if job["name"] not in failed:
            try:
                _install(job)
            except ValueError as e:  # its evaluation is skipped; the other entries go on
                failed.add(job["name"])
                records.append({"name": job["name"], "kind": "train", "ok": False, "seconds": 0.0, "error": str(e)})
    runnable = [j for j in eval_jobs if j["checkpoint"] is None or Path(j["checkpoint"]).name not in failed]
    undo = {job["name"]: _retire_for(job, root) for job in runnable}
    records += execute(runnable)
    for r in records:  # an entry whose evaluation failed gets its retired tasks back, as it was
        if r["kind"] == "eval" and not r["ok"] and undo.get(r["name"]):
            for path, text in undo[r["name"]]:
                if text is None:
                    path.unlink(missing_ok=True)
                else:
                    write_text_atomic(path, text)
    ok = {r["name"] for r in records if r["ok"]}
    queued = {j["name"] for j in eval_jobs}
    settle(waiting, ok, queued)
    if any((root / "results").glob("*.json")):
        paper = root / "paper_figures.toml"
        own = [root / "README.md"] if (root / "README.md").is_file() else []
        readmes = list({p.resolve(): p for p in [*own, *([Path(readme)] if readme is not None else [])]}.values())
        report([root / "results"], root / "table.md", readmes, root / "plots" / "success.png",
               paper if paper.is_file() else None)
    return {"train": len(train_jobs), "eval": len(runnable),
            "failed": [{"name": r["name"], "kind": r["kind"], "error": r["error"]} for r in records if not r["ok"]]}
