"""Retiring tasks from a result: when a protocol stops listing a task (a suite moved to another version of it),
its episodes leave the result, which then averages only the tasks the protocol has, and go to a result file of
their own, so nothing measured is lost."""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence
from pathlib import Path

from maniskill_dda.evaluation.policies import checkpoint_reference, resolve_checkpoint
from maniskill_dda.evaluation.schema import validate_result
from maniskill_dda.evaluation.statistics import summarize
from maniskill_dda.io import write_json_atomic

__all__ = ["retire_tasks"]


def retire_tasks(result_path: str | os.PathLike, keep: Sequence[str], retired_path: str | os.PathLike) -> list[str]:
    """Move the episodes of every task of the result at ``result_path`` that ``keep`` does not list into the
    result at ``retired_path`` (made, or extended where it exists); returns the retired tasks ([] when none).

    The retired result is written first and the shortened one after it, each atomically, so an interruption
    leaves every episode in at least one of the two files; a result left with no task is removed. The retired
    file names the checkpoint relative to itself, as every result does.
    """
    result_path, retired_path = Path(result_path), Path(retired_path)
    result = validate_result(result_path)
    gone = [t for t in result["settings"]["tasks"] if t not in keep]
    if not gone:
        return []
    moved = [e for e in result["episodes"] if e["task"] in gone]
    if retired_path.exists():
        retired = validate_result(retired_path)
        held = {(e["task"], e["seed"]) for e in retired["episodes"]}
        retired["episodes"] += [e for e in moved if (e["task"], e["seed"]) not in held]
        retired["settings"]["tasks"] = list(dict.fromkeys([*retired["settings"]["tasks"], *gone]))
    else:
        retired = copy.deepcopy(result)
        ckpt = resolve_checkpoint(result["policy"]["checkpoint"], result_path)
        retired["policy"]["checkpoint"] = checkpoint_reference(ckpt, retired_path) if ckpt is not None else None
        retired["settings"]["tasks"] = gone
        retired["episodes"] = moved
        retired["provenance"]["retired_from"] = result_path.name
    retired["summary"] = summarize(retired["episodes"])
    validate_result(retired)
    retired_path.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(retired_path, retired)
    if all(t in gone for t in result["settings"]["tasks"]):
        result_path.unlink()  # every task retired: the next evaluation starts the result anew
        return gone
    result["episodes"] = [e for e in result["episodes"] if e["task"] not in gone]
    result["settings"]["tasks"] = [t for t in result["settings"]["tasks"] if t in keep]
    result["summary"] = summarize(result["episodes"])
    result["provenance"]["retired_tasks"] = list(dict.fromkeys([*result["provenance"].get("retired_tasks", []), *gone]))
    validate_result(result)
    write_json_atomic(result_path, result)
    return gone
