"""Instruction chains for the CALVIN-mirror evaluation, sampled as CALVIN does: valid from the current state.

CALVIN evaluates a policy on chains of five instructions. Each chain is fixed before the
policy acts: it is drawn by walking a symbolic model of the desk (drawer open or closed,
door left or right, LED and bulb, where each block is) from the episode's start state,
each next subtask drawn among those whose symbolic precondition holds after the ones
before it have had their effect. A chain therefore depends on the episode seed alone, and
every policy is asked the same chains.

The symbolic model (`SymbolicDesk`) is built from a `SceneSnapshot` and knows, per
subtask, its precondition and effect (`SymbolicDesk.after`). The first subtask must also
pass the geometric precondition of `subtasks.py` (e.g. the free room beside a block for a
push); later ones can only be checked symbolically, so the model is conservative where
geometry decides:
- a push is offered only while every block is where the episode started it (pushing,
  unstacking or putting back moves blocks to places the model does not know), using the
  free room measured at the start;
- while two blocks are stacked, no subtask names a block (which one is on top is the
  expert's choice);
- nothing is offered while a block is held except placing it (CALVIN's "grasped" rule);
- the shelf behind the sliding door holds one block in each half; a block there can be
  lifted only from the half the door does not cover;
- `push_into_drawer` pushes the block that lies in the drawer's lane at the start (the
  one nearest the desk edge, as its expert does) into the open drawer, which holds one
  block at a time (as for placing).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from maniskill_dda.tasks.calvin.constants import BLOCK_NAMES
from maniskill_dda.tasks.calvin.subtasks import (
    PUSH_ROOM,
    SUBTASK_NAMES,
    SceneSnapshot,
    get_subtask,
)

#: CALVIN's chain length
CHAIN_LENGTH = 5
#: the fixture and light subtasks: the field each sets, and the value it sets it to (valid only if it differs)
_TOGGLES: dict[str, tuple[str, bool]] = {
    "open_drawer": ("drawer_open", True), "close_drawer": ("drawer_open", False),
    "move_slider_left": ("slider_left", True), "move_slider_right": ("slider_left", False),
    "turn_on_led": ("led", True), "turn_off_led": ("led", False),
    "turn_on_lightbulb": ("bulb", True), "turn_off_lightbulb": ("bulb", False),
}


@dataclass(frozen=True)
class SymbolicDesk:
    """What the chain sampler knows of the desk: fixture states and where each block is.

    where: per block "table", "slider", "drawer", "held" or "top" (on another block).
    base: the block under the stacked one, if any. shelf_half: for a block in the shelf,
    the half ("left" = +y, "right" = -y) it was put in. moved: some block is no longer where
    the episode started it. room: free room (left, right) per block at the start. lane: the
    blocks in the drawer's lane at the start, nearest the desk edge first.
    """

    drawer_open: bool
    slider_left: bool
    led: bool
    bulb: bool
    where: dict[str, str]
    base: str | None = None
    shelf_half: dict[str, str] = field(default_factory=dict)
    moved: bool = False
    room: dict[str, tuple[float, float]] = field(default_factory=dict)
    lane: tuple[str, ...] = ()

    @classmethod
    def from_snapshot(cls, snap: SceneSnapshot, drawer_open_at: float, slider_left_at: float) -> SymbolicDesk:
        """The symbolic state of a snapshot; the drawer counts as open past `drawer_open_at` (m), the door as
        left past `slider_left_at` (m)."""
        where, base = {}, None
        for name, b in snap.blocks.items():
            if b.held:
                where[name] = "held"
            elif b.support == "block":
                where[name], base = "top", b.under
            else:
                where[name] = b.support if b.support in ("table", "slider", "drawer") else "table"
        return cls(drawer_open=snap.drawer >= drawer_open_at, slider_left=snap.slider >= slider_left_at,
                   led=snap.led, bulb=snap.bulb, where=where, base=base,
                   room={n: (b.room_left, b.room_right) for n, b in snap.blocks.items()},
                   lane=tuple(snap.drawer_lane()))

    # -------------------------------------------------------------- queries
    def held(self) -> str | None:
        """The held block, if any."""
        return next((n for n, w in self.where.items() if w == "held"), None)

    def exposed_half(self) -> str:
        """The shelf half the door does not cover: with the door at the right, the left one."""
        return "right" if self.slider_left else "left"

    def stacked(self) -> bool:
        """Whether two blocks are stacked."""
        return self.base is not None

    def _free_block(self, c: str) -> bool:
        return self.where[c] == "table" and not self.stacked() and self.held() is None

    # -------------------------------------------------------------- effects
    def after(self, name: str) -> SymbolicDesk | None:
        """The state after subtask `name`, or None when its symbolic precondition does not hold here."""
        held = self.held()
        if name == "place_in_slider":
            half = self.exposed_half()
            if held is None or any(self.where[n] == "slider" and self.shelf_half.get(n) == half for n in self.where):
                return None
            return replace(self, where={**self.where, held: "slider"}, shelf_half={**self.shelf_half, held: half})
        if name == "place_in_drawer":
            if held is None or not self.drawer_open or "drawer" in self.where.values():
                return None
            return replace(self, where={**self.where, held: "drawer"})
        if name == "stack_block":
            if self.stacked() or held is None or not any(w == "table" for w in self.where.values()):
                return None  # as in CALVIN, stacking places the held block
            on_table = [n for n in BLOCK_NAMES if self.where[n] == "table"]
            base = "red" if "red" in on_table else on_table[0]
            return replace(self, where={**self.where, held: "top"}, base=base)
        if held is not None:
            return None
        if name == "unstack_block":
            if not self.stacked():
                return None
            top = next(n for n, w in self.where.items() if w == "top")
            return replace(self, where={**self.where, top: "table"}, base=None, moved=True)
        if name == "push_into_drawer":
            if not self.lane or self.moved or self.stacked() or not self.drawer_open \
                    or "drawer" in self.where.values() or self.where[self.lane[0]] != "table":
                return None
            return replace(self, where={**self.where, self.lane[0]: "drawer"}, moved=True)
        if name in _TOGGLES:
            field_name, value = _TOGGLES[name]
            return None if getattr(self, field_name) == value else replace(self, **{field_name: value})
        block = get_subtask(name).block
        if block is None:
            raise ValueError(f"the chain model has no rule for subtask '{name}'")
        if name.startswith("lift_"):
            source = name.rsplit("_", 1)[1]
            if self.stacked() or self.where[block] != source:
                return None
            if source == "drawer" and not self.drawer_open:
                return None
            if source == "slider" and self.shelf_half.get(block) != self.exposed_half():
                return None
            halves = {n: h for n, h in self.shelf_half.items() if n != block}
            return replace(self, where={**self.where, block: "held"}, shelf_half=halves)
        if name.startswith("push_"):
            left, right = self.room.get(block, (0.0, 0.0))
            room = left if name.endswith("_left") else right
            if not self._free_block(block) or self.moved or room < PUSH_ROOM:
                return None
            return replace(self, moved=True)
        if name.startswith("rotate_"):
            return self if self._free_block(block) else None
        raise ValueError(f"the chain model has no rule for subtask '{name}'")


def sample_chain(snapshot: SceneSnapshot, rng: np.random.Generator, first_valid: list[str],
                 drawer_open_at: float, slider_left_at: float, length: int = CHAIN_LENGTH) -> list[str]:
    """A chain of up to `length` subtask names from `snapshot`, each valid after the ones before it.

    `first_valid` lists the subtasks whose geometric precondition holds now; the first subtask is
    drawn among those that are also symbolically valid. The chain is shorter only if the model
    runs out of valid subtasks (it cannot: one light or the other can always be toggled).
    """
    state = SymbolicDesk.from_snapshot(snapshot, drawer_open_at, slider_left_at)
    chain: list[str] = []
    for i in range(length):
        options = [n for n in SUBTASK_NAMES if (i > 0 or n in first_valid) and state.after(n) is not None]
        if not options:
            break
        name = options[int(rng.integers(len(options)))]
        chain.append(name)
        state = state.after(name)
    return chain


def path_to(snapshot: SceneSnapshot, target: str, first_valid: list[str], drawer_open_at: float,
            slider_left_at: float, max_depth: int = 3) -> list[str] | None:
    """The shortest list of subtasks (in `SUBTASK_NAMES` order among equals) after which `target` is
    symbolically valid from `snapshot`, e.g. ``["lift_red_block_table"]`` before ``place_in_drawer``;
    [] if it is valid now, None if no list of at most `max_depth` subtasks gets there. The first
    subtask must be in `first_valid` (geometrically valid now). For setting up a subtask whose start
    state a reset does not produce (a held block, a block in the drawer)."""
    get_subtask(target)
    start = SymbolicDesk.from_snapshot(snapshot, drawer_open_at, slider_left_at)
    frontier: list[tuple[SymbolicDesk, list[str]]] = [(start, [])]
    seen = {repr(start)}
    for depth in range(max_depth + 1):
        following: list[tuple[SymbolicDesk, list[str]]] = []
        for state, path in frontier:
            if (depth > 0 or target in first_valid) and state.after(target) is not None:
                return path
            if depth == max_depth:
                continue
            for name in SUBTASK_NAMES:
                if name == target or (depth == 0 and name not in first_valid):
                    continue
                nxt = state.after(name)
                if nxt is not None and repr(nxt) not in seen:
                    seen.add(repr(nxt))
                    following.append((nxt, [*path, name]))
        frontier = following
    return None
