"""`mdda collect`: scripted-expert demos in ManiSkill's trajectory format, plus annotations.

For a task T the output folder `OUT/T/` holds:
- `trajectory.h5` + `trajectory.json`: ManiSkill's format (env_info, per-episode seed and
  reset kwargs, `pd_joint_pos` actions, env states), replayable with
  `python -m mani_skill.trajectory.replay_trajectory`;
- `annotations.json`: per episode the keypose step indices, keyposes, instruction, variation,
  and per observation frame the named referent's world points (`referent_record`);
- `observations.h5`: posed RGB-D at the first frame and at every keypose;
- `summary.json`: attempted, succeeded, seconds per demo, seeds, failures.
The demos are collected in parts of `PART_SIZE` under `OUT/.T.parts/`, each renamed into
place once finished (`maniskill_dda.data.demo_parts`); the finished parts are merged into a
temporary folder that is renamed to `OUT/T/` at the end. So an interrupted run leaves no
half-written output, and the same command run again resumes after the last finished part.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import gymnasium as gym
import h5py
import numpy as np
from mani_skill.utils.wrappers.record import RecordEpisode
from tqdm import tqdm

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.demo_parts import (
    PART_SUMMARY,
    exclusive,
    finished_parts,
    merge_parts,
    merged_summary,
    part_folder,
)
from maniskill_dda.data.expert import ExpertRun, run_expert
from maniskill_dda.data.observation_store import write_observations
from maniskill_dda.heap import freeze_heap
from maniskill_dda.io import check_writable_dir, remove_stale_temp_dirs, replace_dir, write_json_atomic
from maniskill_dda.provenance import provenance
from maniskill_dda.seeds import check_demo_seeds
from maniskill_dda.tasks import GYM_MODULE_PREFIX, get_suite, get_task
from maniskill_dda.tasks.common.named_objects import referent_of
from maniskill_dda.tasks.rlbench.base import RLBENCH_CAMERAS

SUMMARY = "summary.json"
#: demos per part of a task's collection: an interruption loses at most the part being collected
PART_SIZE = 10


@dataclass
class CollectRequest:
    """What to collect for one task."""

    task: str
    episodes: int
    seed: int = 0
    cameras: tuple[str, ...] = RLBENCH_CAMERAS
    image_size: int = 128
    max_attempts: int | None = None  # default: 2 * episodes + 10

    def validate(self) -> None:
        """Raise ValueError for an unknown task, camera, or a bad count/seed."""
        available = get_task(self.task).available_cameras
        unknown = [c for c in self.cameras if c not in available]
        if unknown or not self.cameras:
            raise ValueError(f"unknown camera(s) {unknown or list(self.cameras)} for {self.task}; "
                             f"choose from {list(available)}")
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.image_size < 16:
            raise ValueError(f"--image-size must be at least 16, got {self.image_size}")
        check_demo_seeds(self.seed, self.attempt_limit)

    @property
    def attempt_limit(self) -> int:
        """The most episodes tried for `episodes` successes: `max_attempts`, else 2 x episodes + 10."""
        return self.max_attempts if self.max_attempts is not None else 2 * self.episodes + 10


def referent_record(env) -> dict | None:
    """What an annotation keeps of the object the instruction names at one observation frame: its name and
    world points (privileged state for training-time supervision, e.g. 3DDA's ``target_point='referent'``);
    None where the task declares no referent."""
    objects = env.declare_objects() or {}
    name = referent_of(objects)
    if name is None:
        return None
    return {"name": name, "points": np.asarray(objects[name].points, dtype=float).round(6).tolist()}


def make_env(task: str, cameras: tuple[str, ...], image_size: int, **env_kwargs) -> gym.Env:
    """A task env set up for keypose-level work: cameras render only on request. `env_kwargs` go to the
    task's constructor (e.g. `env_variant="D"` for the CALVIN play table).

    The process's heap is frozen first (`freeze_heap`): each reset rebuilds the scene and ManiSkill
    then runs a full garbage collection, which would otherwise walk torch's and the policy's objects."""
    freeze_heap()
    return gym.make(task, obs_mode="rgb+depth+segmentation", render_every_step=False,
                    cameras=tuple(cameras), image_size=image_size, **env_kwargs)


def record_episodes(env: gym.Env, folder: Path, task: str, source_desc: str) -> RecordEpisode:
    """ManiSkill's recorder writing `folder/trajectory.{h5,json}`; episodes are kept by `flush_trajectory`."""
    rec = RecordEpisode(env, str(folder), save_trajectory=True, trajectory_name="trajectory", save_video=False,
                        save_on_reset=False, record_reward=False, source_type="motionplanning",
                        source_desc=source_desc)
    # A module-qualified id makes gym.make (and so ManiSkill's replay tool) import this package first.
    rec._json_data["env_info"]["env_id"] = GYM_MODULE_PREFIX + task
    return rec


def collect_task(req: CollectRequest, out: str | os.PathLike, progress: bool = True, log_every: int = 0,
                 part_size: int = PART_SIZE) -> dict:
    """Collect `req.episodes` successful expert demos of one task into `out/<task>/`; returns the summary.

    The demos are written in parts of `part_size` under `out/.<task>.parts/`
    (`maniskill_dda.data.demo_parts`): rerun after an interruption, the same request keeps the
    finished parts and goes on from the next seed, so at most one part is collected again. The
    parts are merged into `out/<task>/` at the end. ``progress`` shows a progress bar;
    ``log_every`` > 0 prints a line to stderr every that many demos instead (for collections in
    worker processes, whose bars would interleave).
    """
    req.validate()
    if part_size < 1:
        raise ValueError(f"part_size must be at least 1, got {part_size}")
    out = check_writable_dir(out)
    remove_stale_temp_dirs(out, f".{req.task}")
    lock = out / f".{req.task}.lock"
    with exclusive(lock, f"collecting {req.task} into {out}"):
        try:
            return _collect_in_parts(req, out, out / f".{req.task}.parts", part_size, progress, log_every)
        finally:
            lock.unlink(missing_ok=True)


def _collect_in_parts(req: CollectRequest, out: Path, parts_dir: Path, part_size: int, progress: bool,
                      log_every: int) -> dict:
    parts = _resumable_parts(parts_dir, req, part_size)
    done = merged_summary([s for _, s in parts]) if parts else {"succeeded": 0, "attempted": 0}
    bar = tqdm(total=req.episodes, initial=done["succeeded"], desc=req.task, unit="demo", disable=not progress,
               leave=False)
    try:
        while done["succeeded"] < req.episodes and done["attempted"] < req.attempt_limit:
            part = CollectRequest(task=req.task, episodes=min(part_size, req.episodes - done["succeeded"]),
                                  seed=done["seed_last"] + 1 if parts else req.seed, cameras=req.cameras,
                                  image_size=req.image_size, max_attempts=req.attempt_limit - done["attempted"])
            folder = part_folder(parts_dir, len(parts))
            tmp = folder.with_name(f"{folder.name}.tmp-{os.getpid()}")
            tmp.mkdir()
            try:
                summary = _collect_into(part, tmp, bar, log_every, (done["succeeded"], done["attempted"], req.episodes))
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
            os.replace(tmp, folder)
            parts.append((folder, summary))
            done = merged_summary([s for _, s in parts])
    except BaseException:
        if not parts:  # nothing finished: leave nothing behind
            shutil.rmtree(parts_dir, ignore_errors=True)
        raise
    finally:
        bar.close()
    tmp_dir = out / f".{req.task}.tmp-{os.getpid()}"
    try:
        merge_parts([f for f, _ in parts], tmp_dir)
        summary = _task_summary(req, [s for _, s in parts], part_size)
        write_json_atomic(tmp_dir / SUMMARY, summary)
        replace_dir(tmp_dir, out / req.task)
    except BaseException:
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    shutil.rmtree(parts_dir, ignore_errors=True)
    return summary


def _resumable_parts(parts_dir: Path, req: CollectRequest, part_size: int) -> list[tuple[Path, dict]]:
    """The finished parts of an earlier collection of the same request; other parts are removed."""
    plan = {**asdict(req), "cameras": list(req.cameras), "part_size": part_size}
    plan_file = parts_dir / "request.json"
    parts: list[tuple[Path, dict]] = []
    if parts_dir.is_dir():
        try:
            same = json.loads(plan_file.read_text()) == plan
        except (OSError, ValueError):
            same = False
        parts = finished_parts(parts_dir) if same else []
        keep = {f.name for f, _ in parts} | ({plan_file.name} if same else set())
        stale = [e for e in parts_dir.iterdir() if e.name not in keep]
        if not same and stale:
            print(f"{req.task}: discarding the parts of an earlier collection with other settings in {parts_dir}",
                  file=sys.stderr)
        for entry in stale:  # unfinished or foreign parts (we hold the lock: no one is writing them)
            if entry.is_dir():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)
        if parts:
            print(f"{req.task}: resuming after {sum(s['succeeded'] for _, s in parts)} demos in {len(parts)} "
                  f"finished part(s)", file=sys.stderr)
    parts_dir.mkdir(parents=True, exist_ok=True)
    if not plan_file.is_file():
        write_json_atomic(plan_file, plan)
    return parts


