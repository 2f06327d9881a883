"""CALVIN-PlayTable-v1: the CALVIN play desk (environments A-D) with its 34 subtasks."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.calvin.base import CalvinMirrorEnv
from maniskill_dda.tasks.calvin.chains import CHAIN_LENGTH, path_to, sample_chain
from maniskill_dda.tasks.calvin.constants import (
    BLOCK_COLOR,
    BLOCK_DENSITY,
    BLOCK_HALF,
    BLOCK_NAMES,
    BLOCK_REGION,
    BLOCK_SEPARATION,
    BULB_OFF_COLOR,
    BULB_OFFSET,
    BULB_ON_COLOR,
    BULB_POST_HEIGHT,
    BULB_RADIUS,
    BUTTON_HOUSING_HALF,
    BUTTON_PRESS_THRESHOLD,
    BUTTON_RELEASE_THRESHOLD,
    BUTTON_SPRING,
    DESK_X,
    DESK_Y,
    DOOR_WIDTH,
    DRAWER_LANE_DEPTH,
    DRAWER_LANE_HALF,
    DRAWER_TRAVEL,
    HELD_DISTANCE,
    KNOB_HALF,
    LED_OFF_COLOR,
    LED_OFFSET,
    LED_ON_COLOR,
    LED_RADIUS,
    SLIDER_DEPTH,
    SLIDER_FRONT_X,
    SLIDER_TRAVEL,
    SLIDER_WIDTH,
    SUPPORT_TOL,
    SWITCH_BASE_HALF,
    SWITCH_OFF_FRACTION,
    SWITCH_ON_FRACTION,
    SWITCH_TRAVEL,
    TRAVEL_Z,
    TRAY_FLOOR_TOP,
    VARIANTS,
    VariantLayout,
)
from maniskill_dda.tasks.calvin.fixtures import (
    block_extent,
    build_button,
    build_drawer_unit,
    build_light,
    build_slider_cabinet,
    build_switch,
    drawer_tray_interior,
    slider_door_centre_y,
    slider_interior,
)
from maniskill_dda.tasks.calvin.subtasks import (
    DRAWER_OPEN_ENOUGH,
    HELD_OVER,
    SUBTASK_NAMES,
    BlockState,
    SceneSnapshot,
    get_subtask,
    subtask_success,
    valid_subtasks,
)
from maniskill_dda.tasks.common.builders import (
    build_box_actor,
    sample_separated_xy,
    sample_separated_xy_one_by_one,
    set_color,
)
from maniskill_dda.tasks.common.named_objects import DISTRACTOR, OTHER, REFERENT, NamedObject, world_points
from maniskill_dda.tasks.common.poses import place_block
from maniskill_dda.tasks.common.registry import register_task

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_to_matrix

#: the fixture (named object) each fixture subtask is about; the other fixtures are what it could be mistaken for
FIXTURE_OF_SUBTASK = {"open_drawer": "drawer knob", "close_drawer": "drawer knob", "move_slider_left": "door knob",
                      "move_slider_right": "door knob", "turn_on_led": "button", "turn_off_led": "button",
                      "turn_on_lightbulb": "switch", "turn_off_lightbulb": "switch"}
#: the place each placing subtask puts the held block in; the other place is its alternative
PLACE_OF_SUBTASK = {"place_in_drawer": "drawer tray", "place_in_slider": "shelf"}
# How often the reset redraws the block layout looking for one where a pinned subtask is valid.
MAX_LAYOUT_TRIES = 300
# Room (m) the pushing fingers need behind a block in the drawer's lane (experts.PUSH_GAP plus a finger).
LANE_PUSH_GAP = 0.04
# The longest vertical move (m) that stays one straight screw move of the keypose executor (its limit is 0.25)
MAX_STRAIGHT_MOVE = 0.22
# How far (m) the hand rises after letting go of what it held before the next subtask's expert.
LET_GO_RISE = 0.06
# Fixture footprints keep this clearance (m) from block centres at reset, besides 0.035 m for the block:
# room for a top-down hand turned any way (its long side is ~0.21 m).
FOOTPRINT_MARGIN = 0.065


@dataclass(frozen=True)
class _SnapshotFrame:
    """What every block's state in one snapshot is measured against, read once per snapshot."""

    tcp: np.ndarray
    openness: float
    slider_q: float
    tray_pos: np.ndarray
    tray_rot_t: np.ndarray  # world -> tray link rotation
    slider_pos: np.ndarray
    slider_rot_t: np.ndarray  # world -> slider cabinet rotation
    footprints: list[tuple[float, float, float, float]]


