"""`mdda`: the command-line interface.

`mdda --help` (or `mdda` alone) lists the subcommands of :data:`SUBCOMMANDS` with their one-line
summaries without importing any of them: no torch, no ManiSkill, so it answers at once. `mdda SUB
...` imports SUB's function alone and builds its parser with tyro. Every flag's help comes from
its function's "Args:" section; the flags named in :data:`CHOICES` (task, suite, policy, preset,
family) end it with what is registered when the command runs (:func:`parser_function`).

`--import MODULE` is global: `main` takes it out of the command line and imports MODULE first
(`maniskill_dda.plugins`). A flag that was renamed (:data:`RENAMED`) is an error naming the new one.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import io
import json
import os
import re
import sys
import textwrap
import tokenize
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from maniskill_dda.kernels import pin_cpu_kernels


def tasks(
    suite: str | None = None,
    family: str | None = None,
    json_output: Annotated[bool, tyro.conf.arg(name="json", help="print the rows as JSON instead of a table")] = False,
) -> None:
    """List the registered tasks of every family: variations, keyposes, cameras, an example instruction.

    Args:
        suite: list only this suite's tasks, with its cameras (see tasks/suites.py).
        family: list only this family's tasks (a family follows one protocol: rlbench single
            instructions, calvin chains of instructions, ...).
    """
    from maniskill_dda.tasks import get_suite, get_task
    from maniskill_dda.tasks.common.registry import FAMILIES

    if family is not None and family not in FAMILIES:
        raise ValueError(f"unknown task family '{family}'; families: {', '.join(sorted(FAMILIES))} (or drop --family)")
    s = None
    if suite is not None:
        s = get_suite(suite)
        s.check_registered()
        uids = list(s.tasks)
    else:
        uids = sorted((u for members in FAMILIES.values() for u in members), key=lambda u: (get_task(u).task_family, u))
    rows = []
    for uid in uids:
        cls = get_task(uid)
        if family is not None and cls.task_family != family:
            continue
        rows.append({
            "task": uid,
            "family": cls.task_family,
            "variations": cls.num_variations,
            "max_keyposes": cls.max_keyposes,
            "cameras": list(s.cameras) if s is not None else list(cls.available_cameras),
            "camera_setups": ({"multi_view": list(cls.available_cameras), "single_view": ["front"]}
                              if cls.task_family == "rlbench" else {"default": list(cls.available_cameras)}),
            "example_instruction": cls.instructions(0)[0],
        })
    if json_output:
        print(json.dumps(rows, indent=2))
        return
    if s is not None:
        print(f"suite {s.name}: {s.description}")
    header = (f"{'task':<31} {'family':<10} {'variations':>10} {'max keyposes':>12}  {'cameras':<44} "
              "example instruction")
    print(header)
    print("-" * len(header))
    for r in rows:
        if s is None and len(r["camera_setups"]) > 1:  # e.g. "multi-view (4 cameras) / single-view (front)"
            cams = " / ".join(f"{setup.replace('_', '-')} ({f'{len(c)} cameras' if len(c) > 1 else c[0]})"
                              for setup, c in r["camera_setups"].items())
        else:
            cams = "+".join(r["cameras"])
        print(f"{r['task']:<31} {r['family']:<10} {r['variations']:>10} {r['max_keyposes']:>12}  {cams:<44} "
              f"{r['example_instruction']}")
    print("-" * len(header))
    total = f"total ({len(rows)} task{'s' * (len(rows) != 1)})"
    print(f"{total:<31} {'':<10} {sum(r['variations'] for r in rows):>10}")
    classes = [get_task(r["task"]) for r in rows]
    for fam in sorted({c.task_family for c in classes}):
        members = [c for c in classes if c.task_family == fam]
        differ = [c for c in members if getattr(c, "benchmark_variations", None) is not None]
        if differ:  # e.g. RLBench's 249 for PerAct's 18 tasks
            theirs = sum(getattr(c, "benchmark_variations", None) or c.num_variations for c in members)
            names = ", ".join(f"{c.__name__.removesuffix('Env')} {c.num_variations} (theirs {c.benchmark_variations})"
                              for c in differ)
            print(f"{'benchmark count':<31} {fam:<10} {theirs:>10}  where ours differ: {names}; see each task's "
                  "docstring")


def collect(
    out: Path,
    task: str | None = None,
    suite: str | None = None,
    demos: int | None = None,
    seed: int = 0,
    cameras: tuple[str, ...] | None = None,
    image_size: int | None = None,
    overwrite: bool = False,
    jobs: int = 1,
) -> None:
    """Collect scripted-expert demos of --task (or of every task of --suite, resumably) into OUT/TASK.

    Demos are in ManiSkill's trajectory format, with keypose annotations, posed RGB-D
    observations at each keypose and a summary. A suite uses its own cameras and demo count;
    rerunning it skips tasks already complete (a CALVIN play suite collects play sequences per
    environment at 84 px).

    Args:
        out: folder to write the task folders into.
        task: the task to collect (see `mdda tasks`); give it or --suite.
        suite: collect every task of this suite, resumably; give it or --task.
        demos: successful demos per task (default 10, or the suite's own count; for a CALVIN play
            suite, play sequences per environment).
        seed: first episode seed; each attempt takes the next one.
        cameras: cameras to record (default: every camera of the task; a suite uses its own).
        image_size: square image side in pixels (default 128, or the suite's own).
        overwrite: replace an existing OUT/TASK folder.
        jobs: collect this many tasks of --suite at once, one process each.
    """
    from maniskill_dda.data.collect import CollectRequest, collect_suite, collect_task
    from maniskill_dda.tasks import get_task

    if (task is None) == (suite is None):
        raise ValueError("give exactly one of --task T or --suite NAME (see `mdda tasks`)")
    if jobs != 1 and suite is None:
        raise ValueError("--jobs applies to --suite collections (one process per task)")
    if demos is not None and demos < 1:
        raise ValueError(f"--demos must be at least 1, got {demos}")
    if suite is not None:
        summaries = collect_suite(suite, out, episodes=demos, seed=seed, image_size=image_size, jobs=jobs)
    else:
        req = CollectRequest(task=task, episodes=demos or 10, seed=seed,
                             cameras=tuple(cameras if cameras is not None else get_task(task).available_cameras),
                             image_size=image_size or 128)
        req.validate()
        if (Path(out) / task).exists() and not overwrite:
            raise ValueError(f"{Path(out) / task} already exists; pass --overwrite or choose another --out")
        summaries = [collect_task(req, out)]
    print_summary(summaries)
    incomplete = [s for s in summaries if not s["complete"]]
    if incomplete:
        raise RuntimeError("; ".join(
            f"{s['task']}: only {s['succeeded']}/{s['requested']} demos in {s['attempted']} attempts"
            for s in incomplete))


def collect_play(
    out: Path,
    env_variant: str,
    sequences: int = 10,
    seed: int = 0,
    subtasks_per_sequence: int = 5,
    image_size: int = 84,
) -> None:
    """Collect CALVIN play: sequences of subtasks on one desk, each subtask done by its scripted expert.

    Writes OUT/CALVIN-PlayTable-v1-VARIANT: --sequences play sequences, each a chain of
    --subtasks-per-sequence subtasks done one after the other without a reset, each in a random
    style, in ManiSkill's trajectory format with per-segment language.

    Args:
        out: folder to write OUT/CALVIN-PlayTable-v1-VARIANT into.
        env_variant: the CALVIN environment, A, B, C or D.
        sequences: successful play sequences to collect (each one episode: a chain of subtasks).
        seed: first sequence seed; each attempt takes the next one.
        subtasks_per_sequence: subtasks chained in each play sequence.
        image_size: square image side in pixels.
    """
    from maniskill_dda.data.collect_play import collect_play as collect

    if sequences < 1 or subtasks_per_sequence < 1:
        raise ValueError(f"--sequences and --subtasks-per-sequence must be at least 1, got {sequences} and "
                         f"{subtasks_per_sequence}")
    s = collect(out, env_variant, sequences, seed=seed, length=subtasks_per_sequence, image_size=image_size)
    spd = f"{s['seconds_per_sequence']:.1f}" if s["seconds_per_sequence"] is not None else "-"
    print(f"CALVIN-PlayTable-v1-{env_variant}: {s['succeeded']}/{s['attempted']} sequences, {spd} s per sequence")
    if not s["complete"]:
        raise RuntimeError(f"only {s['succeeded']}/{s['requested']} sequences in {s['attempted']} attempts")


def print_summary(summaries: list[dict]) -> None:
    """Print collection summaries as a table."""
    print(f"{'task':<31} {'succeeded':>9} {'attempted':>9} {'s/demo':>7}")
    for s in summaries:
        seconds = s.get("seconds_per_demo", s.get("seconds_per_sequence"))
        spd = f"{seconds:.2f}" if seconds is not None else "-"
        name = s["task"] + (f" {s['env_variant']}" if "env_variant" in s else "")
        print(f"{name:<31} {s['succeeded']:>9} {s['attempted']:>9} {spd:>7}")


DEMO_CHECKPOINT = Path("leaderboard/checkpoints/3dda_cpu_foundation")
DEMO_RESULT = Path("leaderboard/results/3dda_cpu_foundation.json")
#: re-evaluations of committed results on other platforms, `<result stem>.<cpu isa>-<torch kernels>.json`
PLATFORM_RESULTS = Path("leaderboard/platforms")


def demo(episodes: int = 3, checkpoint: Path = DEMO_CHECKPOINT, reference: Path = DEMO_RESULT,
         out: Path = Path("runs/demo")) -> None:
    """The main job: evaluate the committed 3D Diffuser Actor checkpoint and the oracle; print the table.

    Both run on the committed result's tasks (without one: every task the checkpoint was trained on),
    --episodes held-out episodes each.
    The episodes are the first ones of the committed leaderboard run (same seeds), so the
    demo also reports whether it reproduced that run's outcome on each of them: against the
    committed record made on this platform where there is one (leaderboard/platforms/), else
    against the committed result, saying how far outcomes differ across platforms. It runs
    torch on one thread, as the committed records were made (the leaderboard's workers use one
    each): the thread count changes how reductions round.

    Args:
        episodes: held-out episodes per task.
        checkpoint: the run folder of the checkpoint to evaluate.
        reference: the committed result whose outcomes the run should reproduce.
        out: folder for the two result JSONs (rewritten, not resumed).
    """
    import torch

    from maniskill_dda.evaluation import evaluate, load_checkpoint_policy, make_policy
    from maniskill_dda.io import read_json
    from maniskill_dda.report import markdown_table, table_rows

    if not (Path(checkpoint) / "best").is_dir() and not (Path(checkpoint) / "last").is_dir():
        raise ValueError(f"no committed checkpoint at {checkpoint}; run from the repository root or pass --checkpoint")
    policy = load_checkpoint_policy(checkpoint)
    reference = Path(reference)
    # the committed result's tasks: a suite may have moved to another version of a trained task's scene
    committed = read_json(reference, "result") if reference.is_file() else None
    tasks = list(committed["settings"]["tasks"] if committed is not None else policy.stats.tasks)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        for name, target in (("3dda", checkpoint), ("oracle", make_policy("oracle"))):
            path = out / f"{name}.json"
            path.unlink(missing_ok=True)  # a demo re-evaluates rather than resuming an older run
            results.append(evaluate(target, tasks, episodes, 0, path, progress=True))
    finally:
        torch.set_num_threads(threads)
    print(markdown_table(table_rows(results)), end="")
    if committed is not None:
        others = sorted(PLATFORM_RESULTS.glob(f"{reference.stem}.*.json"))
        print_reproduction(results[0], [(reference, committed), *((p, read_json(p, "result")) for p in others)])
    print(f"results: {out}")


def outcomes(result: dict) -> dict[tuple[str, int], bool]:
    """Episode outcomes of a result by (task, seed)."""
    return {(e["task"], e["seed"]): e["success"] for e in result["episodes"]}


def print_reproduction(mine: dict, references: list[tuple[Path, dict]]) -> None:
    """How many of `mine`'s episode outcomes equal a committed record's on the same seeds, and which differ.

    The record made on this platform is the reference where one exists: there every outcome is
    expected to match. Otherwise the first record is, and the message says that it comes from
    another platform and how many outcomes the committed records of two platforms share.
    """
    from maniskill_dda.provenance import describe_platform, platform_differences

    here = mine["provenance"].get("platform")
    same = [(p, r) for p, r in references if not platform_differences(r["provenance"].get("platform"), here, True)]
    path, ref = same[0] if same else references[0]
    theirs, ours = outcomes(ref), outcomes(mine)
    shared = [k for k in ours if k in theirs]
    differ = [k for k in shared if theirs[k] != ours[k]]
    print(f"reproduced {len(shared) - len(differ)}/{len(shared)} episode outcomes of the committed result {path}")
    for task, seed in differ:
        print(f"  differs: {task} seed {seed}: committed {'success' if theirs[(task, seed)] else 'failure'}, "
              f"now {'success' if ours[(task, seed)] else 'failure'}")
    if same:
        print(f"  it was made on this platform ({describe_platform(here)}): every outcome is expected to match, so a "
              "difference comes from the code or the data")
        return
    print(f"  it was made on another platform ({describe_platform(ref['provenance'].get('platform'))}; this run: "
          f"{describe_platform(here)}); outcomes are reproducible per platform, not across platforms")
    for other_path, other in references[1:]:
        b = outcomes(other)
        both = [k for k in theirs if k in b]
        agree = sum(theirs[k] == b[k] for k in both)
        print(f"  expected difference: the committed records of {path.name} and {other_path.name} "
              f"({describe_platform(other['provenance'].get('platform'))}) agree on {agree}/{len(both)} outcomes")
    if len(references) == 1:
        print("  how far outcomes differ across platforms has not been measured for this result: a record made "
              f"on another platform goes in {PLATFORM_RESULTS}/ (see leaderboard/PROTOCOL.md)")


def parse_env_kwargs(items: tuple[str, ...]) -> dict[str, Any]:
    """`KEY=VALUE` strings as a dict; a VALUE that parses as JSON (a number, true, a list) is that value."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--env-kwargs takes KEY=VALUE items, got '{item}' (e.g. --env-kwargs env_variant=D)")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def eval_(
    out: Path,
    task: tuple[str, ...] = (),
    suite: str | None = None,
    checkpoint: Path | None = None,
    policy: str | None = None,
    preset: str | None = None,
    episodes: int = 25,
    seed: int = 0,
    video: Path | None = None,
    depth_noise: float = 0.0,
    sampler: Literal["ddpm", "ddim"] | None = None,
    sampler_steps: int | None = None,
    env_kwargs: tuple[str, ...] = (),
    add_tasks: bool = False,
    threads: int = 1,
) -> None:
    """Evaluate --checkpoint RUN (or a registered --policy such as `oracle`) in closed loop on --task T...

    Episode seeds are held out from every demo (1 000 000 + SEED + i). The result JSON at
    --out is rewritten after every episode; rerunning with the same --out resumes, skipping
    finished episodes (with more --episodes it adds episodes). A CALVIN task's episodes are
    chains of 5 instructions. The policy runs on one torch thread by default, as the committed
    results were made: the thread count changes outcomes (it is recorded in the result's platform),
    and on a 2-core machine two torch threads wait on the renderer's and each other.

    Args:
        out: the result .json file; an existing one is resumed.
        task: the tasks to evaluate on (see `mdda tasks`); give them or --suite.
        suite: evaluate on every task of this suite (a registered name or a suite .toml file), with its
            constructor settings (e.g. CALVIN's held-out environment).
        checkpoint: a run folder written by `mdda train` (give it or --policy).
        policy: a registered policy to evaluate, e.g. oracle; next to --checkpoint it must be the checkpoint's own.
        preset: the --policy's preset (not with --checkpoint, which carries its own config).
        episodes: held-out episodes per task (on a CALVIN task an episode is a chain of 5 instructions).
        seed: evaluation seed; episode i of a task has seed 1 000 000 + SEED + i.
        video: folder to write an mp4 per episode into.
        depth_noise: sigma in metres of Gaussian noise added to every observed xyz point.
        sampler: a diffusion policy's sampler.
        sampler_steps: a diffusion policy's number of denoising steps.
        env_kwargs: KEY=VALUE items for every task's constructor (values parsed as JSON), e.g. env_variant=D.
        add_tasks: resume an --out that holds other tasks, adding these tasks to it.
        threads: torch threads for the policy (0: torch's default).
    """
    import torch

    from maniskill_dda.evaluation import evaluate, make_policy

    if threads < 0:
        raise ValueError(f"--threads must be >= 0 (0: torch's default), got {threads}")
    if threads:
        torch.set_num_threads(threads)
    from maniskill_dda.report import chain_table, markdown_table, table_rows

    if checkpoint is None and policy is None:
        raise ValueError("give --checkpoint RUN (a trained policy) or --policy NAME (e.g. --policy oracle)")
    if bool(task) == (suite is not None):
        raise ValueError("give the tasks to evaluate on as --task T... or --suite NAME (not both)")
    kwargs = parse_env_kwargs(env_kwargs)
    if suite is not None:
        from maniskill_dda.tasks import get_suite

        chosen = get_suite(suite)
        chosen.check_registered()
        task, kwargs = tuple(chosen.tasks), {**chosen.env_kwargs, **kwargs}
    if checkpoint is not None:
        if preset is not None:
            raise ValueError("--preset applies to --policy alone (a checkpoint carries its own config)")
        if policy is not None:
            _check_checkpoint_policy(checkpoint, policy)
    target = checkpoint if checkpoint is not None else make_policy(policy, preset)
    result = evaluate(target, list(task), episodes, seed, out, video_dir=video, depth_noise=depth_noise,
                      sampler=sampler, sampler_steps=sampler_steps, progress=True,
                      env_kwargs=kwargs or None, add_tasks=add_tasks)
    rows = table_rows([result])
    print((markdown_table(rows) if rows else "") + chain_table([result]), end="")
    print(f"results: {out}")


