"""`mdda`: the command-line interface (tyro subcommands).

Every parameter's help comes from its function's "Args:" section. `--import MODULE` is global:
`main` takes it out of the command line and imports MODULE first (`maniskill_dda.plugins`).
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Literal

import tyro

from maniskill_dda.kernels import pin_cpu_kernels
from maniskill_dda.tasks.rlbench.base import RLBENCH_CAMERAS


def tasks(
    suite: str | None = None,
    json_output: Annotated[bool, tyro.conf.arg(name="json", help="print the rows as JSON instead of a table")] = False,
) -> None:
    """List the registered tasks (or one suite's): variations, keyposes, cameras, an example instruction.

    Args:
        suite: list only this suite's tasks, with its cameras (see tasks/suites.py).
    """
    from maniskill_dda.tasks import TASKS, get_suite, get_task

    if suite is not None:
        s = get_suite(suite)
        s.check_registered()
        uids, cameras = list(s.tasks), list(s.cameras)
    else:
        uids, cameras = sorted(TASKS), list(RLBENCH_CAMERAS)
    rows = []
    for uid in uids:
        cls = get_task(uid)
        rows.append({
            "task": uid,
            "variations": cls.num_variations,
            "max_keyposes": cls.max_keyposes,
            "cameras": cameras,
            "camera_setups": ({"multi_view": list(RLBENCH_CAMERAS), "single_view": ["front"]}
                              if cls.task_family == "rlbench" else {"default": list(cls.available_cameras)}),
            "example_instruction": cls.instructions(0)[0],
        })
    if json_output:
        print(json.dumps(rows, indent=2))
        return
    if suite is not None:
        print(f"suite {s.name}: {s.description}")
    header = f"{'task':<31} {'variations':>10} {'max keyposes':>12}  {'cameras':<44} example instruction"
    print(header)
    print("-" * len(header))
    for r in rows:
        cams = "+".join(r["cameras"]) if suite is not None else "multi-view (4 cameras) / single-view (front)"
        print(f"{r['task']:<31} {r['variations']:>10} {r['max_keyposes']:>12}  {cams:<44} {r['example_instruction']}")
    print("-" * len(header))
    print(f"{f'total ({len(rows)} tasks)':<31} {sum(r['variations'] for r in rows):>10}")
    classes = [get_task(r["task"]) for r in rows]
    differ = [c for c in classes if c.benchmark_variations is not None]
    if differ:  # e.g. RLBench's 249 for PerAct's 18 tasks
        theirs = sum(c.benchmark_variations or c.num_variations for c in classes)
        names = ", ".join(f"{c.__name__.removesuffix('Env')} {c.num_variations} (theirs {c.benchmark_variations})"
                          for c in differ)
        print(f"{'benchmark count':<31} {theirs:>10}  where ours differ: {names}; see each task's docstring")


def collect(
    out: Path,
    task: str | None = None,
    suite: str | None = None,
    episodes: int | None = None,
    seed: int = 0,
    cameras: tuple[str, ...] = RLBENCH_CAMERAS,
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
        episodes: successful demos per task (default 10, or the suite's own count).
        seed: first episode seed; each attempt takes the next one.
        cameras: cameras to record (a suite uses its own).
        image_size: square image side in pixels (default 128, or the suite's own).
        overwrite: replace an existing OUT/TASK folder.
        jobs: collect this many tasks of --suite at once, one process each.
    """
    from maniskill_dda.data.collect import CollectRequest, collect_suite, collect_task

    if (task is None) == (suite is None):
        raise ValueError("give exactly one of --task T or --suite NAME (see `mdda tasks`)")
    if jobs != 1 and suite is None:
        raise ValueError("--jobs applies to --suite collections (one process per task)")
    if suite is not None:
        summaries = collect_suite(suite, out, episodes=episodes, seed=seed, image_size=image_size, jobs=jobs)
    else:
        req = CollectRequest(task=task, episodes=episodes or 10, seed=seed, cameras=tuple(cameras),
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
    length: int = 5,
    image_size: int = 84,
) -> None:
    """Collect play-like demos of the CALVIN desk (environment --env-variant A-D) into
    OUT/CALVIN-PlayTable-v1-VARIANT: --sequences chains of --length subtasks, each done by its
    scripted expert in a random style, in ManiSkill's trajectory format with per-segment language.

    Args:
        out: folder to write OUT/CALVIN-PlayTable-v1-VARIANT into.
        env_variant: the CALVIN environment, A, B, C or D.
        sequences: successful play sequences to collect.
        seed: first sequence seed; each attempt takes the next one.
        length: subtasks per sequence.
        image_size: square image side in pixels.
    """
    from maniskill_dda.data.collect_play import collect_play as collect

    s = collect(out, env_variant, sequences, seed=seed, length=length, image_size=image_size)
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
    """The main job: evaluate the committed 3D Diffuser Actor checkpoint and the oracle on every task it
    was trained on, --episodes held-out episodes each, and print the success table.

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
    tasks = list(policy.stats.tasks)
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
    reference = Path(reference)
    if reference.is_file():
        paths = [reference, *sorted(PLATFORM_RESULTS.glob(f"{reference.stem}.*.json"))]
        print_reproduction(results[0], [(p, read_json(p, "result")) for p in paths])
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
    task: tuple[str, ...],
    out: Path,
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
) -> None:
    """Closed-loop evaluation of --checkpoint RUN (or a registered --policy such as `oracle`) on --task T...

    Episode seeds are held out from every demo (1 000 000 + SEED + i). The result JSON at
    --out is rewritten after every episode; rerunning with the same --out resumes, skipping
    finished episodes (with more --episodes it adds episodes). A CALVIN task's episodes are
    chains of 5 instructions.

    Args:
        task: the tasks to evaluate on (see `mdda tasks`).
        out: the result .json file; an existing one is resumed.
        checkpoint: a run folder written by `mdda train` (give it or --policy).
        policy: a registered policy to evaluate, e.g. oracle; next to --checkpoint it must be the checkpoint's own.
        preset: the --policy's preset (not with --checkpoint, which carries its own config).
        episodes: held-out episodes per task.
        seed: evaluation seed; episode i of a task has seed 1 000 000 + SEED + i.
        video: folder to write an mp4 per episode into.
        depth_noise: sigma in metres of Gaussian noise added to every observed xyz point.
        sampler: a diffusion policy's sampler.
        sampler_steps: a diffusion policy's number of denoising steps.
        env_kwargs: KEY=VALUE items for every task's constructor (values parsed as JSON), e.g. env_variant=D.
        add_tasks: resume an --out that holds other tasks, adding these tasks to it.
    """
    from maniskill_dda.evaluation import evaluate, make_policy
    from maniskill_dda.report import chain_table, markdown_table, table_rows

    if checkpoint is None and policy is None:
        raise ValueError("give --checkpoint RUN (a trained policy) or --policy NAME (e.g. --policy oracle)")
    if checkpoint is not None:
        if preset is not None:
            raise ValueError("--preset applies to --policy alone (a checkpoint carries its own config)")
        if policy is not None:
            _check_checkpoint_policy(checkpoint, policy)
    target = checkpoint if checkpoint is not None else make_policy(policy, preset)
    result = evaluate(target, list(task), episodes, seed, out, video_dir=video, depth_noise=depth_noise,
                      sampler=sampler, sampler_steps=sampler_steps, progress=True,
                      env_kwargs=parse_env_kwargs(env_kwargs), add_tasks=add_tasks)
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
    """Merge result shards of one evaluation (same checkpoint and settings; other tasks or episode
    seeds, e.g. run by parallel `mdda eval --seed S --episodes N` processes) into --out.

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
    """Markdown table (success %, 95% interval, episodes per task and policy) from result JSONs or folders of them.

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
) -> None:
    """Train --policy on --data (training sets from `mdda build-dataset`, or demo folders) into --out RUN.

    Demo folders are turned into RUN/dataset.h5 first (reused on --resume). Checkpoints go
    to RUN/last and RUN/best, TensorBoard scalars to RUN/tb. Started by
    `torchrun --nproc_per_node N "$(which mdda)" train ...`, N processes train data-parallel
    (the batch is split over them, gradients averaged; rank 0 writes RUN).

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
            values parsed as JSON; an unknown key is an error that lists the known ones).
        device: where to train; auto takes cuda when available (default cpu).
    """
    from maniskill_dda.train import resolve_configs, resolve_training_data
    from maniskill_dda.train import train as run_training

    overrides = _parse_overrides(set)
    if attention is not None:
        overrides["attention"] = attention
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
    """
    from maniskill_dda.sweeps.runner import run_sweep

    status = run_sweep(sweep, out, jobs=jobs, backend=backend, address=address, gpus_per_job=gpus_per_job,
                       dry_run=dry_run, data=tuple(map(str, data)) if data else None, evaluate_only=evaluate_only)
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
    """Tables per axis (pooled Wilson intervals per task and overall, mean and std over seeds),
    a bootstrap verdict per compared pair, and a plot, from the result JSONs under FOLDER.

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
    """Train and evaluate the leaderboard entries (of --policy P only, of --entry E ... only) that
    lack a complete result, then regenerate leaderboard/table.md, plots/success.png and the README block.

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


