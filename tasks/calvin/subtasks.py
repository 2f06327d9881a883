"""CALVIN's 34 subtasks: language paraphrases, preconditions and success oracles over state snapshots.

As in CALVIN's task oracle, success is decided by comparing two states: a snapshot taken
when the subtask starts and the current one. A snapshot (`SceneSnapshot`) is plain data
(joint positions, light states, block poses and what each block rests on), taken by
`PlayTableEnv.snapshot()`; the oracles never touch the simulator, so the chained
evaluation can store snapshots and judge them later.

Directions are the robot's: left is +y, right is -y, turning left is counter-clockwise seen
from above. Thresholds are in `constants.py`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from maniskill_dda.tasks.calvin.constants import (
    BLOCK_NAMES,
    DRAWER_MOVE,
    DRAWER_TRAVEL,
    LIFT_HEIGHT,
    LIFT_HEIGHT_SLIDER,
    MAX_TILT,
    PUSH_DISTANCE,
    ROTATE_ANGLE,
    SLIDER_MOVE,
    SLIDER_TRAVEL,
)
from maniskill_dda.tasks.common.poses import tilt_of, wrap_angle, yaw_of

#: a drawer open at least this far (m) can take a block or give one back
DRAWER_OPEN_ENOUGH = 0.10
#: free distance (m) a block needs on its side before the push subtasks are offered
PUSH_ROOM = 0.18
#: a held block counts as over a surface when its bottom is at most this far (m) above it
HELD_OVER = 0.04
#: the subtasks that can start with a block in the gripper (all others need an empty one)
_WITH_HELD_BLOCK = ("place_in_slider", "place_in_drawer", "stack_block")


@dataclass(frozen=True)
class BlockState:
    """One block in a snapshot.

    support: what the block rests on: "table", "slider" (the shelf behind the sliding door),
    "drawer", "block" (another block: `under` names it) or None (in the air or held up).
    held: the block sits between the closed fingers, at the TCP.
    behind_door: the block is in the shelf, hidden behind the sliding door.
    room_left / room_right: free distance (m) beside the block on the desk, for pushing.
    over: what the block rests on or, if held, hangs just above (within `HELD_OVER` m): in a chain a
    subtask can start while the previous one still holds its block a little above the desk.
    in_drawer_lane: the block lies on the desk in front of the drawer with a free way to the desk edge,
    so that a push towards the robot sends it into the open drawer (`PlayTableEnv.in_drawer_lane`).
    """

    position: tuple[float, float, float]
    quat: tuple[float, float, float, float]  # wxyz
    support: str | None
    under: str | None = None
    held: bool = False
    behind_door: bool = False
    room_left: float = 0.0
    room_right: float = 0.0
    over: str | None = None
    in_drawer_lane: bool = False


@dataclass(frozen=True)
class SceneSnapshot:
    """The state of the play desk that the oracles compare: fixtures, lights and blocks."""

    drawer: float  # drawer opening (m), 0 = closed
    slider: float  # door position (m), 0 = right, SLIDER_TRAVEL = left
    led: bool
    bulb: bool
    blocks: dict[str, BlockState] = field(default_factory=dict)

    def stacked(self) -> list[str]:
        """Names of the blocks that rest on another block."""
        return [n for n, b in self.blocks.items() if b.support == "block"]

    def held(self) -> list[str]:
        """Names of the blocks in the gripper."""
        return [n for n, b in self.blocks.items() if b.held]

    def drawer_lane(self) -> list[str]:
        """Names of the blocks in the drawer's lane, nearest the desk edge (lowest x) first: the first is the
        one push_into_drawer pushes."""
        return sorted((n for n, b in self.blocks.items() if b.in_drawer_lane), key=lambda n: self.blocks[n].position[0])


@dataclass(frozen=True)
class Subtask:
    """A CALVIN subtask: its name, instruction paraphrases, precondition and success oracle."""

    name: str
    instructions: tuple[str, ...]
    is_valid: Callable[[SceneSnapshot], bool]
    oracle: Callable[[SceneSnapshot, SceneSnapshot], bool]
    #: the block the subtask is about, if any (for its expert)
    block: str | None = None


def _z(b: BlockState) -> float:
    return float(b.position[2])


def _starts_on(b: BlockState, place: str) -> bool:
    """Whether a block starts a subtask on `place`, or held just above it."""
    return b.support == place or (b.support is None and b.over == place)


def _lifted(start: BlockState, end: BlockState, height: float = LIFT_HEIGHT) -> bool:
    return end.held and end.support is None and _z(end) - _z(start) > height


def _placed(start: SceneSnapshot, end: SceneSnapshot, place: str) -> bool:
    return any(start.blocks[n].held and end.blocks[n].support == place and not end.blocks[n].held
               for n in start.blocks)


def _yaw_change(start: BlockState, end: BlockState) -> float:
    return wrap_angle(yaw_of(np.asarray(end.quat)) - yaw_of(np.asarray(start.quat)))


def _build() -> dict[str, Subtask]:
    tasks: list[Subtask] = [
        Subtask("open_drawer", ("open the drawer", "pull the drawer open", "grasp the drawer knob and pull it out"),
                lambda s: s.drawer < DRAWER_TRAVEL - DRAWER_MOVE - 0.01,
                lambda a, b: b.drawer - a.drawer > DRAWER_MOVE),
        Subtask("close_drawer", ("close the drawer", "push the drawer shut", "slide the drawer back in"),
                lambda s: s.drawer > DRAWER_MOVE + 0.01,
                lambda a, b: a.drawer - b.drawer > DRAWER_MOVE),
        Subtask("move_slider_left", ("move the sliding door to the left", "slide the door left",
                                     "push the slider to the left side"),
                lambda s: s.slider < SLIDER_TRAVEL - SLIDER_MOVE - 0.01,
                lambda a, b: b.slider - a.slider > SLIDER_MOVE),
        Subtask("move_slider_right", ("move the sliding door to the right", "slide the door right",
                                      "push the slider to the right side"),
                lambda s: s.slider > SLIDER_MOVE + 0.01,
                lambda a, b: a.slider - b.slider > SLIDER_MOVE),
        Subtask("turn_on_lightbulb", ("turn on the light bulb", "switch the yellow lamp on",
                                      "move the switch so that the bulb lights up"),
                lambda s: not s.bulb, lambda a, b: not a.bulb and b.bulb),
        Subtask("turn_off_lightbulb", ("turn off the light bulb", "switch the yellow lamp off",
                                       "move the switch so that the bulb goes dark"),
                lambda s: s.bulb, lambda a, b: a.bulb and not b.bulb),
        Subtask("turn_on_led", ("turn on the green light", "press the button to light the led",
                                "push the button so the green led turns on"),
                lambda s: not s.led, lambda a, b: not a.led and b.led),
        Subtask("turn_off_led", ("turn off the green light", "press the button to switch the led off",
                                 "push the button so the green led goes out"),
                lambda s: s.led, lambda a, b: a.led and not b.led),
    ]
    for c in BLOCK_NAMES:
        tasks += [
            Subtask(f"lift_{c}_block_table", (f"lift the {c} block from the table", f"pick up the {c} block",
                                              f"grasp the {c} block on the desk and raise it"),
                    lambda s, c=c: s.blocks[c].support == "table" and not s.blocks[c].held,
                    lambda a, b, c=c: _starts_on(a.blocks[c], "table") and _lifted(a.blocks[c], b.blocks[c]), c),
            Subtask(f"lift_{c}_block_slider", (f"lift the {c} block from the sliding cabinet",
                                               f"take the {c} block out of the shelf",
                                               f"pick up the {c} block behind the sliding door"),
                    lambda s, c=c: s.blocks[c].support == "slider" and not s.blocks[c].behind_door,
                    lambda a, b, c=c: _starts_on(a.blocks[c], "slider")
                    and _lifted(a.blocks[c], b.blocks[c], LIFT_HEIGHT_SLIDER), c),
            Subtask(f"lift_{c}_block_drawer", (f"lift the {c} block from the drawer",
                                               f"take the {c} block out of the drawer",
                                               f"pick up the {c} block lying in the drawer"),
                    lambda s, c=c: s.blocks[c].support == "drawer" and s.drawer >= DRAWER_OPEN_ENOUGH,
                    lambda a, b, c=c: _starts_on(a.blocks[c], "drawer") and _lifted(a.blocks[c], b.blocks[c]), c),
        ]
    tasks += [
        Subtask("place_in_slider", ("place the block in the sliding cabinet", "put the grasped block into the shelf",
                                    "set the object down behind the sliding door"),
                lambda s: bool(s.held()), lambda a, b: _placed(a, b, "slider")),
        Subtask("place_in_drawer", ("place the block in the drawer", "put the grasped block into the drawer",
                                    "drop the object you hold into the drawer"),
                lambda s: bool(s.held()) and s.drawer >= DRAWER_OPEN_ENOUGH, lambda a, b: _placed(a, b, "drawer")),
    ]
    for c in BLOCK_NAMES:
        for side, sign in (("left", 1.0), ("right", -1.0)):
            room = "room_left" if side == "left" else "room_right"
            tasks.append(Subtask(
                f"push_{c}_block_{side}",
                (f"push the {c} block to the {side}", f"slide the {c} block {side}wards",
                 f"nudge the {c} block towards the {side}"),
                lambda s, c=c, room=room: (s.blocks[c].support == "table" and not s.blocks[c].held
                                           and getattr(s.blocks[c], room) >= PUSH_ROOM),
                lambda a, b, c=c, sign=sign: (_starts_on(a.blocks[c], "table") and b.blocks[c].support == "table"
                                              and not b.blocks[c].held
                                              and sign * (b.blocks[c].position[1] - a.blocks[c].position[1])
                                              > PUSH_DISTANCE),
                c))
    for c in BLOCK_NAMES:
        for side, sign in (("left", 1.0), ("right", -1.0)):
            tasks.append(Subtask(
                f"rotate_{c}_block_{side}",
                (f"rotate the {c} block to the {side}", f"turn the {c} block {side}",
                 f"twist the {c} block towards the {side}"),
                lambda s, c=c: s.blocks[c].support == "table" and not s.blocks[c].held,
                lambda a, b, c=c, sign=sign: (sign * _yaw_change(a.blocks[c], b.blocks[c]) > ROTATE_ANGLE
                                              and tilt_of(np.asarray(b.blocks[c].quat)) < MAX_TILT),
                c))
    tasks += [
        Subtask("stack_block", ("stack the blocks", "put one block on top of another",
                                "place a block onto another block"),
                lambda s: not s.stacked() and sum(b.support == "table" or b.held for b in s.blocks.values()) >= 2,
                lambda a, b: not a.stacked() and any(b.blocks[n].support == "block" and not b.blocks[n].held
                                                     for n in b.blocks)),
        Subtask("unstack_block", ("unstack the blocks", "take the top block off the other one",
                                  "remove the block from the stack and put it on the table"),
                lambda s: bool(s.stacked()),
                lambda a, b: any(b.blocks[n].support == "table" and not b.blocks[n].held for n in a.stacked())),
        Subtask("push_into_drawer", ("push the block into the drawer", "slide a block from the desk into the drawer",
                                     "sweep the block into the open drawer"),
                lambda s: s.drawer >= DRAWER_OPEN_ENOUGH and not any(b.support == "drawer" for b in s.blocks.values())
                and any(b.in_drawer_lane for b in s.blocks.values()),
                lambda a, b: any(_starts_on(a.blocks[n], "table") and b.blocks[n].support == "drawer"
                                 and not b.blocks[n].held for n in a.blocks)),
    ]
    # As in CALVIN, a held block must be put down first: only the placing subtasks start from a held block.
    tasks = [t if t.name in _WITH_HELD_BLOCK else
             Subtask(t.name, t.instructions, lambda s, v=t.is_valid: not s.held() and v(s), t.oracle, t.block)
             for t in tasks]
    return {t.name: t for t in tasks}


SUBTASKS: dict[str, Subtask] = _build()
#: the 34 subtask names in a fixed order (the play-table env's variation index)
SUBTASK_NAMES: tuple[str, ...] = tuple(SUBTASKS)


def get_subtask(name: str) -> Subtask:
    """The subtask called `name`, or a ValueError that lists the known ones."""
    if name not in SUBTASKS:
        raise ValueError(f"unknown CALVIN subtask '{name}'; known: {', '.join(SUBTASK_NAMES)}")
    return SUBTASKS[name]


def subtask_success(name: str, start: SceneSnapshot, end: SceneSnapshot) -> bool:
    """CALVIN's task oracle: whether going from `start` to `end` accomplishes subtask `name`."""
    return bool(get_subtask(name).oracle(start, end))


def completed_subtasks(start: SceneSnapshot, end: SceneSnapshot) -> list[str]:
    """Every subtask that the change from `start` to `end` accomplishes (CALVIN's oracle run over all tasks)."""
    return [n for n in SUBTASK_NAMES if SUBTASKS[n].oracle(start, end)]


def valid_subtasks(snapshot: SceneSnapshot) -> list[str]:
    """The subtasks that can be attempted from `snapshot` (their preconditions hold), in `SUBTASK_NAMES` order.

    The chained evaluation samples each next instruction of a 5-instruction chain from this list.
    """
    return [n for n in SUBTASK_NAMES if SUBTASKS[n].is_valid(snapshot)]
