"""Merging shards of one evaluation: the same policy and settings, run as several result files
(other tasks, or other episode seeds of a task), into the one result a single run would write.

An episode's outcome depends only on its seed and the checkpoint (the scene is rebuilt and
torch is reseeded every episode), so shards can run in parallel processes or on other
machines. The shards must agree on the policy record, the settings other than tasks and
seeds, and the git commit (a checkpoint is compared as the folder it names, since each shard
names it relative to its own file); their episodes must not overlap; and every task must end up with
the same contiguous range of episode seeds.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from maniskill_dda.evaluation.policies import checkpoint_reference, resolve_checkpoint
from maniskill_dda.evaluation.schema import validate_result
from maniskill_dda.evaluation.statistics import summarize
from maniskill_dda.io import write_json_atomic
from maniskill_dda.seeds import EVAL_SEED_START

__all__ = ["merge_results"]

_SHARED_SETTINGS = ("depth_noise", "sampler", "steps", "reconfigure_each_episode", "env_kwargs")


def _policy_identity(result: dict, path: Path) -> dict:
    """The result's policy record with its checkpoint resolved, since each shard names it relative to its own file."""
    return {**result["policy"], "checkpoint": resolve_checkpoint(result["policy"]["checkpoint"], path)}


def merge_results(paths: Sequence[str | os.PathLike], out: str | os.PathLike,
                  allow_mixed_commits: bool = False) -> dict:
    """Merge the result shards at ``paths`` into ``out`` (written atomically); returns the merged result.

    Shards made at different git commits are refused unless ``allow_mixed_commits`` (for
    commits whose evaluation code is known to be the same); the merged provenance then lists
    every shard's commit under ``merged_commits``.
    """
    if len(paths) < 2:
        raise ValueError("give at least two result files to merge")
    shards = [(Path(p), validate_result(p)) for p in paths]
    (first_path, first), rest = shards[0], shards[1:]
    identity = _policy_identity(first, first_path)
    for path, res in rest:
        if _policy_identity(res, path) != identity:
            raise ValueError(f"{path} evaluates another policy or checkpoint than {first_path}; only shards of one "
                             "evaluation can be merged")
        for key in _SHARED_SETTINGS:
            if res["settings"].get(key) != first["settings"].get(key):
                raise ValueError(f"{path} has {key}={res['settings'].get(key)!r}, {first_path} has "
                                 f"{first['settings'].get(key)!r}")
        if res["provenance"]["git_commit"] != first["provenance"]["git_commit"] and not allow_mixed_commits:
            raise ValueError(f"{path} was made at commit {res['provenance']['git_commit']}, {first_path} at "
                             f"{first['provenance']['git_commit']}: rerun one of them at the same commit "
                             "(or allow mixed commits when their evaluation code is the same)")
    episodes, origin = [], {}
    for path, res in shards:
        for ep in res["episodes"]:
            key = (ep["task"], ep["seed"])
            if key in origin:
                raise ValueError(f"episode {key} is in both {origin[key]} and {path}")
            origin[key] = path
            episodes.append(ep)
    tasks = list(dict.fromkeys(t for _, res in shards for t in res["settings"]["tasks"]))
    seeds = {t: sorted(s for (task, s) in origin if task == t) for t in tasks}
    start = min(min(s) for s in seeds.values() if s)
    n = len(seeds[tasks[0]])
    expected = list(range(start, start + n))
    uneven = [t for t in tasks if seeds[t] != expected]
    if uneven:
        raise ValueError(f"after merging, {uneven} do not have the episode seeds {start}..{start + n - 1} that "
                         f"{tasks[0]} has; merge shards that together cover the same seeds for every task")
    order = {t: i for i, t in enumerate(tasks)}
    episodes = sorted(episodes, key=lambda e: (order[e["task"]], e["seed"]))
    for ep in episodes:
        ep["episode"] = ep["seed"] - start
    checkpoint = identity["checkpoint"]
    policy = {**first["policy"], "checkpoint": checkpoint_reference(checkpoint, out) if checkpoint else None}
    merged = {**first, "policy": policy, "settings": {**first["settings"], "tasks": tasks, "episodes": n,
                                    "seed": start - EVAL_SEED_START, "seed_start": start},
              "provenance": {**first["provenance"], "merged_from": [str(p) for p, _ in shards],
                             "merged_commits": [r["provenance"]["git_commit"] for _, r in shards],
                             "merged_platforms": [r["provenance"].get("platform") for _, r in shards]},
              "created": min(r["created"] for _, r in shards), "updated": max(r["updated"] for _, r in shards),
              "episodes": episodes, "summary": summarize(episodes)}
    validate_result(merged)
    write_json_atomic(Path(out), merged)
    return merged
