"""`evaluate()`: the resumable closed-loop evaluation of a policy or checkpoint on tasks."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from maniskill_dda.evaluation import chain_episode  # noqa: F401  (adds the chained runner to EPISODE_RUNNERS)
from maniskill_dda.evaluation.episode import EPISODE_RUNNERS
from maniskill_dda.evaluation.policies import (
    check_policy_fits,
    checkpoint_reference,
    load_checkpoint_policy,
    policy_record,
    resolve_checkpoint,
)
from maniskill_dda.evaluation.schema import RESULT_KIND, SAMPLERS, SCHEMA_VERSION, validate_result
from maniskill_dda.evaluation.statistics import summarize
from maniskill_dda.io import write_json_atomic
from maniskill_dda.policies.base import Policy
from maniskill_dda.provenance import platform, platform_differences, provenance
from maniskill_dda.seeds import EVAL_SEED_START
from maniskill_dda.tasks import get_task

# Settings that must agree between a result file and a run resuming it.
MATCHED_SETTINGS = ("seed", "depth_noise", "sampler", "steps", "reconfigure_each_episode", "env_kwargs")


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _check_resume(existing: dict, policy_rec: dict, settings: dict, path: Path) -> None:
    problems = []
    if existing["policy"]["config"] != policy_rec["config"]:
        old, new = existing["policy"]["config"], policy_rec["config"]
        keys = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        problems.append(f"policy config ({', '.join(f'{k}: {old.get(k)!r} vs {new.get(k)!r}' for k in keys)})")
    old_ckpt, new_ckpt = (resolve_checkpoint(r["checkpoint"], path) for r in (existing["policy"], policy_rec))
    if old_ckpt != new_ckpt:
        old_ckpt, new_ckpt = (str(c) if c else None for c in (old_ckpt, new_ckpt))
        problems.append(f"checkpoint ({old_ckpt!r} vs {new_ckpt!r})")
    for key in MATCHED_SETTINGS:
        if existing["settings"].get(key) != settings[key]:
            problems.append(f"{key} ({existing['settings'].get(key)!r} vs {settings[key]!r})")
    moved = platform_differences(existing["provenance"].get("platform"), platform())
    if moved:
        problems.append("platform (" + "; ".join(moved) + "): outcomes differ across platforms, so evaluate the "
                        "remaining episodes into another --out with a --seed past the episodes already done and "
                        "`mdda merge` the two (the merged result lists each shard's platform)")
    if problems:
        raise ValueError(f"{path} holds results of a different evaluation: " + "; ".join(problems)
                         + ". Use another --out, or delete the file to start over.")


def _check_resumed_tasks(held: list[str], asked: list[str], path: Path, add_tasks: bool) -> None:
    """A resumed result keeps its task list: other tasks are refused unless `add_tasks`."""
    if add_tasks or set(held) == set(asked):
        return
    new = [t for t in asked if t not in held]
    fix = f"add {new} to it" if new else f"evaluate only {asked} of it"
    raise ValueError(f"{path} holds an evaluation of tasks {held}, this run asks for {asked}: pass --add-tasks "
                     f"to {fix} (the tasks it holds stay), or choose another --out")


def evaluate(
    policy_or_checkpoint: Policy | str | os.PathLike,
    tasks: Sequence[str],
    episodes: int,
    seed: int,
    out_json: str | os.PathLike,
    video_dir: str | os.PathLike | None = None,
    depth_noise: float = 0.0,
    sampler: str | None = None,
    sampler_steps: int | None = None,
    reconfigure_each_episode: bool = True,
    progress: bool = False,
    env_kwargs: dict[str, Any] | None = None,
    add_tasks: bool = False,
) -> dict:
    """Evaluate a policy instance, or the checkpoint in a run folder, on `tasks` for `episodes`
    held-out episodes each; returns the result (also in `out_json`, rewritten after every episode).

    An existing `out_json` is resumed: its finished episodes are skipped, and `episodes` may grow.
    Its task list must be `tasks` unless `add_tasks` (then the file's tasks and `tasks` are
    merged). `env_kwargs` go to every task's constructor and are recorded (e.g.
    ``{"env_variant": "D"}``, the held-out CALVIN environment); an episode is a chain of
    instructions for a task whose ``episode_kind`` says so (`chain_episode.py`)."""
    tasks = list(dict.fromkeys(tasks))
    if not tasks:
        raise ValueError("give at least one task (see `mdda tasks`)")
    if Path(out_json).is_dir():
        raise ValueError(f"--out {out_json} is a folder: --out must be a .json file path, e.g. "
                         f"{Path(out_json) / 'result.json'}")
    for t in tasks:
        get_task(t)
    if episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise ValueError(f"--seed must be >= 0 (episode seeds are {EVAL_SEED_START} + seed + i), got {seed}")
    if not (math.isfinite(depth_noise) and depth_noise >= 0):
        raise ValueError(f"--depth-noise must be a finite sigma >= 0 in metres, got {depth_noise}")
    if sampler is not None and sampler not in SAMPLERS:
        raise ValueError(f"--sampler must be one of {SAMPLERS}, got '{sampler}'")
    if sampler_steps is not None and sampler_steps < 1:
        raise ValueError(f"--sampler-steps must be at least 1, got {sampler_steps}")

    if isinstance(policy_or_checkpoint, Policy):
        policy, checkpoint = policy_or_checkpoint, None
        source = f"policy '{policy.config.name}'"
    else:
        policy = load_checkpoint_policy(policy_or_checkpoint)
        checkpoint = checkpoint_reference(policy_or_checkpoint, out_json)
        source = f"checkpoint {policy_or_checkpoint}"
    check_policy_fits(policy, tasks, source)
    if sampler is not None or sampler_steps is not None:
        if not policy.samplers:
            raise ValueError(f"{source} has no diffusion sampler: --sampler/--sampler-steps do not apply to it")
        policy.set_sampler(sampler, sampler_steps)
    if policy.needs_env and type(policy).attach_env is Policy.attach_env:
        raise ValueError(f"{source} sets needs_env but has no attach_env(env, executor)")
    policy.eval()

    out_json = Path(out_json)
    video = Path(video_dir) if video_dir is not None else None
    policy_rec = policy_record(policy, checkpoint)
    settings = {"tasks": tasks, "episodes": episodes, "seed": seed, "seed_start": EVAL_SEED_START + seed,
                "depth_noise": float(depth_noise), "sampler": sampler, "steps": sampler_steps,
                "reconfigure_each_episode": bool(reconfigure_each_episode),
                "video_dir": str(video) if video is not None else None,
                "env_kwargs": dict(env_kwargs) if env_kwargs else None}
    if out_json.exists():
        result = validate_result(out_json)
        _check_resume(result, policy_rec, settings, out_json)
        _check_resumed_tasks(result["settings"]["tasks"], tasks, out_json, add_tasks)
        added = [t for t in tasks if t not in result["settings"]["tasks"]]
        if added:  # their episodes come from today's code, which the result's own provenance does not name
            result["provenance"].setdefault("added_tasks", []).append(
                {"tasks": added, "git_commit": provenance()["git_commit"], "at": _now()})
        result["settings"].update(
            tasks=list(dict.fromkeys([*result["settings"]["tasks"], *tasks])),
            episodes=max(result["settings"]["episodes"], episodes), video_dir=settings["video_dir"])
    else:
        now = _now()
        result = {"kind": RESULT_KIND, "schema_version": SCHEMA_VERSION, "policy": policy_rec, "settings": settings,
                  "provenance": provenance(), "created": now, "updated": now, "episodes": [],
                  "summary": summarize([])}
    done = {(e["task"], e["seed"]) for e in result["episodes"]}
    seeds = [EVAL_SEED_START + seed + i for i in range(episodes)]
    from tqdm import tqdm

    total = sum((t, s) not in done for t in tasks for s in seeds)
    bar = tqdm(total=total, desc="eval", unit="episode", disable=not progress)
    try:
        for task in tasks:
            todo = [(i, s) for i, s in enumerate(seeds) if (task, s) not in done]
            if not todo:
                continue
            runner_cls = EPISODE_RUNNERS[get_task(task).episode_kind]
            runner = runner_cls(task, policy, depth_noise, video, reconfigure_each_episode, env_kwargs)
            try:
                for i, s in todo:
                    rec = runner.run_episode(i, s)
                    result["episodes"].append(rec)
                    result["summary"] = summarize(result["episodes"])
                    result["updated"] = _now()
                    write_json_atomic(out_json, result)
                    bar.update(1)
                    bar.set_postfix(task=task, success=rec["success"])
            finally:
                runner.close()
    finally:
        bar.close()
    if not out_json.exists():  # everything was already done and nothing rewritten: still leave the file
        write_json_atomic(out_json, result)
    return result