# The two groups' entries in `mdda --help` (their docstrings are what it shows): `main` hands
# `mdda sweep ...` and `mdda leaderboard ...` to `GROUPS` before the top-level parser sees them.
def sweep_group() -> None:
    """Parameter sweeps: `mdda sweep run SWEEP --out OUT` trains and evaluates a sweep file's points,
    `mdda sweep report OUT` tabulates them with a verdict per pair (see `mdda sweep --help`)."""


def leaderboard_group() -> None:
    """The leaderboard: `mdda leaderboard run` trains and evaluates the entries of
    leaderboard/leaderboard.toml that lack a result and regenerates the tables (see `mdda leaderboard --help`)."""


#: the subcommands of `mdda sweep` and `mdda leaderboard`, with the description of each group's --help
GROUPS: dict[str, tuple[dict[str, Callable[..., Any]], str]] = {
    "sweep": ({"run": sweep_run, "report": sweep_report},
              "Parameter sweeps: `run` trains and evaluates the points of a sweep file, `report` tabulates their "
              "results with a verdict per compared pair."),
    "leaderboard": ({"run": leaderboard_run},
                    "The leaderboard: `run` trains and evaluates the entries that lack a result and regenerates "
                    "its tables, plot and README block."),
}

DESCRIPTION = ("3D Diffuser Actor and baselines on RLBench/CALVIN-mirror ManiSkill tasks. "
               "Global option, anywhere on the line and repeatable: --import MODULE imports MODULE before the "
               "command runs (e.g. a task or policy module on PYTHONPATH that registers itself).")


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