def _check_checkpoint_policy(checkpoint: Path, policy: str) -> None:
    """--policy next to --checkpoint must name the checkpoint's own policy."""
    from maniskill_dda.policies.checkpoint import read_configs, resolve_checkpoint

    if not Path(checkpoint).is_dir():
        raise ValueError(f"checkpoint folder not found: {checkpoint} (give a run folder written by `mdda train`)")
    held = read_configs(resolve_checkpoint(checkpoint))[0].name
    if held != policy:
        raise ValueError(f"--checkpoint {checkpoint} holds a '{held}' policy, not '{policy}': drop --policy "
                         "(a checkpoint names its own) or give the checkpoint you meant")


def merge_results(shards: tyro.conf.Positional[tuple[Path, ...]], out: Path,
                  allow_mixed_commits: bool = False) -> None:
    """Merge the result shards of one evaluation into --out.

    The shards hold the same checkpoint and settings and other tasks or episode seeds, e.g. run
    by parallel `mdda eval --seed S --episodes N` processes.

    Args:
        shards: the result JSONs to merge.
        out: the merged result .json file.
        allow_mixed_commits: merge shards from different git commits (the merged provenance lists each).
    """
    from maniskill_dda.evaluation import merge_results as merge

    merged = merge(shards, out, allow_mixed_commits=allow_mixed_commits)
    print(f"merged {len(shards)} shards: {len(merged['episodes'])} episodes, tasks {merged['settings']['tasks']}, "
          f"{merged['settings']['episodes']} per task -> {out}")


