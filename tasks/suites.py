"""Task suites: which tasks, which cameras, how many demos per task.

The named suites of this repository are in :data:`SUITES`; a user-defined suite is a TOML file
(:func:`load_suite_file`). Wherever a suite is asked for (``--suite``, a sweep, the leaderboard)
:func:`get_suite` takes either a registered name or the path of such a file.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from maniskill_dda.tasks.calvin.constants import CALVIN_CAMERAS
from maniskill_dda.tasks.maniskill import MANISKILL_TABLETOP_TASKS
from maniskill_dda.tasks.rlbench.base import RLBENCH_CAMERAS

GNFACTOR10_TASKS: tuple[str, ...] = (
    "RLB-OpenDrawer-v1",
    "RLB-SlideBlock-v1",
    "RLB-TurnTap-v1",
    "RLB-CloseJar-v1",
    "RLB-PushButtons-v2",
    "RLB-SweepToDustpan-v1",
    "RLB-MeatOffGrill-v1",
    "RLB-PutItemInDrawer-v1",
    "RLB-DragStick-v1",
    "RLB-StackBlocks-v1",
)
#: The eight PerAct tasks beyond GNFactor's ten: with them, the 18-task PerAct suite.
PERACT_EXTRA_TASKS: tuple[str, ...] = (
    "RLB-ScrewBulb-v1",
    "RLB-PutInSafe-v1",
    "RLB-PlaceWine-v1",
    "RLB-PutGroceriesInCupboard-v1",
    "RLB-PlaceShapeInShapeSorter-v1",
    "RLB-InsertOntoSquarePeg-v1",
    "RLB-StackCups-v1",
    "RLB-PlaceCups-v1",
)

#: The five tasks the cpu leaderboard trains and evaluates on.
FOUNDATION_TASKS: tuple[str, ...] = (
    "RLB-OpenDrawer-v1",
    "RLB-SlideBlock-v1",
    "RLB-TurnTap-v1",
    "RLB-CloseJar-v1",
    "RLB-PushButtons-v2",
)


@dataclass(frozen=True)
class Suite:
    """A benchmark setup: tasks, camera set and default number of demos per task.

    env_kwargs go to every task's constructor when the suite is evaluated (CALVIN's held-out
    environment: ``{"env_variant": "D"}``). A play suite (``play_variants``, CALVIN's training
    environments) is collected as play sequences (`mdda collect-play`), ``demos_per_task`` of them
    per environment. ``image_size``: the square resolution its demos are collected at.
    """

    name: str
    tasks: tuple[str, ...]
    cameras: tuple[str, ...]
    demos_per_task: int
    description: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    play_variants: tuple[str, ...] = ()
    image_size: int = 128

    def check_registered(self) -> None:
        """Raise ValueError if a task of the suite is not registered."""
        from maniskill_dda.tasks.common.registry import FAMILIES

        known = {t for tasks in FAMILIES.values() for t in tasks}
        missing = [t for t in self.tasks if t not in known]
        if missing:
            raise ValueError(f"suite '{self.name}' needs tasks that are not registered: {missing}")


SUITES: dict[str, Suite] = {
    s.name: s
    for s in (
        Suite("gnfactor10", GNFACTOR10_TASKS, ("front",), 20,
              "the paper's single-view 10-task setup (GNFactor): front camera, 20 demos per task"),
        Suite("foundation5", FOUNDATION_TASKS, RLBENCH_CAMERAS, 50,
              "the cpu leaderboard's five foundation tasks: 4 cameras, 50 demos per task"),
        Suite("peract10", GNFACTOR10_TASKS, RLBENCH_CAMERAS, 100,
              "the first 10 of the 18 PerAct tasks: 4 cameras, 100 demos per task"),
        Suite("peract18", GNFACTOR10_TASKS + PERACT_EXTRA_TASKS, RLBENCH_CAMERAS, 100,
              "the paper's PerAct setting: 18 tasks, 4 cameras, 100 demos per task"),
        Suite("maniskill_tabletop", MANISKILL_TABLETOP_TASKS, RLBENCH_CAMERAS, 50,
              "ManiSkill's own tabletop tasks with a shipped Panda solution (tasks/maniskill): 4 cameras, 50 demos"),
        Suite("calvin_abc", ("CALVIN-PlayTable-v1",), CALVIN_CAMERAS, 100,
              "CALVIN's training environments A, B and C: 100 play sequences of 5 subtasks each, 84 px",
              play_variants=("A", "B", "C"), image_size=84),
        Suite("calvin_d", ("CALVIN-PlayTable-v1",), CALVIN_CAMERAS, 0,
              "CALVIN's held-out environment D, chains of 5 instructions (evaluation only)",
              env_kwargs={"env_variant": "D"}),
    )
}


def get_suite(name: str | os.PathLike) -> Suite:
    """The suite registered as `name`, or the suite file at the path `name` (:func:`load_suite_file`); else a
    ValueError listing the known suites."""
    key = os.fspath(name)
    if key in SUITES:
        return SUITES[key]
    if is_suite_path(key):
        return load_suite_file(key)
    raise ValueError(f"unknown suite '{key}'. Known suites: {', '.join(sorted(SUITES))}; or give the path of a "
                     "suite file (.toml, see docs/adding-a-task.md)")


# ---------------------------------------------------------------------------------------------- suite files
#: the keys of a suite file, required first
SUITE_FILE_KEYS: tuple[str, ...] = ("name", "description", "tasks", "cameras", "demos_per_task", "image_size",
                                    "env_kwargs")
_REQUIRED_KEYS = SUITE_FILE_KEYS[:5]


def is_suite_path(value: str) -> bool:
    """Whether a suite reference is a file path (it ends in .toml or holds a folder separator), not a name."""
    return value.endswith(".toml") or "/" in value or os.sep in value


def load_suite_file(path: str | os.PathLike) -> Suite:
    """A user-defined suite from a TOML file, checked; every error names the file and the key.

    The file::

        name = "my_suite"                 # letters, digits, _ . - (not a registered suite's name)
        description = "what the suite is for"
        tasks = ["RLB-OpenDrawer-v1", "Example-PushCubeToGoal-v1"]   # registered task ids
        cameras = ["front", "wrist"]      # cameras every task of the suite has
        demos_per_task = 20               # 0: an evaluation-only suite
        image_size = 128                  # optional: the square resolution its demos are collected at
        [env_kwargs]                      # optional: constructor arguments of every task when evaluated
        env_variant = "D"
    """
    from maniskill_dda.tasks.common.registry import get_task

    from maniskill_dda.io import read_toml

    path = Path(path).expanduser()
    raw = read_toml(path, "suite file")

    def fail(key: str, problem: str) -> ValueError:
        return ValueError(f"suite file {path}: '{key}' {problem}")

    unknown = sorted(set(raw) - set(SUITE_FILE_KEYS))
    if unknown:
        raise ValueError(f"suite file {path}: unknown key(s) {unknown}; a suite file has {list(SUITE_FILE_KEYS)}")
    for key in _REQUIRED_KEYS:
        if key not in raw:
            raise fail(key, f"is required (a suite file has {list(_REQUIRED_KEYS)}, and optionally image_size "
                            "and env_kwargs)")
    name = raw["name"]
    if not isinstance(name, str) or not re.fullmatch(r"[A-Za-z0-9_.-]+", name):
        raise fail("name", f"must be a short identifier (letters, digits, _ . -), got {name!r}")
    if not isinstance(raw["description"], str):
        raise fail("description", f"must be a string, got {raw['description']!r}")
    lists = {}
    for key in ("tasks", "cameras"):
        value = raw[key]
        if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
            raise fail(key, f"must be a non-empty list of strings, got {value!r}")
        if len(set(value)) != len(value):
            raise fail(key, f"repeats an entry: {value}")
        lists[key] = tuple(value)
    for task in lists["tasks"]:
        try:
            available = get_task(task).available_cameras
        except ValueError as e:
            raise fail("tasks", f"names a task that is not registered: {e}") from None
        lacking = [c for c in lists["cameras"] if c not in available]
        if lacking:
            raise fail("cameras", f"names camera(s) {lacking} that {task} does not have; it has {list(available)}")
    for key, low in (("demos_per_task", 0), ("image_size", 16)):
        value = raw.get(key, low)
        if not isinstance(value, int) or isinstance(value, bool) or value < low:
            raise fail(key, f"must be an integer >= {low}, got {value!r}")
    env_kwargs = raw.get("env_kwargs", {})
    if not isinstance(env_kwargs, dict):
        raise fail("env_kwargs", f"must be a table of constructor arguments, got {env_kwargs!r}")
    suite = Suite(name, lists["tasks"], lists["cameras"], raw["demos_per_task"], raw["description"],
                  env_kwargs=dict(env_kwargs), image_size=raw.get("image_size", 128))
    held = SUITES.get(name)
    if held is not None and held != suite:
        raise fail("name", f"'{name}' is a registered suite's name (its demos and training sets are named after "
                           "it); choose another name")
    return suite


def resolve_suite(value: Any, relative_to: str | os.PathLike, where: str) -> tuple[Suite, str]:
    """The suite a file (a sweep, the leaderboard) names: a registered name, or a suite file path relative to
    the folder `relative_to` (the naming file's). Returns (suite, what :func:`get_suite` resolves it by: the
    name, or the file's absolute path); a problem is a ValueError that starts with `where`."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"{where}: a suite is a registered suite's name or the path of a suite file, got {value!r}")
    if value in SUITES or not is_suite_path(value):
        try:
            return get_suite(value), value
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
    path = Path(value).expanduser()
    path = path if path.is_absolute() else Path(relative_to) / path
    try:
        return load_suite_file(path), str(path.resolve())
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None


def register_suite(suite: Suite) -> Suite:
    """Make `suite` (e.g. one read from a suite file) known by its name in this process, so that code that
    looks suites up by name finds it; a name held by another suite is a ValueError."""
    held = SUITES.get(suite.name)
    if held is not None and held != suite:
        raise ValueError(f"suite '{suite.name}' is registered twice, with other contents: rename one of them")
    SUITES[suite.name] = suite
    return suite
