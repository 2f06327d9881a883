"""`mdda collect-play`: play-like demos of the CALVIN desk, chains of subtasks in ManiSkill's format.

CALVIN's training data is play: long unsegmented interaction, with language annotations on
some of its windows. Here a play sequence is one episode of `CALVIN-PlayTable-v1` whose reset
option `chain` names a chain of subtasks drawn as the chained evaluation draws them (from the
scene of the episode seed, valid in turn from whatever state the previous ones left); the
scripted experts perform them one after the other without a reset, each subtask in a random
style (`experts.draw_style`: speed and approach), so that demos of one subtask differ.

Output folder `OUT/<task>-<variant>/` (written to a temporary folder, renamed into place):
- `trajectory.h5` + `trajectory.json`: ManiSkill's format. The reset kwargs carry the chain,
  so `python -m mani_skill.trajectory.replay_trajectory` replays a sequence and counts it a
  success only if every subtask is done again in order;
- `annotations.json`: per sequence the seed, the segments (subtask and its variation index,
  instruction, the env steps where it started and was done, its style) and the keypose steps
  and commanded keyposes of the whole sequence, which `mdda build-dataset` reads like a demo's
  (each sample takes the instruction of the segment it starts in);
- `observations.h5`: posed RGB-D at the first frame and where every expert keypose ended;
- `summary.json`: attempted, succeeded, seconds per sequence, failures.
A sequence whose expert fails a subtask is not kept (its failure is in the summary).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path

import h5py
import numpy as np

from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.data.collect import make_env, record_episodes
from maniskill_dda.data.observation_store import write_observations
from maniskill_dda.io import check_writable_dir, remove_stale_temp_dirs, replace_dir, write_json_atomic
from maniskill_dda.provenance import provenance
from maniskill_dda.seeds import check_demo_seeds

PLAY_TASK = "CALVIN-PlayTable-v1"
#: a play suite is collected in chunks of this many sequences (an interruption loses at most one chunk)
PLAY_CHUNK = 25
#: chunk k of a play suite starts at seed `seed + CHUNK_SEED_STRIDE * k`
CHUNK_SEED_STRIDE = 1000


def collect_play(out: str | os.PathLike, variant: str, sequences: int, seed: int = 0, length: int = 5,
                 cameras: tuple[str, ...] = ("static", "gripper"), image_size: int = 84) -> dict:
    """Collect `sequences` play sequences of `length` subtasks on environment `variant` into
    `out/CALVIN-PlayTable-v1-<variant>/`; returns the summary (see the module docstring)."""
    from maniskill_dda.tasks.calvin.constants import VARIANTS

    if variant not in VARIANTS:
        raise ValueError(f"unknown CALVIN environment {variant!r}; choose from {sorted(VARIANTS)}")
    if sequences < 1 or length < 1:
        raise ValueError(f"--sequences and --length must be at least 1, got {sequences} and {length}")
    attempts = 2 * sequences + 5
    check_demo_seeds(seed, attempts)
    out = check_writable_dir(out)
    final = out / f"{PLAY_TASK}-{variant}"
    remove_stale_temp_dirs(out, f".{final.name}")
    tmp = out / f".{final.name}.tmp-{os.getpid()}"
    tmp.mkdir(parents=True, exist_ok=False)
    try:
        summary = _collect_into(tmp, variant, sequences, seed, length, tuple(cameras), image_size, attempts)
        replace_dir(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _collect_into(folder: Path, variant: str, sequences: int, seed: int, length: int,
                  cameras: tuple[str, ...], image_size: int, attempts: int) -> dict:
    from maniskill_dda.tasks.calvin.experts import draw_style, styled
    from maniskill_dda.tasks.calvin.subtasks import SUBTASK_NAMES

    env = make_env(PLAY_TASK, cameras, image_size, env_variant=variant)
    rec = record_episodes(env, folder, PLAY_TASK, "maniskill-dda play: chains of scripted subtask experts in random "
                          "styles")
    base = env.unwrapped
    executor = KeyposeExecutor(rec)
    kept, failures, seconds = [], [], []
    obs_file = h5py.File(folder / "observations.h5", "w")
    s = seed
    try:
        while len(kept) < sequences and s < seed + attempts:
            t0 = time.perf_counter()
            rng = np.random.default_rng([s, 2])
            base.reset(seed=s)  # the unpinned scene of the seed, to draw the chain in (not recorded)
            chain = base.sample_chain(rng, length)
            templates = [int(rng.integers(len(base.subtask_instructions(n)))) for n in chain]
            rec.reset(seed=s, options={"chain": chain, "templates": templates})
            executor.reset()
            base.kinematics, base.joint_state = executor.ik, executor.qpos
            observations, keypose_steps, keyposes, styles = [base.posed_observation()], [], [], []
            failure = None
            for index, name in enumerate(chain):
                style = draw_style(rng)
                styles.append({"speed": style.speed, "approach": list(style.approach)})
                executor.set_speed(style.speed)
                for keypose in styled(base.expert_keyposes(), style):
                    outcome = executor.execute(keypose)
                    keypose_steps.append(int(base.elapsed_steps[0]))
                    keyposes.append(keypose.to_array().tolist())
                    observations.append(base.posed_observation())
                    if outcome.failure in ("ik_failed", "planning_failed", "collision"):
                        failure = f"{name}: {outcome.failure} ({outcome.detail})"
                        break
                    base.evaluate()
                    if base.chain_index > index:
                        break
                if failure is None and base.chain_index <= index:
                    failure = f"{name}: not done after its expert's last keypose"
                if failure is not None:
                    break
            if failure is None:
                rec.flush_trajectory(save=True)
                episode_id = len(kept)
                frames = [0, *keypose_steps]
                write_observations(obs_file.create_group(f"traj_{episode_id}"), frames, observations)
                starts = [0, *base.chain_done_steps[:-1]]
                segments = [{"subtask": n, "variation": SUBTASK_NAMES.index(n), "template": t,
                             "instruction": base.subtask_instructions(n)[t], "start_step": a, "done_step": b,
                             "style": st}
                            for n, t, a, b, st in zip(chain, templates, starts, base.chain_done_steps, styles,
                                                      strict=True)]
                kept.append({
                    "episode_id": episode_id, "episode_seed": s, "env_variant": variant, "segments": segments,
                    # the first segment's, for tools that read one instruction per episode
                    "variation": segments[0]["variation"], "template": segments[0]["template"],
                    "instruction": segments[0]["instruction"],
                    "keypose_steps": keypose_steps, "keyposes": keyposes, "observation_frames": frames,
                    "num_steps": int(base.elapsed_steps[0]),
                })
                seconds.append(time.perf_counter() - t0)
            else:
                rec.flush_trajectory(save=False)
                failures.append({"episode_seed": s, "chain": chain, "reason": failure})
            s += 1
    finally:
        obs_file.close()
        rec.close()
    write_json_atomic(folder / "annotations.json", {
        "task": PLAY_TASK, "env_variant": variant, "kind": "play", "chain_length": length,
        "cameras": list(cameras), "image_size": image_size, "episodes": kept})
    summary = {"task": PLAY_TASK, "env_variant": variant, "attempted": s - seed, "succeeded": len(kept),
               "requested": sequences, "seconds_per_sequence": float(np.mean(seconds)) if seconds else None,
               "seed_first": seed, "seed_last": s - 1, "failures": failures, "cameras": list(cameras),
               "image_size": image_size, "complete": len(kept) == sequences, "provenance": provenance()}
    write_json_atomic(folder / "summary.json", summary)
    return summary


def _chunks(variants: tuple[str, ...], sequences: int) -> list[tuple[str, int, int]]:
    """(variant, chunk index, sequences) of a play suite's collection."""
    n = -(-sequences // PLAY_CHUNK)
    return [(v, k, min(PLAY_CHUNK, sequences - k * PLAY_CHUNK)) for v in variants for k in range(n)]


def play_demo_folders(out: str | os.PathLike, variants: tuple[str, ...], sequences: int) -> list[Path]:
    """The chunk folders of a play suite's collection in `out` (each holds `CALVIN-PlayTable-v1-<variant>`)."""
    return [Path(out) / f"{v}-{k}" for v, k, _ in _chunks(variants, sequences)]


def _chunk_done(folder: Path, variant: str, sequences: int, seed: int, image_size: int) -> dict | None:
    path = folder / f"{PLAY_TASK}-{variant}" / "summary.json"
    try:
        summary = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    ok = (summary.get("complete") and summary.get("succeeded", 0) >= sequences
          and summary.get("seed_first") == seed and summary.get("image_size") == image_size)
    return summary if ok else None


def collect_play_suite(out: str | os.PathLike, variants: tuple[str, ...], sequences: int, seed: int = 0,
                       image_size: int = 84, jobs: int = 1) -> list[dict]:
    """Collect `sequences` play sequences per environment in `variants` into `out`, resumably: in chunks
    of `PLAY_CHUNK` (`out/<variant>-<k>/`, seeds from `seed + 1000 k`); a finished chunk is skipped and
    `jobs` > 1 collects that many chunks at once (one process each). Returns the chunks' summaries."""
    out = check_writable_dir(out)
    plan = [(v, k, n, out / f"{v}-{k}", seed + CHUNK_SEED_STRIDE * k) for v, k, n in _chunks(variants, sequences)]
    summaries: dict[tuple[str, int], dict] = {}
    todo = []
    for v, k, n, folder, s in plan:
        done = _chunk_done(folder, v, n, s, image_size)
        if done is not None:
            summaries[(v, k)] = done
        else:
            todo.append((v, k, n, folder, s))
    if jobs == 1:
        for v, k, n, folder, s in todo:
            summaries[(v, k)] = collect_play(folder, v, n, seed=s, image_size=image_size)
    else:
        from concurrent.futures import as_completed

        from maniskill_dda.workers import process_pool

        with process_pool(min(jobs, max(1, len(todo)))) as pool:
            futures = {pool.submit(collect_play, folder, v, n, s, 5, ("static", "gripper"), image_size): (v, k)
                       for v, k, n, folder, s in todo}
            for fut in as_completed(futures):
                summaries[futures[fut]] = fut.result()
    return [summaries[(v, k)] for v, k, *_ in plan]