def report(results: tuple[Path, ...], out: Path | None = None, readme: Path | None = None,
           plot: Path | None = None, paper: Path | None = None) -> None:
    """Tabulate result JSONs (or folders of them): success %, 95% interval, episodes per task and policy.

    Args:
        results: result JSONs, or folders of them.
        out: write the table to this file.
        readme: replace this README's leaderboard block with the table.
        plot: draw success per task with the intervals into this .png, .svg or .pdf.
        paper: paper figures file (leaderboard/paper_figures.toml): adds our per-task success next to the
            published figures and fills the README's paper block.
    """
    from maniskill_dda.report import report as make_report

    text = make_report(results, out, readme, plot, paper)
    print(text, end="")
    for target in (out, readme, plot):
        if target is not None:
            print(f"written to {target}")


def _parse_overrides(items: tuple[str, ...]) -> dict:
    overrides = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"--set expects KEY=VALUE, got '{item}'")
        key, value = item.split("=", 1)
        try:
            overrides[key] = json.loads(value)
        except json.JSONDecodeError:
            overrides[key] = value
    return overrides


def train(
    policy: str,
    data: tuple[Path, ...],
    out: Path,
    preset: str | None = "cpu",
    steps: int | None = None,
    attention: Literal["relative", "absolute"] | None = None,
    resume: bool = False,
    seed: int | None = None,
    set: tuple[str, ...] = (),  # noqa: A002  (the flag is --set)
    device: Literal["cpu", "cuda", "auto"] | None = None,
    init: Path | None = None,
) -> None:
    """Train --policy on --data (training sets from `mdda build-dataset`, or demo folders) into --out RUN.

    Demo folders are turned into RUN/dataset.h5 first (reused on --resume). Checkpoints go
    to RUN/last and RUN/best, TensorBoard scalars to RUN/tb. Started by
    `torchrun --nproc_per_node N "$(which mdda)" train ...`, N processes train data-parallel
    (the batch is split over them, gradients averaged; rank 0 writes RUN).
    `mdda config --policy P --preset S` prints every key that --set takes, with its value and doc.

    Args:
        policy: the registered policy to train, e.g. 3dda.
        data: training sets from `mdda build-dataset`, or demo folders from `mdda collect`.
        out: the run folder.
        preset: the policy's preset.
        steps: optimiser steps of the run (sets the training key train_steps).
        attention: shorthand for --set attention=X (the "w/o relative attention" ablation).
        resume: continue RUN exactly where it stopped (it keeps its own settings unless overridden).
        seed: seed of the batch draws, noise and initial weights (default 0).
        set: KEY=VALUE overrides of any policy or training config field (batch_size, val_every, augment, ...;
            values parsed as JSON; `mdda config --policy P` lists every field; an unknown key is an error).
        device: where to train; auto takes cuda when available (default cpu).
        init: start from this checkpoint's weights (a fine-tune, or a config that adds modules, which
            start fresh); shorthand for --set init_from=PATH.
    """
    from maniskill_dda.train import resolve_configs, resolve_training_data
    from maniskill_dda.train import train as run_training

    overrides = _parse_overrides(set)
    if attention is not None:
        overrides["attention"] = attention
    if init is not None:
        from maniskill_dda.policies.checkpoint import resolve_checkpoint

        overrides["init_from"] = str(resolve_checkpoint(init))
    # A bad policy, preset, key or value (--steps -1) fails here, before demo folders are built into a dataset.
    resolve_configs(policy, out, preset, steps=steps, resume=resume, seed=seed, overrides=overrides, device=device)
    paths = resolve_training_data(list(data), out)
    result = run_training(policy, paths, out, preset=preset, steps=steps, resume=resume, seed=seed,
                          overrides=overrides, device=device)
    best = f"{result.best_val_position_cm:.2f} cm" if result.best_val_position_cm is not None else "n/a"
    print(f"trained to step {result.step}; last loss {result.losses[-1]:.4f}; best val position error "
          f"(worse of first and later keyposes) {best}")
    print(f"checkpoints: {out / 'last'}, {out / 'best'}")