def _task_summary(req: CollectRequest, parts: list[dict], part_size: int) -> dict:
    counts = merged_summary(parts)
    return {
        "task": req.task,
        "attempted": counts["attempted"],
        "succeeded": counts["succeeded"],
        "requested": req.episodes,
        "success_rate": counts["succeeded"] / max(counts["attempted"], 1),
        "seconds_per_demo": counts["seconds_per_demo"],
        "seconds_total": counts["seconds_total"],
        "seed_first": req.seed,
        "seed_last": counts["seed_last"],
        "failures": counts["failures"],
        "cameras": list(req.cameras),
        "image_size": req.image_size,
        "complete": counts["succeeded"] == req.episodes,
        "parts": counts["parts"],
        "part_size": part_size,
        "provenance": provenance(),
    }


def _collect_into(req: CollectRequest, folder: Path, bar: tqdm, log_every: int = 0,
                  before: tuple[int, int, int] = (0, 0, 0)) -> dict:
    """Collect one part into `folder`; returns its summary.

    `before` is (demos kept, attempts) of the earlier parts and the task's demo total, for the
    progress line."""
    env = make_env(req.task, req.cameras, req.image_size)
    rec = record_episodes(env, folder, req.task, "maniskill-dda scripted expert: keyposes executed with mplib")
    base = env.unwrapped
    executor = KeyposeExecutor(rec)
    annotations, failures, demo_seconds = [], [], []
    attempted = 0
    start = time.perf_counter()
    obs_file = h5py.File(folder / "observations.h5", "w")
    try:
        seed = req.seed
        while len(annotations) < req.episodes and attempted < req.attempt_limit:
            t0 = time.perf_counter()
            attempted += 1
            observations: list = []
            referents: list = []
            reset_done = False
            # One attempt's crash (in the reset, the first render or the expert) is recorded as that seed's
            # failure, and the collection goes on with the next seed.
            try:
                rec.reset(seed=seed)
                reset_done = True
                observations.append(base.posed_observation())
                referents.append(referent_record(base))
                # Only the current proprio is stored per frame; histories are rebuilt from the frame sequence.

                def on_keypose(_k, frames=observations, named=referents):
                    frames.append(base.posed_observation())
                    named.append(referent_record(base))

                run = run_expert(rec, executor, on_keypose=on_keypose)
            except Exception as e:
                run = ExpertRun(success=False, failure=f"exception: {type(e).__name__}: {e}")
            if run.success:
                rec.flush_trajectory(save=True)
                episode_id = len(annotations)
                frames = [0, *run.keypose_steps]
                write_observations(obs_file.create_group(f"traj_{episode_id}"), frames, observations)
                annotations.append({
                    "episode_id": episode_id,
                    "episode_seed": seed,
                    "variation": base.variation,
                    "variation_name": base.variation_name(base.variation),
                    "template": base.template,
                    "instruction": base.instruction,
                    "keypose_steps": run.keypose_steps,
                    "keyposes": [k.to_array().tolist() for k in run.keyposes],
                    "observation_frames": frames,
                    "referents": referents,
                    "num_steps": int(run.keypose_steps[-1]),
                })
                demo_seconds.append(time.perf_counter() - t0)
                bar.update(1)
                if log_every and (before[0] + len(annotations)) % log_every == 0:
                    print(f"{req.task}: {before[0] + len(annotations)}/{before[2] or req.episodes} demos in "
                          f"{before[1] + attempted} attempts, {np.mean(demo_seconds):.1f} s/demo", file=sys.stderr,
                          flush=True)
            else:
                if reset_done:  # a reset that raised recorded nothing to drop
                    rec.flush_trajectory(save=False)
                failures.append({"episode_seed": seed, "reason": run.failure})
            bar.set_postfix(attempts=before[1] + attempted)
            seed += 1
    finally:
        obs_file.close()
        rec.close()
    total = time.perf_counter() - start
    task_cls = get_task(req.task)
    write_json_atomic(folder / "annotations.json", {
        "task": req.task,
        "num_variations": task_cls.num_variations,
        "max_keyposes": task_cls.max_keyposes,
        "cameras": list(req.cameras),
        "image_size": req.image_size,
        "episodes": annotations,
    })
    summary = {
        "task": req.task,
        "attempted": attempted,
        "succeeded": len(annotations),
        "seconds_per_demo": float(np.mean(demo_seconds)) if demo_seconds else None,
        "seconds_total": total,
        "seed_first": req.seed,
        "seed_last": seed - 1,
        "failures": failures,
    }
    write_json_atomic(folder / PART_SUMMARY, summary)
    return summary


