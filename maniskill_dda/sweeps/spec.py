"""Sweep files: a declarative grid of training and evaluation settings, expanded into points.

A sweep file is TOML::

    name = "attention"
    description = "relative vs absolute 3D attention"

    [train]                      # absent: an evaluation-only sweep (give eval.checkpoint or eval.policy)
    policy = "3dda"
    preset = "cpu"
    data = ["~/mdda-runs/data/foundation50.h5"]   # training sets or demo folders; or:
    # suite = "gnfactor10"; demos_per_task = 20   # collected (resumably) into OUT/data
    # suite = "suites/mine.toml"                  # a suite file, relative to this file
    steps = 5000                 # the training budget of every point
    seeds = [0, 1, 2]            # training seeds
    set = { token_colour = true }                 # overrides shared by every point
    grid = { attention = ["relative", "absolute"] }  # any config key of the policy

    [eval]
    tasks = ["RLB-OpenDrawer-v1", "RLB-TurnTap-v1"]   # or suite = "gnfactor10" (or a suite file)
    episodes = 25                # held-out episodes per task
    seed = 0                     # evaluation seed offset (episode seeds 1 000 000 + seed + i)
    # checkpoint = "leaderboard/checkpoints/3dda_cpu_foundation"   # evaluation-only sweeps
    # policy = "oracle"; preset = "cpu"                             # or a registered policy
    grid = { sampler = ["ddim-10", "ddpm-100"], depth_noise = [0.0, 0.01] }

Every combination of ``train.grid`` values and training seeds is a :class:`TrainPoint` (one
run folder); every combination of a trained point with the ``eval.grid`` values is an
:class:`EvalPoint` (one result JSON). An evaluation-only axis therefore reuses the
checkpoint of its training point. Sampler values are ``"default"`` (the checkpoint's own),
``"ddpm"``, ``"ddpm-N"`` or ``"ddim-N"``.

A ``suite`` is a registered suite's name or the path of a suite file
(:func:`maniskill_dda.tasks.suites.load_suite_file`), relative to the sweep file's folder; a
suite file is registered under its name for the sweep's run (its demos go to
``OUT/data/NAME-N``), so the :class:`SweepSpec` names it by that name.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maniskill_dda.io import read_toml

__all__ = ["SweepSpec", "TrainPoint", "EvalPoint", "load_sweep", "parse_sampler", "EVAL_AXES"]

#: the keys ``eval.grid`` may vary
EVAL_AXES = ("sampler", "depth_noise")
_TOP_KEYS = {"name", "description", "train", "eval"}
_TRAIN_KEYS = {"policy", "preset", "data", "suite", "demos_per_task", "steps", "seeds", "set", "grid"}
_EVAL_KEYS = {"tasks", "suite", "episodes", "seed", "checkpoint", "policy", "preset", "grid"}


def parse_sampler(value: str) -> tuple[str | None, int | None]:
    """``"ddim-10"`` -> ("ddim", 10); ``"ddpm"`` -> ("ddpm", None); ``"default"`` -> (None, None)."""
    if value == "default":
        return None, None
    m = re.fullmatch(r"(ddim|ddpm)(?:-(\d+))?", value)
    if m is None or (m.group(1) == "ddim" and m.group(2) is None):
        raise ValueError(f"sampler '{value}' is not one of 'default', 'ddpm', 'ddpm-N', 'ddim-N' (N denoising steps)")
    return m.group(1), int(m.group(2)) if m.group(2) else None


def _slug(values: dict[str, Any]) -> str:
    text = ",".join(f"{k}={json.dumps(v) if not isinstance(v, str) else v}" for k, v in values.items())
    return re.sub(r"[^A-Za-z0-9_.,=+-]", "_", text) or "base"


def _digest(obj: Any) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:8]


@dataclass(frozen=True)
class TrainPoint:
    """One training run of a sweep: the base settings plus one value per grid axis and one seed."""

    policy: str
    preset: str | None
    data: tuple[str, ...]
    steps: int
    seed: int
    overrides: dict[str, Any]
    axes: dict[str, Any]

    def config(self) -> dict[str, Any]:
        """Everything that determines the run; equal configs are the same run."""
        return {"policy": self.policy, "preset": self.preset, "data": list(self.data), "steps": self.steps,
                "seed": self.seed, "overrides": self.overrides}

    @property
    def name(self) -> str:
        """The run folder name: the grid values and the seed, plus a digest of the full config."""
        return f"{_slug({**self.axes, 'seed': self.seed})}-{_digest(self.config())}"


@dataclass(frozen=True)
class EvalPoint:
    """One evaluation of a sweep: a checkpoint (a trained point's, a given one, or a registered policy)
    under one combination of the evaluation grid."""

    train: TrainPoint | None
    checkpoint: str | None
    policy: str | None
    preset: str | None
    tasks: tuple[str, ...]
    episodes: int
    seed: int
    sampler: str
    depth_noise: float
    axes: dict[str, Any]

    def settings(self) -> dict[str, Any]:
        """The evaluation settings (what `mdda eval` is given), without the policy."""
        return {"tasks": list(self.tasks), "episodes": self.episodes, "seed": self.seed, "sampler": self.sampler,
                "depth_noise": self.depth_noise}

    @property
    def name(self) -> str:
        """The result file stem: the training point's name, then the evaluation grid values."""
        head = self.train.name if self.train is not None else (Path(self.checkpoint).name if self.checkpoint
                                                               else str(self.policy))
        return f"{head}__{_slug(self.axes)}-{_digest(self.settings())}"

    def point(self) -> dict[str, Any]:
        """The values of every sweep axis at this point, training seed included."""
        values = dict(self.train.axes) if self.train is not None else {}
        if self.train is not None:
            values["seed"] = self.train.seed
        return {**values, **self.axes}

    def record(self, sweep: str) -> dict[str, Any]:
        """The ``sweep`` record of this point's result JSON: the sweep's name, the point, its settings."""
        return {"sweep": sweep, "point": self.point(), "eval": self.settings(),
                "train": self.train.config() if self.train is not None else None,
                "checkpoint": "best of the point's run" if self.train is not None else
                (os.path.expanduser(self.checkpoint) if self.checkpoint else None)}


@dataclass
class SweepSpec:
    """A parsed, validated sweep file (see the module docstring for the format)."""

    name: str
    description: str
    train: dict[str, Any] | None
    eval: dict[str, Any]
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def axes(self) -> list[str]:
        """The grid axes (training first), in file order; the training seed is not an axis."""
        return [*(self.train or {}).get("grid", {}), *self.eval.get("grid", {})]

    def train_points(self, data: tuple[str, ...] | None = None) -> list[TrainPoint]:
        """Every training point; ``data`` replaces ``train.data`` (e.g. a collected suite's folders)."""
        if self.train is None:
            return []
        t = self.train
        grid = t.get("grid", {})
        points = []
        for values in itertools.product(*grid.values()):
            axes = dict(zip(grid, values, strict=True))
            for seed in t.get("seeds", [0]):
                points.append(TrainPoint(policy=t["policy"], preset=t.get("preset", "cpu"),
                                         data=tuple(data if data is not None else t.get("data", ())),
                                         steps=int(t["steps"]), seed=int(seed),
                                         overrides={**t.get("set", {}), **axes}, axes=axes))
        return points

    def eval_tasks(self) -> tuple[str, ...]:
        """The evaluated tasks: ``eval.tasks``, or the tasks of ``eval.suite``; an unknown name raises."""
        from maniskill_dda.tasks import get_suite, get_task

        tasks = tuple(self.eval["tasks"]) if "tasks" in self.eval else get_suite(self.eval["suite"]).tasks
        for t in tasks:
            get_task(t)
        return tasks

    def eval_points(self, train_points: list[TrainPoint], tasks: tuple[str, ...]) -> list[EvalPoint]:
        """Every evaluation point: each trained point (or the given checkpoint/policy) x the eval grid."""
        e = self.eval
        grid = {"sampler": ["default"], "depth_noise": [0.0], **e.get("grid", {})}
        sources: list[TrainPoint | None] = list(train_points) if self.train is not None else [None]
        points = []
        for src in sources:
            for values in itertools.product(*grid.values()):
                chosen = dict(zip(grid, values, strict=True))
                axes = {k: chosen[k] for k in e.get("grid", {})}
                points.append(EvalPoint(train=src, checkpoint=e.get("checkpoint"), policy=e.get("policy"),
                                        preset=e.get("preset"), tasks=tasks, episodes=int(e.get("episodes", 25)),
                                        seed=int(e.get("seed", 0)), sampler=str(chosen["sampler"]),
                                        depth_noise=float(chosen["depth_noise"]), axes=axes))
        return points


def _check_keys(table: dict, allowed: set[str], where: str) -> None:
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; allowed: {sorted(allowed)}")


def _check_grid(grid: Any, where: str) -> None:
    if not isinstance(grid, dict):
        raise ValueError(f"{where} must be a table of axis = [values]")
    for key, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(f"{where}.{key} must be a non-empty list of values, got {values!r}")
        if len({json.dumps(v, sort_keys=True) for v in values}) != len(values):
            raise ValueError(f"{where}.{key} repeats a value: {values}")


def _named_suite(value: Any, folder: str | os.PathLike, where: str) -> str:
    """The name of the suite `value` names (a registered name, or a suite file relative to `folder`, which is
    registered under its name for the sweep's run)."""
    from maniskill_dda.tasks.suites import register_suite, resolve_suite

    suite, reference = resolve_suite(value, folder, where)
    if reference != suite.name:
        register_suite(suite)
    return suite.name


def validate_spec(raw: dict[str, Any], where: str = "sweep", folder: str | os.PathLike = ".") -> SweepSpec:
    """Check a loaded sweep file and return its :class:`SweepSpec`; every problem is a ValueError naming it.

    A suite file the sweep names is read relative to `folder` (the sweep file's own)."""
    from maniskill_dda.policies.base import get_policy_entry, make_configs

    _check_keys(raw, _TOP_KEYS, where)
    if not isinstance(raw.get("name"), str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", raw["name"]):
        raise ValueError(f"{where}: 'name' must be a short identifier (letters, digits, _ . -), "
                         f"got {raw.get('name')!r}")
    ev = raw.get("eval")
    if not isinstance(ev, dict):
        raise ValueError(f"{where}: an [eval] table is required (tasks or suite, episodes, ...)")
    _check_keys(ev, _EVAL_KEYS, f"{where}.eval")
    if ("tasks" in ev) == ("suite" in ev):
        raise ValueError(f"{where}.eval: give exactly one of 'tasks' or 'suite'")
    if "suite" in ev:
        ev = {**ev, "suite": _named_suite(ev["suite"], folder, f"{where}.eval.suite")}
    grid = ev.get("grid", {})
    _check_grid(grid, f"{where}.eval.grid")
    bad_axes = sorted(set(grid) - set(EVAL_AXES))
    if bad_axes:
        raise ValueError(f"{where}.eval.grid: unknown axis {bad_axes}; evaluation axes are {list(EVAL_AXES)} "
                         "(vary a policy config key under [train.grid])")
    for s in grid.get("sampler", []):
        parse_sampler(str(s))
    for d in grid.get("depth_noise", []):
        if not isinstance(d, (int, float)) or d < 0:
            raise ValueError(f"{where}.eval.grid.depth_noise: {d!r} is not a sigma >= 0 in metres")
    if int(ev.get("episodes", 25)) < 1:
        raise ValueError(f"{where}.eval.episodes must be at least 1")
    tr = raw.get("train")
    if tr is None:
        if ("checkpoint" in ev) == ("policy" in ev):
            raise ValueError(f"{where}: without [train], [eval] needs exactly one of 'checkpoint' or 'policy'")
        if "policy" in ev:
            get_policy_entry(ev["policy"])
    else:
        if not isinstance(tr, dict):
            raise ValueError(f"{where}.train must be a table")
        _check_keys(tr, _TRAIN_KEYS, f"{where}.train")
        if "checkpoint" in ev or "policy" in ev:
            raise ValueError(f"{where}: [eval] checkpoint/policy conflict with [train]; a trained sweep "
                             "evaluates its own checkpoints")
        for key in ("policy", "steps"):
            if key not in tr:
                raise ValueError(f"{where}.train: '{key}' is required")
        if ("data" in tr) == ("suite" in tr):
            raise ValueError(f"{where}.train: give exactly one of 'data' (training sets or demo folders) or 'suite'")
        if "suite" in tr and int(tr.get("demos_per_task", 1)) < 1:
            raise ValueError(f"{where}.train.demos_per_task must be at least 1")
        if "suite" in tr:
            tr = {**tr, "suite": _named_suite(tr["suite"], folder, f"{where}.train.suite")}
        if int(tr["steps"]) < 1:
            raise ValueError(f"{where}.train.steps must be at least 1")
        seeds = tr.get("seeds", [0])
        if not isinstance(seeds, list) or not seeds or len(set(seeds)) != len(seeds) or \
                not all(isinstance(s, int) and s >= 0 for s in seeds):
            raise ValueError(f"{where}.train.seeds must be a list of distinct integers >= 0, got {seeds!r}")
        _check_grid(tr.get("grid", {}), f"{where}.train.grid")
        from maniskill_dda.train import check_trainable

        check_trainable(tr["policy"])
        # An unknown config key or a bad value fails now, not hours into the sweep.
        for values in itertools.product(*tr.get("grid", {}).values()):
            make_configs(tr["policy"], tr.get("preset", "cpu"),
                        **{**tr.get("set", {}), **dict(zip(tr.get("grid", {}), values, strict=True))})
        if "data" in tr:
            tr = {**tr, "data": [os.path.expanduser(str(d)) for d in tr["data"]]}
    overlap = sorted(set((tr or {}).get("grid", {})) & set(grid))
    if overlap:
        raise ValueError(f"{where}: axis {overlap} appears in both [train.grid] and [eval.grid]")
    return SweepSpec(name=raw["name"], description=str(raw.get("description", "")), train=tr, eval=ev, source=raw)


def load_sweep(path: str | os.PathLike) -> SweepSpec:
    """Read and validate a sweep file."""
    path = Path(path)
    raw = read_toml(path, "sweep file")
    return validate_spec(raw, str(path), path.parent)
