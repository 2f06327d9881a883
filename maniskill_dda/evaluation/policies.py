"""Building the evaluated policy: a registered one from its config, or a trained one from a checkpoint,
the check that it fits the evaluated tasks, and how a result refers to its checkpoint.

A result records its checkpoint folder relative to the result file's own folder whenever the two
share a parent folder below the filesystem root (e.g. ``../checkpoints/3dda_cpu_foundation`` for
``leaderboard/results/x.json``, ``../runs/<point>/best`` inside a sweep folder), so that a
repository clone or a copied sweep folder still names its weights; otherwise it is absolute."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from maniskill_dda.policies.base import Policy, get_policy_entry, make_config
from maniskill_dda.tasks import get_task


def make_policy(name: str, preset: str | None = None, **overrides: Any) -> Policy:
    """A registered policy built from its config alone (for policies such as the oracle that need no weights)."""
    entry = get_policy_entry(name)
    return entry.policy_cls(make_config(name, preset, **overrides))


def load_checkpoint_policy(run_dir: str | os.PathLike) -> Policy:
    """Load a trained policy from a run or checkpoint folder, with a clear error when it is missing."""
    path = Path(run_dir)
    if not path.exists():
        raise ValueError(f"checkpoint folder not found: {path} (give a run folder written by `mdda train`)")
    if not path.is_dir():
        raise ValueError(f"checkpoint {path} is not a folder (give a run folder written by `mdda train`)")
    from maniskill_dda.policies.checkpoint import load_policy

    return load_policy(path)


def _variants(task: str) -> set[str]:
    """`task` and the tasks that share its scene (a task's ``variant_of`` either way)."""
    from maniskill_dda.tasks.common.registry import FAMILIES

    own = getattr(get_task(task), "variant_of", None)
    return {task, *([own] if own else []),
            *(t for tasks in FAMILIES.values() for t, cls in tasks.items() if getattr(cls, "variant_of", None) == task)}


def check_policy_fits(policy: Policy, tasks: Sequence[str], source: str) -> None:
    """Raise ValueError when the policy was not trained on a task (or on a variant of its scene: a task's
    ``variant_of``) or asks for cameras the task or the data lacks (a policy that reads no cameras, such as the
    oracle, is not checked for them)."""
    config = policy.config
    for task in tasks if policy.needs_cameras else ():
        offered = tuple(get_task(task).available_cameras)
        unknown = [c for c in config.cameras if c not in offered]
        if unknown:
            raise ValueError(f"{source} asks for camera(s) {unknown}, which {task} does not have "
                             f"(choose from {list(offered)})")
    stats = policy.stats
    if stats is None:
        return
    trained = list(stats.tasks or [])
    if trained:
        untrained = [t for t in tasks if not _variants(t) & set(trained)]
        if untrained:
            raise ValueError(f"{source} was not trained on {untrained}; it was trained on {trained}")
    data_cams = list(stats.cameras or [])
    if data_cams:
        missing = [c for c in config.cameras if c not in data_cams]
        if missing:
            raise ValueError(f"{source} config uses camera(s) {missing} that its training data lacks "
                             f"(the data has {data_cams})")


def checkpoint_reference(checkpoint: str | os.PathLike, result_path: str | os.PathLike) -> str:
    """How the result at ``result_path`` names ``checkpoint``: relative to the result's folder when
    they share a parent folder below the filesystem root, else the absolute path."""
    ckpt = Path(checkpoint).expanduser().resolve()
    folder = Path(result_path).expanduser().resolve().parent
    if os.path.commonpath([ckpt, folder]) == ckpt.anchor:
        return ckpt.as_posix()
    return Path(os.path.relpath(ckpt, folder)).as_posix()


def resolve_checkpoint(reference: str | None, result_path: str | os.PathLike) -> Path | None:
    """The checkpoint folder that a result at ``result_path`` names (`checkpoint_reference`'s inverse);
    None for a weight-free policy."""
    if reference is None:
        return None
    return (Path(result_path).expanduser().resolve().parent / reference).resolve()


def policy_record(policy: Policy, checkpoint: str | None) -> dict:
    """What a result records of the evaluated policy: name, preset, full config, checkpoint, trained tasks."""
    trained = list(policy.stats.tasks) if policy.stats is not None and policy.stats.tasks else None
    config = policy.config
    return {"name": config.name, "preset": config.preset, "config": config.to_dict(),
            "checkpoint": checkpoint, "trained_tasks": trained}