def sweep_run(
    sweep: tyro.conf.Positional[Path],
    out: Path,
    jobs: int = 1,
    backend: Literal["local", "ray"] = "local",
    address: str | None = None,
    gpus_per_job: float = 0.0,
    dry_run: bool = False,
    data: tuple[Path, ...] | None = None,
    evaluate_only: bool = False,
    reevaluate: bool = False,
) -> None:
    """Train and evaluate every point of the sweep file SWEEP that OUT does not hold yet.

    Rerunning skips finished points and resumes interrupted ones. Then `mdda sweep report OUT`.

    Args:
        sweep: the sweep file (.toml).
        out: the sweep folder (results, runs, status).
        jobs: points run at once, each in its own process with one torch thread.
        backend: local processes, or Ray tasks.
        address: the address of a running Ray cluster (default: start a local Ray).
        gpus_per_job: GPUs per Ray task.
        dry_run: list what would run and run nothing.
        data: training data instead of the file's (training sets or demo folders, e.g. one already built).
        evaluate_only: evaluate the points whose training has finished and train nothing.
        reevaluate: evaluate every evaluation point again with today's code, from its trained weights,
            and train nothing (the previous result comes back if the new evaluation fails).
    """
    from maniskill_dda.sweeps.runner import run_sweep

    status = run_sweep(sweep, out, jobs=jobs, backend=backend, address=address, gpus_per_job=gpus_per_job,
                       dry_run=dry_run, data=tuple(map(str, data)) if data else None, evaluate_only=evaluate_only,
                       reevaluate=reevaluate)
    if dry_run:
        return
    print(f"ran {status['jobs_run']} job(s) in {status['wall_seconds']:.0f} s; failed: {len(status['failed'])}"
          + (f"; skipped after a failed training: {len(status['skipped_after_failed_training'])}"
             if status["skipped_after_failed_training"] else "")
          + (f"; waiting for their training: {len(status['waiting_for_training'])}"
             if status.get("waiting_for_training") else ""))
    for f in status["failed"]:
        print(f"  FAILED {f['kind']} {f['name']}: {f['error'].splitlines()[0]}")
    if status["failed"]:
        sys.exit(1)


