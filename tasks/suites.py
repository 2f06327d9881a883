"""Named task suites: which tasks, which cameras, how many demos per task."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from maniskill_dda.tasks.calvin.constants import CALVIN_CAMERAS
from maniskill_dda.tasks.rlbench.base import RLBENCH_CAMERAS

GNFACTOR10_TASKS: tuple[str, ...] = (
    "RLB-OpenDrawer-v1",
    "RLB-SlideBlock-v1",
    "RLB-TurnTap-v1",
    "RLB-CloseJar-v1",
    "RLB-PushButtons-v1",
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
    "RLB-PushButtons-v1",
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
        Suite("calvin_abc", ("CALVIN-PlayTable-v1",), CALVIN_CAMERAS, 100,
              "CALVIN's training environments A, B and C: 100 play sequences of 5 subtasks each, 84 px",
              play_variants=("A", "B", "C"), image_size=84),
        Suite("calvin_d", ("CALVIN-PlayTable-v1",), CALVIN_CAMERAS, 0,
              "CALVIN's held-out environment D, chains of 5 instructions (evaluation only)",
              env_kwargs={"env_variant": "D"}),
    )
}


def get_suite(name: str) -> Suite:
    """The suite called `name`, or a ValueError listing the known suites."""
    if name not in SUITES:
        raise ValueError(f"unknown suite '{name}'. Known suites: {', '.join(sorted(SUITES))}")
    return SUITES[name]