def subcommands() -> dict[str, Callable[..., Any]]:
    """The `mdda` subcommands by name; `sweep` and `leaderboard` stand for their groups (`GROUPS`)."""
    from maniskill_dda.data.training_set import build_dataset_cli

    return {"tasks": tasks, "collect": collect, "collect-play": collect_play, "build-dataset": build_dataset_cli,
            "train": train, "eval": eval_, "report": report, "merge-results": merge_results, "demo": demo,
            "sweep": sweep_group, "leaderboard": leaderboard_group}


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `mdda` console script."""
    import os

    from maniskill_dda.plugins import IMPORT_ENV

    args = sys.argv[1:] if argv is None else list(argv)
    pin_cpu_kernels()
    before = os.environ.get(IMPORT_ENV)
    try:
        modules, args = split_imports(args)
        import_modules(modules)
        if modules:  # worker processes (--jobs N) import them too
            os.environ[IMPORT_ENV] = ",".join([*filter(None, (before or "").split(",")), *modules])
        if args[:1] and args[0] in GROUPS:
            group, description = GROUPS[args[0]]
            tyro.extras.subcommand_cli_from_dict(group, args=args[1:], prog=f"mdda {args[0]}",
                                                 description=description)
        else:
            tyro.extras.subcommand_cli_from_dict(subcommands(), args=args, description=DESCRIPTION)
    except (ValueError, KeyError, OSError, RuntimeError) as e:
        print(f"mdda: error: {e}", file=sys.stderr)
        sys.exit(2)
    finally:
        if before is None:
            os.environ.pop(IMPORT_ENV, None)
        else:
            os.environ[IMPORT_ENV] = before


if __name__ == "__main__":
    main()