def sweep_report(folder: tyro.conf.Positional[Path], out: Path | None = None, plot: Path | None = None,
                 readme: Path | None = None) -> None:
    """Tabulate a sweep folder: tables per axis, a bootstrap verdict per compared pair, and a plot.

    The tables pool Wilson intervals per task and overall, with the mean and std over seeds,
    from the result JSONs under FOLDER.

    Args:
        folder: the sweep folder (the OUT of `mdda sweep run`).
        out: the table file (default FOLDER/table.md).
        plot: the plot file (default FOLDER/plot.png).
        readme: also replace the sweep's block in this README (between its sweep:NAME markers) with a summary.
    """
    from maniskill_dda.sweeps.aggregate import sweep_report as make
    from maniskill_dda.sweeps.aggregate import write_readme_summary

    print(make(folder, out, plot), end="")
    if readme is not None:
        try:
            write_readme_summary(folder, readme)
        except ValueError as e:
            raise SystemExit(f"mdda sweep report: {readme}: {e}") from None
        print(f"README block written: {readme}")


def leaderboard_run(
    policy: str | None = None,
    file: Path = Path("leaderboard/leaderboard.toml"),
    jobs: int = 1,
    backend: Literal["local", "ray"] = "local",
    address: str | None = None,
    readme: Path = Path("README.md"),
    dry_run: bool = False,
    entry: tuple[str, ...] = (),
    reevaluate: bool = False,
) -> None:
    """Train and evaluate the leaderboard entries that lack a complete result; regenerate its tables.

    Only those of --policy P, or of --entry E ..., when given. Then leaderboard/table.md,
    plots/success.png and the README block are written again.

    Training runs go to the protocol's `runs` folder and resume there (see leaderboard/PROTOCOL.md).

    Args:
        policy: only the entries of this policy.
        file: the leaderboard file: protocol and entries.
        jobs: jobs run at once, each in its own process.
        backend: local processes, or Ray tasks.
        address: the address of a running Ray cluster (default: start a local Ray).
        readme: the README whose leaderboard block is regenerated.
        dry_run: list what would run and run nothing.
        entry: only these entries.
        reevaluate: evaluate the selected entries again with today's code, from their committed checkpoints
            (the previous result comes back if the new evaluation fails).
    """
    from maniskill_dda.sweeps.leaderboard import run_leaderboard

    status = run_leaderboard(file, policy=policy, jobs=jobs, backend=backend, address=address, readme=readme,
                             dry_run=dry_run, entries=tuple(entry), reevaluate=reevaluate)
    if not dry_run:
        print(f"trained {status['train']}, evaluated {status['eval']}, failed {len(status['failed'])}")
        for f in status["failed"]:
            print(f"  FAILED {f['kind']} {f['name']}: {f['error'].splitlines()[0]}")
        if status["failed"]:
            sys.exit(1)


# ---------------------------------------------------------------------------------------------- mdda config
def config(
    policy: str,
    preset: str | None = None,
    set: tuple[str, ...] = (),  # noqa: A002  (the flag is --set, as in `mdda train`)
    json_output: Annotated[bool, tyro.conf.arg(name="json", help="print the fields as JSON, not a table")] = False,
) -> None:
    """Print every field of --policy's config and training config: type, value and what it is for.

    The values are those after --preset and the --set overrides, validated as `mdda train` would
    validate them; every field printed is a KEY that `mdda train --set KEY=VALUE` takes.

    Args:
        policy: the registered policy whose config to print.
        preset: the preset to apply (default: none, the config's own defaults; `mdda train` takes
            --preset cpu unless told otherwise).
        set: KEY=VALUE overrides applied after the preset, as `mdda train --set` takes them (values parsed
            as JSON).
    """
    from maniskill_dda.policies.base import make_configs

    overrides = _parse_overrides(set)
    policy_config, train_config = make_configs(policy, preset, **overrides)
    rows = [*config_rows(policy_config, "policy"), *config_rows(train_config, "train")]
    if json_output:
        print(json.dumps(rows, indent=2))
        return
    applied = f"preset {preset}" if preset is not None else "no preset (the config's own defaults)"
    if overrides:
        applied += ", then --set " + " ".join(set)
    width = {k: max(len(k), *(len(r[k]) for r in rows)) for k in ("field", "type", "value")}
    for kind, cfg in (("policy", policy_config), ("train", train_config)):
        what = f"policy '{policy}' config" if kind == "policy" else "training config"
        print(f"{what} ({type(cfg).__name__}), {applied}:")
        print(f"  {'field':<{width['field']}}  {'type':<{width['type']}}  {'value':<{width['value']}}  doc")
        for r in (r for r in rows if r["config"] == kind):
            print(f"  {r['field']:<{width['field']}}  {r['type']:<{width['type']}}  {r['value']:<{width['value']}}  "
                  f"{r['doc'] or '(not documented)'}")
        print()
    print("Set any of them with `mdda train --set KEY=VALUE` (VALUE as JSON).")


def config_rows(cfg: Any, kind: str) -> list[dict[str, str]]:
    """One row per dataclass field of `cfg`: config kind, field, type, value (as JSON) and one-line doc."""
    values = cfg.to_dict()
    return [{"config": kind, "field": f.name, "type": f.type if isinstance(f.type, str) else _type_name(f.type),
             "value": json.dumps(values[f.name]), "doc": field_doc(type(cfg), f.name)}
            for f in dataclasses.fields(cfg)]


def _type_name(tp: Any) -> str:
    return tp.__name__ if isinstance(tp, type) else str(tp).replace("typing.", "")