@register_task("CALVIN-PlayTable-v1", family="calvin")
class PlayTableEnv(CalvinMirrorEnv):
    """
    **Task Description:**
    The CALVIN play desk: a Franka Panda at a desk with a sliding door in front of a roofless
    shelf, a drawer under the desktop that opens out of the desk's robot-side edge beside the
    robot, a light switch with its bulb, a push button with a green LED, and three blocks (a red
    cube, a blue bar, a pink flat square). An episode is one
    of CALVIN's 34 subtasks (open_drawer, move_slider_left, turn_on_led, lift_red_block_table,
    push_blue_block_right, rotate_pink_block_left, stack_block, ...), named by its instruction.
    The environment variant (`env_variant`, "A" to "D", a constructor argument) fixes the desk
    colour and stripes and where the slider cabinet, the drawer, the switch and the button
    stand; D is the held-out environment of CALVIN's ABC->D protocol.

    **Randomizations:**
    - the subtask (the variation; one of those whose precondition holds in the drawn scene) and its
      instruction paraphrase, from the episode seed
    - the drawer closed or open by 0.13-0.16 m, the sliding door at the right (0-0.03 m) or the left
      (0.17-0.20 m), the LED on or off, the switch (and so the bulb) on or off
    - the three blocks' positions on the desk, x in [-0.30, -0.11] m and y in [-0.40, 0.40] m, at least
      0.10 m apart and clear of the fixtures on the desk, and their yaws (a block that lands in front
      of the drawer, in its lane, can be pushed into it)
    - with a pinned subtask (reset option `subtask` or `variation`) the fixture state its precondition
      needs is set, and the block layout is redrawn (up to 300 times) until the precondition holds
    - reset option `chain` (subtask names, e.g. from `sample_chain`; `templates` their paraphrases)
      makes the episode that chain of instructions in the unpinned scene of the seed: the current
      subtask advances as soon as its oracle holds (play demos and their replay use it)

    **Success Conditions:**
    - CALVIN's task oracle for the current subtask holds between the snapshot taken when the subtask
      started and the current state (`subtasks.py`): e.g. the drawer moved out by more than 0.12 m,
      the door by more than 0.15 m to the left, the LED turned from off to on, the block lifted
      by more than 0.05 m and held, pushed by more than 0.1 m, turned by more than 60 degrees, a block
      from the desk in the drawer
    - with reset option `chain`: every subtask of the chain done in order
    """

    num_variations = len(SUBTASK_NAMES)

    def __init__(self, *args, env_variant: str = "A", **kwargs) -> None:
        if env_variant not in VARIANTS:
            raise ValueError(f"unknown env_variant {env_variant!r}; choose from {sorted(VARIANTS)}")
        self.env_variant = env_variant
        self.layout: VariantLayout = VARIANTS[env_variant]
        self.subtask = SUBTASK_NAMES[0]
        self.variation = 0
        self.template = 0
        self.start_snapshot: SceneSnapshot | None = None
        #: the TCP pose (position, wxyz) at the start of the episode: the robot's rest pose
        self.rest_tcp: tuple[np.ndarray, np.ndarray] | None = None
        self.chain: list[str] = []
        self.chain_templates: list[int] = []
        self.chain_index = 0
        self.chain_done_steps: list[int] = []
        self.led_on = False
        self.bulb_on = False
        self._button_latched = False
        super().__init__(*args, **kwargs)

    # ------------------------------------------------------------- variations
    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        """The paraphrases of subtask number `variation`."""
        return list(get_subtask(SUBTASK_NAMES[variation]).instructions)

    @staticmethod
    def subtask_instructions(name: str) -> list[str]:
        """The paraphrases of subtask `name`."""
        return list(get_subtask(name).instructions)

    @classmethod
    def variation_name(cls, variation: int) -> str:
        """The subtask name of a variation."""
        return SUBTASK_NAMES[variation]

    def desk_colors(self):
        """(desktop colour, trim colour, stripe count) of the environment variant."""
        return self.layout.desk_color, self.layout.trim_color, self.layout.stripes

    # ------------------------------------------------------------- scene
    def _load_objects(self, options: dict) -> None:
        self.slider = build_slider_cabinet(self.scene)
        self.drawer = build_drawer_unit(self.scene)
        self.button = build_button(self.scene)
        self.switch = build_switch(self.scene)
        self.door_link = self.slider.links_map["slider_door"]
        self.tray_link = self.drawer.links_map["drawer_tray"]
        self.cap_link = self.button.links_map["button_cap"]
        self.knob_link = self.switch.links_map["switch_knob"]
        self.led = build_light(self.scene, "led", LED_RADIUS, LED_OFF_COLOR, post_height=0.004)
        self.bulb = build_light(self.scene, "bulb", BULB_RADIUS, BULB_OFF_COLOR, post_height=BULB_POST_HEIGHT)
        self.blocks = {
            name: build_box_actor(self.scene, f"block_{name}", list(BLOCK_HALF[name]), BLOCK_COLOR[name],
                                  density=BLOCK_DENSITY,
                                  initial_pose=sapien.Pose(p=[-0.2, -0.1 + 0.1 * i, BLOCK_HALF[name][2]]))
            for i, name in enumerate(BLOCK_NAMES)
        }
        self._place_fixtures()

    def _place_fixtures(self) -> None:
        lay = self.layout
        self.slider.set_pose(sapien.Pose(p=[SLIDER_FRONT_X, lay.slider_y, 0.0]))
        dx, dy = lay.drawer_xy
        self.drawer.set_pose(sapien.Pose(p=[dx, dy, 0.0]))
        sx, sy = lay.switch_xy
        self.switch.set_pose(sapien.Pose(p=[sx, sy, 0.0]))
        self.bulb.set_pose(sapien.Pose(p=[sx + BULB_OFFSET[0], sy + BULB_OFFSET[1], 0.0]))
        bx, by = lay.button_xy
        self.button.set_pose(sapien.Pose(p=[bx, by, 0.0]))
        self.led.set_pose(sapien.Pose(p=[bx + LED_OFFSET[0], by + LED_OFFSET[1], 0.0]))

    def fixture_positions(self) -> dict[str, np.ndarray]:
        """World positions of the fixtures' frames: slider, drawer, button, switch, led, bulb."""
        return {name: self.pose_of(actor)[0] for name, actor in (
            ("slider", self.slider), ("drawer", self.drawer), ("button", self.button), ("switch", self.switch),
            ("led", self.led), ("bulb", self.bulb))}

    def footprints(self) -> list[tuple[float, float, float, float]]:
        """Desk rectangles (x0, x1, y0, y1) that the fixtures on the desk cover: the slider cabinet (knob
        included), the switch with its bulb, and the button with its LED. The drawer is under the desk."""
        lay = self.layout
        knob = 2 * KNOB_HALF[0]
        sx, sy = lay.switch_xy
        bx, by = lay.button_xy
        h = BUTTON_HOUSING_HALF[0]
        return [
            (SLIDER_FRONT_X - knob, SLIDER_FRONT_X + SLIDER_DEPTH, lay.slider_y - SLIDER_WIDTH / 2,
             lay.slider_y + SLIDER_WIDTH / 2),
            (sx - SWITCH_BASE_HALF[0], sx + BULB_OFFSET[0] + BULB_RADIUS, sy - SWITCH_BASE_HALF[1],
             sy + SWITCH_BASE_HALF[1]),
            (bx - h, bx + LED_OFFSET[0] + LED_RADIUS, by - h, by + h),
        ]

    def tall_footprints(self) -> list[tuple[float, float, float, float]]:
        """The footprints of the fixtures that stand taller than a low hand's palm: the slider cabinet and
        the switch with its bulb on a post."""
        return self.footprints()[:2]

    def on_desk(self, xy: np.ndarray) -> bool:
        """Whether a point (world xy) is over the desktop."""
        return bool(DESK_X[0] <= xy[0] <= DESK_X[1] and DESK_Y[0] <= xy[1] <= DESK_Y[1])

    def in_drawer_lane(self, name: str,
                       poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None) -> bool:
        """Whether block `name` lies on the desk in front of the drawer, where a push towards the robot sends it
        over the desk edge into the open tray: its centre within `DRAWER_LANE_HALF` of the drawer's centre line,
        at most `DRAWER_LANE_DEPTH` from the edge, and no other block between it and the edge or where the
        pushing fingers come down behind it. `poses` are the blocks' `block_poses()`, if already read."""
        poses = poses or self.block_poses()
        pos, _, ext = poses[name]
        if abs(pos[1] - self.layout.drawer_y) > DRAWER_LANE_HALF or pos[0] - DESK_X[0] > DRAWER_LANE_DEPTH:
            return False
        behind = pos[0] + ext[0] + LANE_PUSH_GAP
        for other, (opos, _, oext) in poses.items():
            if other == name:
                continue
            if abs(opos[1] - pos[1]) < ext[1] + oext[1] + 0.015 and opos[0] - oext[0] < behind + 0.03:
                return False
        return True

    def block_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Every block's (position, wxyz quaternion, world-axis half extent), read from the simulator once."""
        poses = {}
        for name, block in self.blocks.items():
            pos, quat = self.pose_of(block)
            poses[name] = (pos, quat, block_extent(BLOCK_HALF[name], quat))
        return poses

    # ------------------------------------------------------------- fixture state
    @property
    def drawer_q(self) -> float:
        """How far the drawer is open (m)."""
        return float(self.drawer.get_qpos()[0, 0].item())

    @property
    def slider_q(self) -> float:
        """The sliding door's position (m): 0 at the right, SLIDER_TRAVEL at the left."""
        return float(self.slider.get_qpos()[0, 0].item())

    @property
    def switch_q(self) -> float:
        """The switch knob's position (m) along its slot (towards +y turns the bulb on)."""
        return float(self.switch.get_qpos()[0, 0].item())

    @property
    def button_depth(self) -> float:
        """How far the button's cap is pushed down (m, 0 at rest)."""
        return -float(self.button.get_qpos()[0, 0].item())

    @staticmethod
    def _set_joint(articulation, q: float) -> None:
        articulation.set_qpos(np.full((1, 1), q, dtype=np.float32))
        articulation.set_qvel(np.zeros((1, 1), dtype=np.float32))

    def set_drawer(self, q: float) -> None:
        """Put the drawer at opening `q` (m), at rest."""
        self._set_joint(self.drawer, float(np.clip(q, 0.0, DRAWER_TRAVEL)))

    def set_slider(self, q: float) -> None:
        """Put the sliding door at `q` (m), at rest."""
        self._set_joint(self.slider, float(np.clip(q, 0.0, SLIDER_TRAVEL)))

    def set_switch(self, q: float) -> None:
        """Put the switch knob at `q` (m) and the bulb in the state the position gives."""
        self._set_joint(self.switch, float(np.clip(q, 0.0, SWITCH_TRAVEL)))
        self._update_lights(force=True)

    def set_led(self, on: bool) -> None:
        """Turn the LED on or off directly (as if the button had been pressed)."""
        self.led_on = bool(on)
        set_color(self.led, LED_ON_COLOR if self.led_on else LED_OFF_COLOR)

    def get_state_dict(self):
        """ManiSkill's state (actors, articulations, controller) plus the lights, which live outside the
        physics: ``calvin_lights`` = [[LED on, bulb on, button latched]]."""
        state = super().get_state_dict()
        state["calvin_lights"] = torch.tensor([[float(self.led_on), float(self.bulb_on),
                                                float(self._button_latched)]])
        return state

    def set_state_dict(self, state: dict, env_idx=None) -> None:
        """Restore a `get_state_dict` state, lights included (a state without them keeps the current ones)."""
        state = dict(state)
        lights = state.pop("calvin_lights", None)
        super().set_state_dict(state, env_idx)
        if lights is not None:
            led, bulb, latched = (bool(v > 0.5) for v in torch.as_tensor(lights).reshape(-1)[:3])
            self.set_led(led)
            self.bulb_on = bulb
            set_color(self.bulb, BULB_ON_COLOR if bulb else BULB_OFF_COLOR)
            self._button_latched = latched

    def _update_lights(self, force: bool = False) -> None:
        depth = self.button_depth
        if not self._button_latched and depth > BUTTON_PRESS_THRESHOLD:
            self._button_latched = True
            self.set_led(not self.led_on)
        elif self._button_latched and depth < BUTTON_RELEASE_THRESHOLD:
            self._button_latched = False
        frac = self.switch_q / SWITCH_TRAVEL
        bulb = self.bulb_on
        if frac > SWITCH_ON_FRACTION:
            bulb = True
        elif frac < SWITCH_OFF_FRACTION:
            bulb = False
        if force:
            bulb = frac >= 0.5
        if bulb != self.bulb_on or force:
            self.bulb_on = bulb
            set_color(self.bulb, BULB_ON_COLOR if bulb else BULB_OFF_COLOR)

    def _after_control_step(self):
        # The LED toggles once per press and the bulb follows the switch; tracked after every step.
        self._update_lights()

    # ------------------------------------------------------------- episodes
    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        self._place_fixtures()
        # Draw everything whether or not options pin it, so the rest of the episode is the same.
        drawer_open = bool(rng.rand() < 0.5)
        drawer_q = float(rng.uniform(0.13, DRAWER_TRAVEL))
        slider_left = bool(rng.rand() < 0.5)
        slider_q = float(rng.uniform(0.17, SLIDER_TRAVEL) if slider_left else rng.uniform(0.0, 0.03))
        led = bool(rng.rand() < 0.5)
        bulb = bool(rng.rand() < 0.5)
        drawn_subtask = int(rng.randint(1 << 30))
        drawn_template = int(rng.randint(1 << 30))
        pinned = options.get("subtask", None)
        if pinned is None and "variation" in options:
            pinned = SUBTASK_NAMES[self.check_variation(options["variation"])]
        if pinned is not None:
            get_subtask(pinned)
            # Put the fixtures in the state the pinned subtask starts from.
            drawer_open = {"open_drawer": False, "close_drawer": True, "place_in_drawer": True,
                           "push_into_drawer": True}.get(pinned, drawer_open) or "block_drawer" in pinned
            slider_left = {"move_slider_left": False, "move_slider_right": True}.get(pinned, slider_left)
            if pinned == "move_slider_left":
                slider_q = min(slider_q, 0.03)
            elif pinned == "move_slider_right":
                slider_q = max(slider_q, 0.17)
            led = {"turn_on_led": False, "turn_off_led": True}.get(pinned, led)
            bulb = {"turn_on_lightbulb": False, "turn_off_lightbulb": True}.get(pinned, bulb)
        self.set_drawer(drawer_q if drawer_open else 0.0)
        self.set_slider(slider_q)
        self.set_switch(SWITCH_TRAVEL if bulb else 0.0)
        self.set_led(led)
        self._button_latched = False
        self._set_joint(self.button, 0.0)
        joint = self.button.active_joints[0]
        joint.set_drive_properties(*BUTTON_SPRING)
        joint.set_drive_target(np.zeros((1, 1), dtype=np.float32))
        for _ in range(MAX_LAYOUT_TRIES if pinned is not None else 1):
            self._place_blocks(rng)
            snap = self.snapshot()
            if pinned is None or get_subtask(pinned).is_valid(snap):
                break
        valid = valid_subtasks(snap)
        name = pinned if pinned is not None else valid[drawn_subtask % len(valid)]
        template = options.get("template", None)
        self.set_subtask(name, drawn_template % len(get_subtask(name).instructions) if template is None
                         else int(template))
        self.rest_tcp = self.pose_of(self.agent.tcp)
        self._start_chain(options.get("chain"), options.get("templates"))

    def _start_chain(self, chain, templates) -> None:
        """Reset option `chain` (subtask names, with optional `templates`): the episode is that chain, and
        the env moves on to the next subtask as soon as the current one's oracle holds (`_success`)."""
        self.chain = [get_subtask(n).name for n in chain] if chain else []
        self.chain_templates = [int(t) for t in templates] if templates else [0] * len(self.chain)
        if len(self.chain_templates) != len(self.chain):
            raise ValueError(f"reset option templates has {len(self.chain_templates)} entries for a chain of "
                             f"{len(self.chain)} subtasks")
        self.chain_index = 0
        #: the env step at which each finished subtask of the chain was done
        self.chain_done_steps: list[int] = []
        if self.chain:
            self.set_subtask(self.chain[0], self.chain_templates[0])

    def _place_blocks(self, rng: np.random.RandomState) -> None:
        """Draw the blocks' positions and yaws on the desk, clear of the fixtures on it."""
        low, high = BLOCK_REGION
        rects = self.footprints()
        m = FOOTPRINT_MARGIN + 0.035

        def clear(p: np.ndarray) -> bool:
            return not any(x0 - m < p[0] < x1 + m and y0 - m < p[1] < y1 + m for (x0, x1, y0, y1) in rects)

        for _ in range(500):
            xy = sample_separated_xy(rng, len(BLOCK_NAMES), low, high, BLOCK_SEPARATION)
            if all(clear(p) for p in xy):
                break
        else:
            # Where the fixtures leave little room (environment D) a joint draw can miss 500 times; placing
            # the blocks one by one then finds a layout. Seeds whose joint draw fits keep their scenes.
            try:
                xy = sample_separated_xy_one_by_one(rng, len(BLOCK_NAMES), low, high, BLOCK_SEPARATION, accept=clear)
            except RuntimeError as e:
                raise RuntimeError(f"could not place the blocks clear of the fixtures in environment "
                                   f"{self.env_variant}: {e}") from e
        yaws = rng.uniform(-np.pi, np.pi, size=len(BLOCK_NAMES))
        for (name, block), (x, y), yaw in zip(self.blocks.items(), xy, yaws, strict=True):
            place_block(block, np.array([x, y, BLOCK_HALF[name][2] + 0.0005]), float(yaw))

    def set_subtask(self, name: str, template: int = 0) -> None:
        """Start subtask `name` now: snapshot the state (the oracle's start) and set the instruction."""
        sub = get_subtask(name)
        if not 0 <= int(template) < len(sub.instructions):
            raise ValueError(f"template {template} out of range: {name} has {len(sub.instructions)} paraphrases")
        self.subtask = name
        self.variation = SUBTASK_NAMES.index(name)
        self.template = int(template)
        self.instruction = sub.instructions[self.template]
        self.start_snapshot = self.snapshot()

    def subtask_valid(self) -> bool:
        """Whether the current subtask's precondition held when it started."""
        return bool(get_subtask(self.subtask).is_valid(self.start_snapshot))

    def sample_chain(self, rng: np.random.Generator, length: int = CHAIN_LENGTH) -> list[str]:
        """A chain of `length` subtasks valid from the current state, drawn as CALVIN does (`chains.py`)."""
        snap = self.snapshot()
        return sample_chain(snap, rng, valid_subtasks(snap), drawer_open_at=DRAWER_OPEN_ENOUGH,
                            slider_left_at=SLIDER_TRAVEL / 2, length=length)

    def path_to(self, name: str) -> list[str] | None:
        """The shortest list of subtasks after which subtask `name` can start (`chains.path_to`)."""
        snap = self.snapshot()
        return path_to(snap, name, valid_subtasks(snap), drawer_open_at=DRAWER_OPEN_ENOUGH,
                       slider_left_at=SLIDER_TRAVEL / 2)

    # ------------------------------------------------------------- state snapshot
    def gripper_openness(self) -> float:
        """Finger opening in [0, 1] (1 = fully open)."""
        return float(self.proprio_state()[7])

    def _block_state(self, name: str, poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
                     frame: _SnapshotFrame) -> BlockState:
        pos, quat, ext = poses[name]
        tops = {n: (p, e, p[2] + e[2]) for n, (p, _, e) in poses.items()}
        bottom = pos[2] - ext[2]
        lo, hi = drawer_tray_interior()
        local_t = frame.tray_rot_t @ (pos - frame.tray_pos)
        in_drawer = bool(np.all(local_t >= lo) and np.all(local_t <= hi))
        slo, shi = slider_interior()
        local_s = frame.slider_rot_t @ (pos - frame.slider_pos)
        in_slider = bool(np.all(local_s >= slo) and np.all(local_s <= shi))

        def surface(tol: float) -> tuple[str | None, str | None]:
            """(support, block under) for a bottom within `tol` of a surface."""
            if in_drawer:
                return "drawer", None
            if in_slider:
                return ("slider" if bottom < tol else None), None
            for other, (opos, oext, otop) in tops.items():
                if other != name and -SUPPORT_TOL < bottom - otop < tol and np.all(
                        np.abs(pos[:2] - opos[:2]) <= oext[:2] + 0.005):
                    return "block", other
            return ("table" if -SUPPORT_TOL < bottom < tol and self.on_desk(pos) else None), None

        support, under = surface(SUPPORT_TOL)
        held = bool(np.linalg.norm(pos - frame.tcp) < HELD_DISTANCE and frame.openness < 0.9)
        over = support if support is not None or not held else surface(SUPPORT_TOL + HELD_OVER)[0]
        door_y = slider_door_centre_y(frame.slider_q)
        behind = in_slider and abs(local_s[1] - door_y) < DOOR_WIDTH / 2
        room_left = room_right = 0.0
        if support == "table":
            room_left, room_right = self._room(name, poses, frame.footprints)
        lane = support == "table" and not held and self.in_drawer_lane(name, poses)
        return BlockState(tuple(float(v) for v in pos), tuple(float(v) for v in quat), support, under, held,
                          bool(behind), room_left, room_right, over, lane)

    def _room(self, name: str, poses: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]],
              footprints: list[tuple[float, float, float, float]]) -> tuple[float, float]:
        """Free distance (m) to the left (+y) and right (-y) of a block on the desk: fixtures, blocks, desk edge."""
        pos, _, ext = poses[name]
        rooms = []
        for sign in (1.0, -1.0):
            edge = pos[1] + sign * ext[1]
            free = DESK_Y[1] - edge if sign > 0 else edge - DESK_Y[0]
            obstacles = list(footprints)
            for other, (opos, _, oext) in poses.items():
                if other != name:
                    obstacles.append((opos[0] - oext[0], opos[0] + oext[0], opos[1] - oext[1], opos[1] + oext[1]))
            for x0, x1, y0, y1 in obstacles:
                # the block's x band plus a gripper's width
                if x1 < pos[0] - ext[0] - 0.03 or x0 > pos[0] + ext[0] + 0.03:
                    continue
                gap = y0 - edge if sign > 0 else edge - y1
                if gap >= 0:
                    free = min(free, gap)
            rooms.append(float(max(free, 0.0)))
        return rooms[0], rooms[1]

    def snapshot(self) -> SceneSnapshot:
        """The state the subtask oracles compare: fixture joints, lights, block poses and supports.

        It runs at every control step of a chain, so each pose is read from the simulator once."""
        poses = self.block_poses()
        tray_pos, tray_quat = self.pose_of(self.tray_link)
        slider_pos, slider_quat = self.pose_of(self.slider)
        frame = _SnapshotFrame(tcp=self.tcp_position(), openness=self.gripper_openness(), slider_q=self.slider_q,
                               tray_pos=tray_pos, tray_rot_t=quat_to_matrix(tray_quat).T, slider_pos=slider_pos,
                               slider_rot_t=quat_to_matrix(slider_quat).T, footprints=self.footprints())
        blocks = {name: self._block_state(name, poses, frame) for name in self.blocks}
        return SceneSnapshot(self.drawer_q, self.slider_q, bool(self.led_on), bool(self.bulb_on), blocks)

    # ------------------------------------------------------------- success
    def _track_state(self) -> None:
        # A chain (reset option) advances at every step: each next subtask starts (with its
        # snapshot) at the step the previous one's oracle first holds.
        if not self.chain:
            return
        while self.chain_index < len(self.chain) and subtask_success(self.subtask, self.start_snapshot,
                                                                     self.snapshot()):
            self.chain_done_steps.append(int(self.elapsed_steps[0]))
            self.chain_index += 1
            if self.chain_index < len(self.chain):
                self.set_subtask(self.chain[self.chain_index], self.chain_templates[self.chain_index])

    def _success(self) -> bool:
        if not self.chain:
            return subtask_success(self.subtask, self.start_snapshot, self.snapshot())
        return self.chain_index == len(self.chain)  # every subtask of the chain done, in order

    # ------------------------------------------------------------- named objects (privileged, for the record)
    def declare_objects(self) -> dict[str, NamedObject]:
        """The desk's named objects now, with roles for the current subtask: the three blocks (picked up),
        the fixtures where the experts take hold of them (drawer knob, door knob, button top, switch knob;
        a grasp holds the knob's link) and the two places a held block goes (the drawer tray, the shelf).

        The referent is what the subtask's instruction names: its block (the other blocks are the
        distractors), its fixture (the other fixtures), or its place (the other place). Stacking,
        unstacking and pushing into the drawer name no particular object: no referent.
        """
        from maniskill_dda.tasks.calvin.experts import drawer_drop_point, fixture_handles, shelf_drop_point

        block = get_subtask(self.subtask).block
        referent = (f"{block} block" if block else FIXTURE_OF_SUBTASK.get(self.subtask)
                    or PLACE_OF_SUBTASK.get(self.subtask))
        if block:
            group = [f"{b} block" for b in BLOCK_NAMES]
        elif self.subtask in FIXTURE_OF_SUBTASK:
            group = list(FIXTURE_OF_SUBTASK.values())
        else:
            group = list(PLACE_OF_SUBTASK.values())

        def role(name: str) -> str:
            return REFERENT if name == referent else DISTRACTOR if referent and name in group else OTHER

        objects = {f"{b} block": NamedObject(world_points(actor), role(f"{b} block"), actor)
                   for b, actor in self.blocks.items()}
        handles = fixture_handles(self)
        for name, key, link in (("drawer knob", "drawer", self.tray_link), ("door knob", "door", self.door_link),
                                ("button", "button", self.cap_link), ("switch", "switch", self.knob_link)):
            objects[name] = NamedObject(handles[key], role(name), link)
        # a place's point is where a block set down there has its centre
        tray, _ = self.pose_of(self.tray_link)
        shelf, _ = self.pose_of(self.slider)
        rise = float(np.mean([BLOCK_HALF[b][2] for b in BLOCK_NAMES]))
        objects["drawer tray"] = NamedObject([*drawer_drop_point(self), tray[2] + TRAY_FLOOR_TOP + rise],
                                             role("drawer tray"))
        objects["shelf"] = NamedObject([*shelf_drop_point(self), shelf[2] + rise], role("shelf"))
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        """The scripted expert of the current subtask (see `experts.py` for which subtasks have one)."""
        from maniskill_dda.tasks.calvin.experts import EXPERTS

        if self.subtask not in EXPERTS:
            raise NotImplementedError(f"no scripted expert for CALVIN subtask '{self.subtask}'")
        return self._let_go_then(EXPERTS[self.subtask])

    def _let_go_then(self, expert) -> Iterator[Keypose]:
        """Run `expert`, first opening the hand and rising if it is closed and the subtask does not place
        what it holds. In a chain the next instruction comes as soon as the previous subtask's oracle
        holds, which can be before its expert let go (a rotated block is still held)."""
        keeps_block = self.subtask in ("place_in_slider", "place_in_drawer") or (
            self.subtask == "stack_block" and bool(self.snapshot().held()))
        if not keeps_block and self.gripper_openness() < 0.9:
            pos, quat = self.pose_of(self.agent.tcp)
            yield Keypose(pos, quat, True)
            yield Keypose(pos + np.array([0.0, 0.0, LET_GO_RISE]), quat, True)
        rest_pos, rest_quat = self.rest_tcp
        pos, quat = self.pose_of(self.agent.tcp)
        # Back to the rest pose first when the previous subtask left the arm elsewhere: every expert is
        # written from it (its wrist mid-range), and a turn from a far wrist angle can leave the joint range.
        # The rest pose hangs just above the slider cabinet: a joint-space move there from low down would
        # sweep through the cabinet, so the hand first rises straight up.
        if not keeps_block and (np.linalg.norm(pos - rest_pos) > 0.03 or quat_angle(quat, rest_quat) > 0.2):
            up = min(TRAVEL_Z, pos[2] + MAX_STRAIGHT_MOVE)
            if pos[2] < up - 0.01:
                yield Keypose(np.array([pos[0], pos[1], up]), quat, True)
            yield Keypose(rest_pos, rest_quat, True)
        # Likewise the expert's first keypose is approached from straight above it, at `TRAVEL_Z` (or as high
        # as one straight move down allows): the joint-space move from the rest pose stays high.
        for i, kp in enumerate(expert(self)):
            high = min(TRAVEL_Z, kp.position[2] + MAX_STRAIGHT_MOVE)
            if i == 0 and not keeps_block and kp.position[2] < high - 0.01:
                yield Keypose(np.array([kp.position[0], kp.position[1], high]), kp.quat, kp.gripper_open)
            yield kp



def wrong_outcome(env) -> None:
    """Change the desk in a way that is not the current subtask: toggle the LED (the bulb, for the LED's
    own subtasks). For the generic task tests: no subtask's oracle may count it."""
    base = env.unwrapped
    if base.subtask.endswith("_led"):
        bulb = base.bulb_on
        base.set_switch(0.0 if bulb else SWITCH_TRAVEL)
        assert base.bulb_on != bulb
    else:
        led = base.led_on
        base.set_led(not led)
        assert base.led_on != led