def completed_summary(folder: Path, req: CollectRequest) -> dict | None:
    """The summary of a finished collection in `folder` that satisfies `req`, else None."""
    path = Path(folder) / SUMMARY
    if not path.is_file():
        return None
    try:
        summary = json.loads(path.read_text())
    except (ValueError, OSError):
        return None  # unreadable: collect again
    matches = (
        summary.get("complete")
        and summary.get("succeeded", 0) >= req.episodes
        and tuple(summary.get("cameras", ())) == tuple(req.cameras)
        and summary.get("image_size") == req.image_size
        and summary.get("seed_first") == req.seed
    )
    return summary if matches else None


def collect_suite(suite_name: str, out: str | os.PathLike, episodes: int | None = None, seed: int = 0,
                  image_size: int | None = None, progress: bool = True, jobs: int = 1) -> list[dict]:
    """Collect every task of a suite into `out/<task>/`, skipping tasks already completed there.

    ``jobs`` > 1 collects that many tasks at once, each in a fresh process with one torch
    thread. A task's folder appears only once all its demos are written, so an interrupted
    collection resumes at the tasks that were not finished. Summaries come in suite order.
    A play suite (CALVIN) is collected as play sequences per environment, in resumable chunks
    (`collect_play.collect_play_suite`); `image_size` defaults to the suite's.
    """
    if jobs < 1:
        raise ValueError(f"--jobs must be at least 1, got {jobs}")
    suite = get_suite(suite_name)
    suite.check_registered()
    if suite.demos_per_task == 0:
        raise ValueError(f"suite '{suite_name}' is for evaluation only ({suite.description}); it has no demos to "
                         "collect")
    image_size = image_size or suite.image_size
    if suite.play_variants:
        from maniskill_dda.data.collect_play import collect_play_suite

        return collect_play_suite(out, suite.play_variants, episodes or suite.demos_per_task, seed=seed,
                                  image_size=image_size, jobs=jobs)
    out = check_writable_dir(out)
    requests = [CollectRequest(task=t, episodes=episodes or suite.demos_per_task, seed=seed,
                               cameras=suite.cameras, image_size=image_size) for t in suite.tasks]
    for req in requests:
        req.validate()
    summaries: dict[str, dict] = {}
    todo = []
    for req in requests:
        done = completed_summary(out / req.task, req)
        if done is not None:
            summaries[req.task] = done
        else:
            todo.append(req)
    bar = tqdm(total=len(requests), initial=len(summaries), desc=suite.name, unit="task", disable=not progress)
    failed: dict[str, str] = {}  # a task whose collection raised; the others go on
    if jobs == 1:
        for req in todo:
            try:
                summaries[req.task] = collect_task(req, out, progress)
            except Exception as e:
                failed[req.task] = f"{type(e).__name__}: {e}"
            bar.update(1)
    else:
        from concurrent.futures import as_completed

        from maniskill_dda.workers import process_pool

        with process_pool(min(jobs, max(1, len(todo)))) as pool:
            futures = {pool.submit(collect_task, req, out, False, 10 if progress else 0): req for req in todo}
            for fut in as_completed(futures):
                try:
                    summaries[futures[fut].task] = fut.result()
                except Exception as e:
                    failed[futures[fut].task] = f"{type(e).__name__}: {e}"
                bar.update(1)
    bar.close()
    if failed:
        lines = "; ".join(f"{task}: {why}" for task, why in sorted(failed.items()))
        raise RuntimeError(f"collecting {len(failed)} of the {len(requests)} tasks of suite '{suite.name}' failed "
                           f"({lines}). The {len(summaries)} finished tasks are kept in {out}: run the same "
                           "command again to collect only the failed ones.")
    return [summaries[req.task] for req in requests]


def suite_demo_folders(suite_name: str, out: str | os.PathLike, per_task: int | None = None) -> list[Path]:
    """The demo folders `collect_suite(suite_name, out, per_task)` writes, for `build_training_set`."""
    suite = get_suite(suite_name)
    if suite.play_variants:
        from maniskill_dda.data.collect_play import play_demo_folders

        return play_demo_folders(out, suite.play_variants, per_task or suite.demos_per_task)
    return [Path(out) / t for t in suite.tasks]