_ENTRY = re.compile(r"^(\s*)((?:``)?\w+(?:``)?(?:\s*,\s*(?:``)?\w+(?:``)?)*)\s*:\s+(\S.*)$")


def field_doc(cls: type, name: str) -> str:
    """The one-line doc of dataclass field `name` of `cls`, from the docstrings of `cls` and its bases.

    In this order, the first found: a docstring entry ``name: text`` (Google style, in "Attributes:"
    or any other section, several names before one colon allowed); a comment on the field's own
    line; the text a ````name```` mention introduces in a docstring (````name````: text, or the
    parenthesis right after it); the sentence of the defining class's docstring, then of its
    module's docstring, whose code (````...````) names it. Its first sentence, on one line; "" if none.
    """
    classes = [c for c in cls.__mro__ if c is not object]
    for find in (_entry_doc, _comment_doc, _mention_doc):
        for c in classes:
            text = find(c, name)
            if text:
                return _first_sentence(text)
    word = re.compile(rf"``[^`]*\b{re.escape(name)}\b[^`]*``")
    owners = [c for c in classes if name in vars(c).get("__annotations__", {})]
    docs = [c.__doc__ for c in owners] + [getattr(sys.modules.get(c.__module__), "__doc__", None) for c in owners]
    for doc in filter(None, docs):
        for block in _blocks(doc):
            for sentence in _sentences(block):
                if word.search(sentence):
                    return _plain(sentence)
    return ""


def _blocks(doc: str) -> list[str]:
    """The paragraphs, docstring entries and sections of `doc`, each on one line."""
    blocks: list[list[str]] = [[]]
    for line in inspect.cleandoc(doc).splitlines():
        if not line.strip() or _ENTRY.match(line) or re.fullmatch(r"\s*[\w ]+:\s*", line):
            blocks.append([])
        if line.strip():
            blocks[-1].append(line.strip())
    return [" ".join(b) for b in blocks if b]


def _entry_doc(cls: type, name: str) -> str:
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    for i, line in enumerate(lines):
        m = _ENTRY.match(line)
        if m and name in (n.strip().strip("`") for n in m.group(2).split(",")):
            indent, text = len(m.group(1)), [m.group(3)]
            for more in lines[i + 1:]:
                deeper = len(more) - len(more.lstrip()) > indent
                if not more.strip() or not (deeper or (indent == 0 and not _ENTRY.match(more))):
                    break
                text.append(more.strip())
            return " ".join(text)
    return ""


def _comment_doc(cls: type, name: str) -> str:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # a class made at run time has no source
        return ""
    tokens = list(tokenize.generate_tokens(io.StringIO(source).readline))
    starts = (tokenize.INDENT, tokenize.DEDENT, tokenize.NEWLINE, tokenize.NL)
    for i, tok in enumerate(tokens[:-1]):
        if tok.type == tokenize.NAME and tok.string == name and tokens[i + 1].string == ":" and (
                i == 0 or tokens[i - 1].type in starts):
            for later in tokens[i + 1:]:
                if later.type == tokenize.COMMENT and later.start[0] == tok.start[0]:
                    return later.string.lstrip("#").strip()
                if later.type in (tokenize.NEWLINE, tokenize.NL):
                    break
    return ""


def _mention_doc(cls: type, name: str) -> str:
    """What follows ````name```` in the docstring of `cls`: ``: text`` (to the sentence's end) or ``(text)``.

    Other names may stand beside it (````a```` / ````b````, and before a colon also ````a````, ````b````)."""
    doc = " ".join(inspect.cleandoc(cls.__doc__ or "").split())
    other = r"``\w+``"
    colon = re.search(rf"``{re.escape(name)}``(?:\s*(?:/|,)\s*{other})*\s*:\s+(\S.*)", doc)
    before = re.search(rf"(?:{other}\s*(?:/|,)\s*)+``{re.escape(name)}``\s*:\s+(\S.*)", doc)
    for m in (colon, before):
        if m:
            return _sentences(m.group(1))[0]
    for m in re.finditer(rf"``{re.escape(name)}``(?:\s*/\s*{other})*\s*\(", doc):
        depth, start = 1, m.end()
        for j in range(start, len(doc)):
            depth += {"(": 1, ")": -1}.get(doc[j], 0)
            if depth == 0:
                return doc[start:j]
    return ""


def _sentences(text: str) -> list[str]:
    """`text` on one line, cut after every full stop outside parentheses that a capital letter follows."""
    text, out, depth, start = " ".join(text.split()), [], 0, 0
    for j, ch in enumerate(text):
        depth += {"(": 1, ")": -1}.get(ch, 0)
        if ch == "." and depth <= 0 and text[j + 1:j + 2] == " " and re.match(r"[A-Z`\"]", text[j + 2:j + 3]):
            out.append(text[start:j + 1])
            start = j + 2
    return [*out, text[start:]] if text[start:] else out


def _first_sentence(text: str) -> str:
    sentences = _sentences(text)
    return _plain(sentences[0]) if sentences else ""


def _plain(text: str) -> str:
    """`text` without reST markup: ``code`` and :role:`target` become plain words."""
    return re.sub(r":\w+:`~?([^`]+)`", r"\1", text).replace("``", "").strip()


# ---------------------------------------------------------------------------------------------- choices
def _task_choices() -> str:
    from maniskill_dda.tasks.common.registry import FAMILIES

    return "; ".join(f"{family}: {', '.join(sorted(members))}" for family, members in sorted(FAMILIES.items()))


def _suite_choices() -> str:
    from maniskill_dda.tasks import SUITES

    return f"{', '.join(sorted(SUITES))}, or the path of a suite file (.toml)"


def _family_choices() -> str:
    from maniskill_dda.tasks.common.registry import FAMILIES

    return ", ".join(sorted(FAMILIES))


def _policy_choices() -> str:
    from maniskill_dda.policies.base import POLICIES

    return ", ".join(sorted(POLICIES))


def _preset_choices() -> str:
    from maniskill_dda.policies.base import POLICIES

    return "; ".join(f"{name}: {', '.join(sorted(entry.presets)) or '(none)'}"
                     for name, entry in sorted(POLICIES.items()))


