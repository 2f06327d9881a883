"""Demo folders collected in parts, and their merge into one folder.

A task's collection is written as consecutive parts (`part-000/`, `part-001/`, ...), each a
complete demo folder: ManiSkill's `trajectory.{h5,json}`, `observations.h5`,
`annotations.json` and a `summary.json` that records its attempts, failures and the last
seed it tried. A part is renamed into place only once it is finished, so an interrupted
collection keeps every finished part and resumes at the next seed. :func:`merge_parts` joins
the parts into the folder one uninterrupted pass writes: episodes renumbered 0..N-1 in seed
order, in the trajectory (ManiSkill's own `merge_trajectories`), the observations and the
annotations alike. The merged trajectory's env id always carries the current module prefix
(`GYM_MODULE_PREFIX`), even when a part was written before the prefix changed:
`merge_trajectories` keeps the first part's `env_info` as it is.
"""

from __future__ import annotations

import fcntl
import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import h5py
from mani_skill.trajectory.merge_trajectory import merge_trajectories

from maniskill_dda.io import write_json_atomic
from maniskill_dda.tasks.common.registry import GYM_MODULE_PREFIX

__all__ = ["PART_SUMMARY", "finished_parts", "part_folder", "merge_parts", "merged_summary", "exclusive",
           "current_env_id"]

PART_SUMMARY = "summary.json"


def part_folder(parts: Path, index: int) -> Path:
    """The folder of part `index` under `parts`."""
    return parts / f"part-{index:03d}"


def finished_parts(parts: Path) -> list[tuple[Path, dict]]:
    """(folder, summary) of the finished parts under `parts`, in order; stops at the first gap."""
    found = []
    while (folder := part_folder(parts, len(found))).is_dir():
        try:
            found.append((folder, json.loads((folder / PART_SUMMARY).read_text())))
        except (OSError, ValueError):
            break  # a part without a readable summary is not finished: it and what follows are redone
    return found


@contextmanager
def exclusive(lock_file: Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on `lock_file`, or raise ValueError if another process holds it."""
    lock_file.parent.mkdir(parents=True, exist_ok=True)
    with open(lock_file, "a+") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"another process is already {what} (it holds {lock_file}); wait for it to finish "
                             "or stop it") from None
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def merged_summary(summaries: list[dict]) -> dict:
    """The counts of several parts' summaries as one collection's: attempts, successes, seconds, failures."""
    succeeded = sum(s["succeeded"] for s in summaries)
    timed = [(s["seconds_per_demo"], s["succeeded"]) for s in summaries if s["seconds_per_demo"] is not None]
    return {
        "attempted": sum(s["attempted"] for s in summaries),
        "succeeded": succeeded,
        "seconds_per_demo": sum(t * n for t, n in timed) / sum(n for _, n in timed) if timed else None,
        "seconds_total": sum(s["seconds_total"] for s in summaries),
        "seed_first": summaries[0]["seed_first"],
        "seed_last": summaries[-1]["seed_last"],
        "failures": [f for s in summaries for f in s["failures"]],
        "parts": len(summaries),
    }


def merge_parts(parts: list[Path], dest: Path) -> None:
    """Write the demos of the finished part folders `parts` into `dest` as one folder (no summary)."""
    dest.mkdir(parents=True, exist_ok=True)
    annotations = [json.loads((p / "annotations.json").read_text()) for p in parts]
    # a part that kept no demo has nothing to merge, but one is needed for the trajectory file's env_info
    with_demos = [p for p, a in zip(parts, annotations, strict=True) if a["episodes"]] or parts[:1]
    merge_trajectories(str(dest / "trajectory.h5"), [str(p / "trajectory.h5") for p in with_demos])
    _use_current_env_id(dest / "trajectory.json")
    episodes = []
    with h5py.File(dest / "observations.h5", "w") as out:
        for part, ann in zip(parts, annotations, strict=True):
            with h5py.File(part / "observations.h5", "r") as src:
                for ep in ann["episodes"]:
                    src.copy(f"traj_{ep['episode_id']}", out, f"traj_{len(episodes)}")
                    episodes.append({**ep, "episode_id": len(episodes)})
    write_json_atomic(dest / "annotations.json", {**annotations[0], "episodes": episodes})
    _check_merged(dest, episodes)


def current_env_id(env_id: str) -> str:
    """`env_id` with the current module prefix: ``GYM_MODULE_PREFIX + TASK``.

    `env_id` is ``TASK`` or ``MODULE:TASK`` with any module, e.g. the older prefix ``maniskill_dda:``.
    """
    return GYM_MODULE_PREFIX + env_id.rpartition(":")[2]


def _use_current_env_id(meta_path: Path) -> None:
    """Rewrite the env id of the trajectory metadata at `meta_path` with the current prefix, atomically."""
    meta = json.loads(meta_path.read_text())
    env_id = meta["env_info"]["env_id"]
    if env_id != current_env_id(env_id):
        meta["env_info"]["env_id"] = current_env_id(env_id)
        write_json_atomic(meta_path, meta)


def _check_merged(dest: Path, episodes: list[dict]) -> None:
    meta = json.loads((dest / "trajectory.json").read_text())
    seeds = [e["episode_seed"] for e in meta["episodes"]]
    if seeds != [e["episode_seed"] for e in episodes]:
        raise RuntimeError(f"merged trajectory and annotations of {dest} disagree on the episode seeds "
                           f"({seeds} against {[e['episode_seed'] for e in episodes]})")
