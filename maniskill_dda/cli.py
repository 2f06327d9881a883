"""`mdda`: the command-line interface (tyro subcommands)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import tyro

from maniskill_dda.tasks.common.base import RLBENCH_CAMERAS


def tasks(json_output: Annotated[bool, tyro.conf.arg(name="json")] = False) -> None:
    """List every registered task: variations, keyposes, cameras and an example instruction."""
    from maniskill_dda.tasks import TASKS

    rows = []
    for uid, cls in sorted(TASKS.items()):
        rows.append({
            "task": uid,
            "variations": cls.num_variations,
            "max_keyposes": cls.max_keyposes,
            "cameras": list(RLBENCH_CAMERAS),
            "camera_setups": {"multi_view": list(RLBENCH_CAMERAS), "single_view": ["front"]},
            "example_instruction": cls.instructions(0)[0],
            "description": (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else "",
        })
    if json_output:
        print(json.dumps(rows, indent=2))
        return
    header = f"{'task':<26} {'variations':>10} {'max keyposes':>12}  cameras (multi / single view)  example instruction"
    print(header)
    print("-" * len(header))
    for r in rows:
        cams = "front+left_shoulder+right_shoulder+wrist / front"
        print(f"{r['task']:<26} {r['variations']:>10} {r['max_keyposes']:>12}  {cams}  {r['example_instruction']}")


def collect(
    task: str,
    episodes: int,
    out: Path,
    seed: int = 0,
    cameras: tuple[str, ...] = RLBENCH_CAMERAS,
    image_size: int = 128,
    overwrite: bool = False,
) -> None:
    """Collect scripted-expert demos of TASK into OUT/TASK (ManiSkill trajectory format + annotations)."""
    from maniskill_dda.data.collect import CollectRequest, collect_task

    req = CollectRequest(task=task, episodes=episodes, seed=seed, cameras=tuple(cameras), image_size=image_size)
    req.validate()
    if (Path(out) / task).exists() and not overwrite:
        raise ValueError(f"{Path(out) / task} already exists; pass --overwrite or choose another --out")
    summary = collect_task(req, out)
    print_summary([summary])
    if not summary["complete"]:
        raise RuntimeError(
            f"only {summary['succeeded']}/{episodes} demos succeeded in {summary['attempted']} attempts; "
            f"see {Path(out) / task / 'summary.json'}"
        )


def print_summary(summaries: list[dict]) -> None:
    """Print collection summaries as a table."""
    print(f"{'task':<26} {'succeeded':>9} {'attempted':>9} {'s/demo':>7}")
    for s in summaries:
        spd = f"{s['seconds_per_demo']:.2f}" if s["seconds_per_demo"] is not None else "-"
        print(f"{s['task']:<26} {s['succeeded']:>9} {s['attempted']:>9} {spd:>7}")


def demo(episodes: int = 3, out: Path = Path("runs/demo")) -> None:
    """The main job: collect a few demos of every task and print the summary table."""
    from maniskill_dda.data.collect import CollectRequest, collect_task
    from maniskill_dda.tasks import TASKS

    summaries = []
    for uid in sorted(TASKS):
        summaries.append(collect_task(CollectRequest(task=uid, episodes=episodes), out))
    print_summary(summaries)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the `mdda` console script."""
    commands = {"tasks": tasks, "collect": collect, "demo": demo}
    try:
        tyro.extras.subcommand_cli_from_dict(commands, args=argv)
    except (ValueError, KeyError, OSError, RuntimeError) as e:
        print(f"mdda: error: {e}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