#: parameters whose help ends with the registered choices, computed when the parser is built
CHOICES: dict[str, Callable[[], str]] = {
    "task": _task_choices, "suite": _suite_choices, "family": _family_choices, "policy": _policy_choices,
    "preset": _preset_choices,
}
#: what the help shows for an optional value of these types, instead of tyro's `{None}|STR`
_METAVARS: dict[Any, str] = {int: "INT", float: "FLOAT", str: "STR", Path: "PATH"}


def parser_function(fn: Callable[..., Any]) -> Callable[..., Any]:
    """A copy of `fn` for tyro to build its parser from, with the help made explicit.

    The "Args:" entry of every parameter named in :data:`CHOICES` ends with the registered
    choices, and a parameter named there shows its name (``--task TASK``); another optional
    ``int | None`` (str, float, Path) value shows its type (``--seed INT``) rather than ``{None}|INT``.
    Calling the copy calls `fn`'s code.
    """
    hints = typing.get_type_hints(fn, include_extras=True)
    doc, annotations = fn.__doc__ or "", dict(hints)
    for name in inspect.signature(fn).parameters:
        if name in CHOICES:
            doc = _append_to_arg(doc, name, f"Choices: {CHOICES[name]()}.")
        metavar = name.upper() if name in CHOICES else _optional_metavar(hints.get(name))
        if metavar is not None and name in hints:
            if _is_variadic(hints[name]):
                metavar = f"{metavar} [{metavar} ...]"
            annotations[name] = Annotated[hints[name], tyro.conf.arg(metavar=metavar)]
    copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__, fn.__closure__)
    copy.__kwdefaults__, copy.__doc__, copy.__annotations__ = fn.__kwdefaults__, doc, annotations
    copy.__qualname__, copy.__module__ = fn.__qualname__, fn.__module__
    return copy


def _optional_inner(hint: Any) -> Any:
    """T for ``T | None`` (annotated or not), else None."""
    if typing.get_origin(hint) is Annotated:
        hint = typing.get_args(hint)[0]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and len(args) == 1:
        return args[0]
    return None


def _is_variadic(hint: Any) -> bool:
    """Whether `hint` is ``tuple[X, ...]`` (optional or annotated too): a flag that takes several values."""
    if typing.get_origin(hint) is Annotated:
        hint = typing.get_args(hint)[0]
    hint = _optional_inner(hint) or hint
    return typing.get_origin(hint) is tuple and typing.get_args(hint)[1:] == (Ellipsis,)


def _optional_metavar(hint: Any) -> str | None:
    """INT for ``int | None`` (and the other types of _METAVARS), STR for ``tuple[str, ...] | None``; else None."""
    inner = _optional_inner(hint)
    if _is_variadic(inner):
        inner = typing.get_args(inner)[0]
    return _METAVARS.get(inner)


def _append_to_arg(doc: str, name: str, text: str) -> str:
    """`doc` with `text` added at the end of the "Args:" entry of `name` (unchanged if it has none)."""
    lines = doc.splitlines()
    in_args = False
    for i, line in enumerate(lines):
        if line.strip() == "Args:":
            in_args, section_indent = True, len(line) - len(line.lstrip())
            continue
        indent = len(line) - len(line.lstrip())
        if in_args and line.strip() and indent <= section_indent:
            break  # the next section
        if in_args and re.match(rf"\s*{re.escape(name)}\s*(\([^)]*\))?:", line):
            end = i + 1
            while end < len(lines) and lines[end].strip() and len(lines[end]) - len(lines[end].lstrip()) > indent:
                end += 1
            lines.insert(end, " " * (indent + 4) + text)
            return "\n".join(lines)
    return doc


# ---------------------------------------------------------------------------------------------- the table
@dataclass(frozen=True)
class Subcommand:
    """One `mdda` subcommand: its function, or "module:function" to import when it runs, and its
    one-line summary in `mdda --help` (by default the first paragraph of the function's docstring,
    which needs the function at hand, so a "module:function" target must give one)."""

    target: Callable[..., Any] | str
    summary: str = ""

    def __post_init__(self) -> None:
        if isinstance(self.target, str) and (":" not in self.target or not self.summary):
            raise ValueError(f"subcommand target '{self.target}' must be 'module:function' and have a summary")

    def load(self, name: str) -> Callable[..., Any]:
        """The function (importing its module); a module that is not installed is a ValueError naming it."""
        if callable(self.target):
            return self.target
        from maniskill_dda.plugins import is_missing

        module, attr = self.target.split(":")
        try:
            return getattr(importlib.import_module(module), attr)
        except ModuleNotFoundError as e:
            if not is_missing(e, module):
                raise
            raise ValueError(f"`mdda {name}` is not available: its module {module} is not installed "
                             "(reinstall the package: pip install -e .)") from None

    def describe(self) -> str:
        """The one-line summary."""
        if self.summary:
            return self.summary
        first = inspect.cleandoc(self.target.__doc__ or "").split("\n\n")[0]  # type: ignore[union-attr]
        return " ".join(first.split())


@dataclass(frozen=True)
class Group:
    """A subcommand with subcommands of its own (`mdda sweep run`): its summary and its members."""

    summary: str
    members: dict[str, Subcommand]

    def describe(self) -> str:
        """The one-line summary."""
        return self.summary


#: every `mdda` subcommand, in the order `mdda --help` lists them
SUBCOMMANDS: dict[str, Subcommand | Group] = {
    "tasks": Subcommand(tasks),
    "collect": Subcommand(collect),
    "collect-play": Subcommand(collect_play),
    "build-dataset": Subcommand("maniskill_dda.data.training_set:build_dataset_cli",
                                "Build a keypose training set at OUT from demo folders (task folders or "
                                "`mdda collect` OUT folders)."),
    "train": Subcommand(train),
    "config": Subcommand(config),
    "eval": Subcommand(eval_),
    "check-task": Subcommand("maniskill_dda.check_task:check_task_cli",
                             "Run the generic conformance checks on a registered task (of this repository or "
                             "another package): reset, variations, expert, wrong outcome, cameras, replay."),
    "report": Subcommand(report),
    "merge-results": Subcommand(merge_results),
    "demo": Subcommand(demo),
    "sweep": Group("Parameter sweeps: `run` trains and evaluates the points of a sweep file, `report` "
                   "tabulates them with a verdict per compared pair.",
                   {"run": Subcommand(sweep_run), "report": Subcommand(sweep_report)}),
    "leaderboard": Group("The leaderboard: `run` trains and evaluates the entries of leaderboard/leaderboard.toml "
                         "that lack a result and regenerates its tables, plot and README block.",
                         {"run": Subcommand(leaderboard_run)}),
}

#: flags that were renamed, by subcommand: old spelling -> (new spelling, what it takes, its value's metavar)
RENAMED: dict[str, dict[str, tuple[str, str, str]]] = {
    "collect": {"--episodes": ("--demos", "successful demos per task", "N")},
    "collect-play": {"--length": ("--subtasks-per-sequence", "subtasks chained in each play sequence", "N")},
    "build-dataset": {"--demos": ("--demo-folders", "demo folders: task folders or `mdda collect` OUT folders",
                                  "FOLDER [FOLDER ...]")},
}

DESCRIPTION = "3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks."
EPILOG = ("`mdda COMMAND --help` explains a command and every flag; `--import MODULE` is global: anywhere "
          "on the line, repeatable.")


def check_renamed(command: str, args: list[str]) -> None:
    """A ValueError naming the new flag where `args` (of `mdda COMMAND`) use a renamed one."""
    for arg in args:
        if arg == "--":
            return
        old = arg.split("=", 1)[0]
        if old in RENAMED.get(command, {}):
            new, what, metavar = RENAMED[command][old]
            raise ValueError(f"`mdda {command} {old}` is now `{new}` ({what}); write {new} {metavar}")


def _parser(prog: str, description: str, members: dict[str, Subcommand | Group],
            with_import: bool) -> argparse.ArgumentParser:
    """An argparse parser that only lists `members` with their summaries (it never imports them)."""
    parser = argparse.ArgumentParser(prog=prog, description=description, epilog=EPILOG if with_import else None)
    if with_import:
        parser.add_argument("--import", metavar="MODULE", action="append", dest="imports",
                            help="import MODULE before the command runs, e.g. a task or policy module on "
                                 "PYTHONPATH that registers itself (global: anywhere on the line, repeatable)")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", dest="command")
    for name, entry in members.items():
        sub.add_parser(name, help=entry.describe().replace("%", "%%"), add_help=False)  # argparse formats with %
    return parser


def top_level_parser() -> argparse.ArgumentParser:
    """The parser of `mdda` itself: what `mdda --help` prints (every subcommand with its summary)."""
    return _parser("mdda", DESCRIPTION, SUBCOMMANDS, with_import=True)


def _list_or_fail(parser: argparse.ArgumentParser, args: list[str]) -> None:
    """Print `parser`'s help for no arguments or -h/--help, else let argparse name the unknown command."""
    if not args or args[0] in ("-h", "--help"):
        parser.print_help()
        sys.exit(0)
    parser.parse_args(args)  # an unknown command: argparse's one-line error, exit 2
    parser.error(f"unknown command '{args[0]}'")  # a known one is dispatched before this


def run_subcommand(prog: str, entry: Subcommand, args: list[str]) -> Any:
    """Build the parser of one subcommand alone (tyro), parse `args` and run it."""
    fn = entry.load(prog.removeprefix("mdda "))
    return tyro.cli(parser_function(fn), args=args, prog=prog)


# ---------------------------------------------------------------------------------------------- --import
def split_imports(args: list[str]) -> tuple[list[str], list[str]]:
    """(modules, the other arguments) of a command line: every `--import MODULE` / `--import=MODULE` before
    a `--` is taken out. A `--import` without a module is a ValueError."""
    modules, rest, i = [], [], 0
    while i < len(args):
        a = args[i]
        if a == "--":
            rest += args[i:]
            break
        if a == "--import":
            if i + 1 >= len(args) or args[i + 1].startswith("-"):
                raise ValueError("--import needs a MODULE, e.g. --import my_tasks (a module on PYTHONPATH)")
            modules.append(args[i + 1])
            i += 2
            continue
        if a.startswith("--import="):
            modules.append(a.removeprefix("--import="))
        else:
            rest.append(a)
        i += 1
    return modules, rest


def import_modules(modules: list[str]) -> None:
    """Import the `--import` modules: one that does not exist is a ValueError, one that fails to import is
    reported in one line (`maniskill_dda.plugins.import_reporting`) and the command goes on."""
    import importlib.util

    from maniskill_dda.plugins import import_reporting

    for name in modules:
        try:
            found = importlib.util.find_spec(name) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise ValueError(f"--import {name}: no module '{name}' on the Python path; put the folder that holds "
                             f"it on PYTHONPATH (PYTHONPATH=DIR mdda --import {name} ...) or install its package")
        import_reporting(name, "module", "--import")


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `mdda` console script."""
    from maniskill_dda.plugins import IMPORT_ENV

    args = sys.argv[1:] if argv is None else list(argv)
    before = os.environ.get(IMPORT_ENV)
    try:
        modules, args = split_imports(args)
        words, leaf, listing = _resolve(args)
        if leaf is not None:
            pin_cpu_kernels()  # before any --import module or the command can run a torch operation
        import_modules(modules)
        if modules:  # worker processes (--jobs N) import them too
            os.environ[IMPORT_ENV] = ",".join([*filter(None, (before or "").split(",")), *modules])
        if leaf is None:
            _list_or_fail(listing, args[len(words):])
        else:
            command = " ".join(words)
            check_renamed(command, args[len(words):])
            run_subcommand(f"mdda {command}", leaf, args[len(words):])
    except (ValueError, KeyError, OSError, RuntimeError) as e:
        print(f"mdda: error: {e}", file=sys.stderr)
        sys.exit(2)
    finally:
        if before is None:
            os.environ.pop(IMPORT_ENV, None)
        else:
            os.environ[IMPORT_ENV] = before


def _resolve(args: list[str]) -> tuple[list[str], Subcommand | None, argparse.ArgumentParser | None]:
    """(the command words, the subcommand they name, None) for a command to run, or (the words so far,
    None, the parser that lists what may follow them) for a listing or an unknown command."""
    entry = SUBCOMMANDS.get(args[0]) if args else None
    if entry is None:
        return [], None, top_level_parser()
    if isinstance(entry, Subcommand):
        return args[:1], entry, None
    member = entry.members.get(args[1]) if len(args) > 1 else None
    if member is None:
        return args[:1], None, _parser(f"mdda {args[0]}", entry.summary, dict(entry.members), False)
    return args[:2], member, None


if __name__ == "__main__":
    main()
