"""Scripted experts of the CALVIN play desk: keypose generators computed from the current state.

Each expert yields `Keypose`s (world position, wxyz quaternion, gripper open) one by one,
like the RLBench tasks' `expert_keyposes`; the keypose executor reaches each and then the
gripper actuates. The moves approach every fixture and block from above, so that the
long-move planner, which knows nothing of the scene, never sweeps the arm through it.

Expert success per subtask and environment is in `tasks/calvin/README.md`, generated from the
sweeps of `benchmarks/calvin_expert_success.py`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from maniskill_dda.tasks.calvin.constants import (
    BLOCK_HALF,
    BLOCK_NAMES,
    BLOCK_REGION,
    BUTTON_CAP_HALF_LENGTH,
    BUTTON_TRAVEL,
    DESK_X,
    DOOR_KNOB_Z,
    DOOR_THICKNESS,
    DRAWER_KNOB_HALF,
    DRAWER_KNOB_Z,
    DRAWER_TRAVEL,
    KNOB_HALF,
    SLIDER_HEIGHT,
    SLIDER_TRAVEL,
    SWITCH_KNOB_HALF,
    SWITCH_TRAVEL,
    TRAVEL_Z,
    TRAY_FLOOR_TOP,
    TRAY_WALL_TOP,
)
from maniskill_dda.tasks.calvin.fixtures import block_extent, drawer_tray_interior, slider_interior
from maniskill_dda.tasks.common.panda_env import REST_DOWN
from maniskill_dda.tasks.common.poses import down_quat, nearest_symmetric_yaw, wrap_angle, yaw_of

from maniskill_dda.actions import Keypose

if TYPE_CHECKING:
    from maniskill_dda.tasks.calvin.play_table import PlayTableEnv

Expert = Callable[["PlayTableEnv"], Iterator[Keypose]]

HOVER = 0.08  # TCP height above a knob, cap or block before descending onto it
FINGERTIP_BELOW_TCP = 0.0085  # closed Panda fingertips reach this far below the TCP
GRASP_DEPTH = 0.015  # TCP below a block's top when grasping
LIFT = 0.10  # how far a lifted block is raised
PUSH_TCP_Z = 0.02  # TCP height while pushing a block (fingertips ~1 cm above the desk)
PUSH_GAP = 0.03  # TCP starts this far behind the block's face
PUSH_STROKE = 0.17  # TCP travel while pushing (the block moves ~0.14 m)
SAFE_Z = 0.19  # approach height over the button: clear of the cabinet walls and the switch
STACK_CLEARANCE = 0.03  # held block bottom above the lower block's top while carrying
RELEASE_GAP = 0.004
HAND_HALF_LONG = 0.11  # half the Panda hand's length along its fingers' closing axis, with a margin
HAND_HALF_SHORT = 0.04  # half the hand's width across its fingers' closing axis, with a margin
PALM_ABOVE_TCP = 0.045  # the hand's underside is this far above the TCP (the fingers are below it)
DROP_CLEARANCE = 0.012  # a block is let go with its bottom this far above where it lands
FIXTURE_MARGIN = 0.03  # a drop point keeps this far from the tray's ends
SHELF_HALF_OFFSET = 0.095  # drop point's y offset from the shelf's middle (inside the open half)
FREE_SPOT_MARGIN = 0.09  # a free desk spot keeps this far from the fixtures' footprints
DRAWER_KNOB_GRIP = 0.015  # the drawer knob is gripped this far in from its outer end
HAND_HALF_THICK = 0.03  # half the Panda hand's thickness across its fingers' closing axis
HAND_HALF_LONG_REAL = 0.105  # half the Panda hand's length along its fingers' closing axis
DRAWER_GRASP_MAX_TURN = np.deg2rad(10.0)  # a block in the drawer turned further is gripped with the fingers along y
DRAWER_HOVER_Z = 0.09  # TCP height above a block in the drawer before descending: clear of the blocks on the desk
OPEN_FINGER_GAP = 0.04  # the open fingers' inner faces are this far from the TCP along the closing axis
OPEN_FINGER_REACH = 0.065  # the open fingers' outer faces reach this far from the TCP along the closing axis
DESK_EDGE_CLEARANCE = 0.008  # a hand reaching below the desk top keeps this far from the desk edge
PUSH_PAST_EDGE = 0.05  # push_into_drawer's TCP ends this far beyond the desk edge: the block is shoved well past it
LANE_STAGING = 0.07  # push_into_drawer's first stroke leaves the block's centre this far from the desk edge
FINGER_HALF = 0.01  # half the closed fingers' thickness along a push


def _grasp_slide(knob: np.ndarray, yaw: float, delta: np.ndarray) -> Iterator[Keypose]:
    """Grasp a knob from above (fingers across yaw + 90 deg), move it by `delta`, let go and rise."""
    q = down_quat(yaw)
    up = np.array([0.0, 0.0, HOVER])
    yield Keypose(knob + up, q, True)
    yield Keypose(knob, q, False)
    yield Keypose(knob + delta, q, False)
    yield Keypose(knob + delta, q, True)
    yield Keypose(knob + delta + up, q, True)


def _drawer_knob(env: PlayTableEnv) -> np.ndarray:
    # Grasp the knob's outer part: the hand then stays clear of the desk edge above the drawer front.
    pos, _ = env.pose_of(env.tray_link)
    return pos + np.array([-2 * DRAWER_KNOB_HALF[0] + DRAWER_KNOB_GRIP, 0.0, DRAWER_KNOB_Z])


def _door_knob(env: PlayTableEnv) -> np.ndarray:
    pos, _ = env.pose_of(env.door_link)
    return pos + np.array([-DOOR_THICKNESS / 2 - KNOB_HALF[0] - 0.003, 0.0, DOOR_KNOB_Z])


def _button_top(env: PlayTableEnv) -> np.ndarray:
    pos, _ = env.pose_of(env.cap_link)
    return pos + np.array([0.0, 0.0, BUTTON_CAP_HALF_LENGTH])


def _switch_knob(env: PlayTableEnv) -> np.ndarray:
    pos, _ = env.pose_of(env.knob_link)
    return pos + np.array([0.0, 0.0, SWITCH_KNOB_HALF[2] + 0.006])


def fixture_handles(env: PlayTableEnv) -> dict[str, np.ndarray]:
    """Where the experts take hold of each fixture now (world, m): the drawer knob, the sliding door's
    knob, the button cap's top and the switch knob."""
    return {"drawer": _drawer_knob(env), "door": _door_knob(env), "button": _button_top(env),
            "switch": _switch_knob(env)}


def open_drawer(env: PlayTableEnv) -> Iterator[Keypose]:
    """Grasp the drawer knob (fingers across it) and pull the drawer out to 0.01 m short of its stop."""
    target = DRAWER_TRAVEL - 0.01
    yield from _grasp_slide(_drawer_knob(env), 0.0, np.array([-(target - env.drawer_q), 0.0, 0.0]))


def close_drawer(env: PlayTableEnv) -> Iterator[Keypose]:
    """Grasp the drawer knob and push the drawer in to its stop."""
    yield from _grasp_slide(_drawer_knob(env), 0.0, np.array([env.drawer_q + 0.003, 0.0, 0.0]))


def move_slider(direction: float) -> Expert:
    """Expert for the sliding door: grasp its knob and slide it to the left (+1) or right (-1) end."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        target = SLIDER_TRAVEL - 0.005 if direction > 0 else 0.005
        yield from _grasp_slide(_door_knob(env), 0.0, np.array([0.0, target - env.slider_q, 0.0]))

    return expert


def press_button(env: PlayTableEnv) -> Iterator[Keypose]:
    """Press the button once with the closed gripper (toggles the LED), hand turned to keep clear of neighbours."""
    top = _button_top(env)
    q = down_quat(np.pi / 2)
    above = np.array([top[0], top[1], max(top[2] + 0.05, SAFE_Z)])
    yield Keypose(above, q, False)
    yield Keypose(top - np.array([0.0, 0.0, BUTTON_TRAVEL + 0.002 - FINGERTIP_BELOW_TCP]), q, False)
    yield Keypose(above, q, False)


def flip_switch(on: bool) -> Expert:
    """Expert for the light switch: grasp the knob and slide it to the on (+y) or off end of its slot."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        knob = _switch_knob(env)
        target = SWITCH_TRAVEL if on else 0.0
        yield from _grasp_slide(knob, 0.0, np.array([0.0, target - env.switch_q + (0.004 if on else -0.004), 0.0]))

    return expert


def hand_clear(env: PlayTableEnv, centre: np.ndarray, yaw: float) -> bool:
    """Whether a top-down hand at `centre` turned by `yaw` keeps clear of the slider cabinet and the switch.

    The hand is a rectangle `HAND_HALF_LONG` along its fingers' closing axis (yaw + 90 deg) by
    `HAND_HALF_SHORT` across; the two fixtures stand taller than a low hand's palm.
    """
    long_axis = np.array([-np.sin(yaw), np.cos(yaw)])
    short_axis = np.array([np.cos(yaw), np.sin(yaw)])
    tall = env.tall_footprints()
    for a in np.linspace(-HAND_HALF_LONG, HAND_HALF_LONG, 9):
        for b in (-HAND_HALF_SHORT, 0.0, HAND_HALF_SHORT):
            x, y = np.asarray(centre[:2]) + a * long_axis + b * short_axis
            if any(x0 <= x <= x1 and y0 <= y <= y1 for x0, x1, y0, y1 in tall):
                return False
    return True


def _block_grasp(env: PlayTableEnv, name: str, reference: float = 0.0,
                 turn: float = 0.0) -> tuple[np.ndarray, float]:
    """(TCP grasp position, grasp yaw) for a top-down grasp across a pair of the block's faces.

    Of the grasp yaws (every quarter turn) the one nearest `reference` whose hand keeps clear of the
    tall fixtures, at the grasp and, if `turn` is not 0, after turning by `turn`.
    """
    pos, quat = env.pose_of(env.blocks[name])
    top = pos[2] + BLOCK_HALF[name][2]
    grasp = np.array([pos[0], pos[1], top - GRASP_DEPTH])
    base = nearest_symmetric_yaw(yaw_of(quat), np.pi / 2, reference)
    options = [base, base + np.pi / 2, base - np.pi / 2] if turn == 0 else [base, base - turn]
    for yaw in options:
        if hand_clear(env, grasp, yaw) and (turn == 0 or hand_clear(env, grasp, yaw + turn)):
            return grasp, float(yaw)
    return grasp, float(base)


def lift_block(name: str) -> Expert:
    """Expert for lift_<name>_block_*: grasp the block from above and raise it by 0.10 m (it stays held)."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        grasp, yaw = _block_grasp(env, name)
        q = down_quat(yaw)
        yield Keypose(grasp + [0.0, 0.0, HOVER], q, True)
        yield Keypose(grasp, q, False)
        yield Keypose(grasp + [0.0, 0.0, LIFT], q, False)

    return expert


def _push_yaw(env: PlayTableEnv, start: np.ndarray, end: np.ndarray) -> float:
    """Hand yaw for a push along y from `start` to `end`: the hand's long side (its fingers' closing axis,
    ~0.21 m) along x, so that both fingers' flat side meets the block, unless that sweeps the hand into the
    slider cabinet or the switch; then along y (one finger pushes)."""
    for yaw in (np.pi / 2, 0.0):
        if all(hand_clear(env, start + t * (end - start), yaw) for t in np.linspace(0.0, 1.0, 6)):
            return yaw
    return 0.0


def push_block(name: str, direction: float) -> Expert:
    """Expert for push_<name>_block_<side>: closed fingers down beside the block, a straight push along +-y, rise."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        pos, quat = env.pose_of(env.blocks[name])
        ext = block_extent(BLOCK_HALF[name], quat)
        start = np.array([pos[0], pos[1] - direction * (ext[1] + PUSH_GAP), PUSH_TCP_Z])
        end = start + np.array([0.0, direction * PUSH_STROKE, 0.0])
        q = down_quat(_push_yaw(env, start, end))
        yield Keypose(start + [0.0, 0.0, HOVER], q, False)
        yield Keypose(start, q, False)
        yield Keypose(end, q, False)
        yield Keypose(end + [0.0, 0.0, HOVER], q, False)

    return expert


def rotate_block(name: str, direction: float) -> Expert:
    """Expert for rotate_<name>_block_<side>: grasp, raise 1.5 cm, turn the hand 90 deg, set down, let go."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        # Start a quarter turn to the other side of the rest yaw, so the wrist stays mid-range.
        grasp, yaw = _block_grasp(env, name, reference=-direction * np.pi / 4, turn=direction * np.pi / 2)
        q0, q1 = down_quat(yaw), down_quat(yaw + direction * np.pi / 2)
        up = grasp + [0.0, 0.0, 0.015]
        yield Keypose(grasp + [0.0, 0.0, HOVER], q0, True)
        yield Keypose(grasp, q0, False)
        yield Keypose(up, q0, False)
        yield Keypose(up, q1, False)
        yield Keypose(grasp + [0.0, 0.0, 0.003], q1, True)
        yield Keypose(grasp + [0.0, 0.0, HOVER], q1, True)

    return expert


def _hand_yaw(env: PlayTableEnv) -> float:
    """The yaw of the (top-down) hand now, in `down_quat`'s convention."""
    return wrap_angle(yaw_of(env.pose_of(env.agent.tcp)[1]) - yaw_of(REST_DOWN))


def stack_block(env: PlayTableEnv) -> Iterator[Keypose]:
    """Put a block on the red cube (on the first other block on the desk if red is away).

    The held block if there is one (CALVIN's stack_block places the grasped block); otherwise
    the block on the desk nearest the base is grasped first.
    """
    snap = env.snapshot()
    on_table = [n for n in BLOCK_NAMES if snap.blocks[n].support == "table"]
    base = "red" if "red" in on_table else on_table[0]
    base_pos = np.asarray(snap.blocks[base].position)
    base_top = base_pos[2] + BLOCK_HALF[base][2]
    held = snap.held()
    if held:
        top_name, yaw = held[0], _hand_yaw(env)
        q = down_quat(yaw)
        tcp = env.tcp_position()
        below_tcp = tcp[2] - env.pose_of(env.blocks[top_name])[0][2]
        carry_z = max(base_top + STACK_CLEARANCE + 2 * BLOCK_HALF[top_name][2] + below_tcp, TRAVEL_Z)
        yield Keypose([tcp[0], tcp[1], carry_z], q, False)
    else:
        others = [n for n in on_table if n != base]
        top_name = min(others, key=lambda n: np.linalg.norm(np.asarray(snap.blocks[n].position)[:2] - base_pos[:2]))
        grasp, yaw = _block_grasp(env, top_name)
        q = down_quat(yaw)
        yield Keypose(grasp + [0.0, 0.0, HOVER], q, True)
        yield Keypose(grasp, q, False)
        below_tcp = grasp[2] - env.pose_of(env.blocks[top_name])[0][2]  # block centre below the TCP
        carry_z = base_top + STACK_CLEARANCE + 2 * BLOCK_HALF[top_name][2] + below_tcp
        yield Keypose([grasp[0], grasp[1], carry_z], q, False)
    # Place by where the block actually sits in the hand.
    offset = env.pose_of(env.blocks[top_name])[0] - env.tcp_position()
    level = np.array([base_pos[0], base_pos[1], base_top + BLOCK_HALF[top_name][2] + RELEASE_GAP])
    release = level - offset
    yield Keypose([release[0], release[1], carry_z], q, False)
    yield Keypose(release, q, True)
    yield Keypose(release + [0.0, 0.0, HOVER], q, True)


@dataclass(frozen=True)
class PlayStyle:
    """How a play-like demo performs one subtask, so that demos of one subtask differ (multimodal data).

    speed: fraction of the Panda's joint velocity and acceleration limits the moves use;
    approach: offset (m) of the expert's first keypose, always a free-space approach above the
    knob, cap or block (a held block's carry keypose, or the move away from the last subtask).
    """

    speed: float
    approach: tuple[float, float, float]


def draw_style(rng: np.random.Generator) -> PlayStyle:
    """A random style: speed 0.4-0.9 of the limits, approach up to 2 cm aside and 0-4 cm higher."""
    xy = np.clip(rng.normal(0.0, 0.01, size=2), -0.02, 0.02)
    return PlayStyle(float(rng.uniform(0.4, 0.9)), (float(xy[0]), float(xy[1]), float(rng.uniform(0.0, 0.04))))


def styled(keyposes: Iterator[Keypose], style: PlayStyle) -> Iterator[Keypose]:
    """The expert's keyposes with the first one moved by the style's approach offset."""
    for i, kp in enumerate(keyposes):
        yield Keypose(kp.position + np.asarray(style.approach), kp.quat, kp.gripper_open) if i == 0 else kp


def _put_held_block(env: PlayTableEnv, target_xy: np.ndarray, bottom_z: float, yaw: float) -> Iterator[Keypose]:
    """Carry the held block at `TRAVEL_Z` to above `target_xy`, lower it until its bottom is at `bottom_z`,
    let go and rise back to `TRAVEL_Z`."""
    name = env.snapshot().held()[0]
    tcp = env.tcp_position()
    below_tcp = tcp[2] - env.pose_of(env.blocks[name])[0][2]
    q = down_quat(yaw)
    release = np.array([target_xy[0], target_xy[1], bottom_z + BLOCK_HALF[name][2] + below_tcp])
    yield Keypose([tcp[0], tcp[1], TRAVEL_Z], down_quat(_hand_yaw(env)), False)
    yield Keypose([release[0], release[1], TRAVEL_Z], q, False)
    yield Keypose(release, q, False)
    yield Keypose(release, q, True)
    yield Keypose([release[0], release[1], TRAVEL_Z], q, True)


def _across_y_yaw(env: PlayTableEnv) -> float:
    """A hand yaw with the fingers closing along y (the long side of the hand along y), nearest the hand's now."""
    return float(nearest_symmetric_yaw(0.0, np.pi, _hand_yaw(env)))


def drawer_drop_point(env: PlayTableEnv) -> np.ndarray:
    """Where a block goes into the open drawer: the middle of the tray's part out from under the desk (world xy)."""
    front, _ = env.pose_of(env.tray_link)
    lo, _ = drawer_tray_interior()
    x0 = front[0] + lo[0] + FIXTURE_MARGIN
    x1 = DESK_X[0] - FIXTURE_MARGIN  # the desk edge, which the tray slides out from under
    return np.array([(x0 + x1) / 2, front[1]])


def shelf_drop_point(env: PlayTableEnv) -> np.ndarray:
    """Where a block goes into the shelf: the middle of the half the sliding door leaves open (world xy).

    At most `SHELF_HALF_OFFSET` from the shelf's middle, so that a top-down hand with its long side
    along y (about 0.2 m) stays inside the side walls when it takes the block out again.
    """
    origin, _ = env.pose_of(env.slider)
    lo, hi = slider_interior()
    side = -1.0 if env.slider_q >= SLIDER_TRAVEL / 2 else 1.0  # the door at the right leaves the left half open
    return np.array([origin[0] + (lo[0] + hi[0]) / 2, origin[1] + side * SHELF_HALF_OFFSET])


def _drop_height(env: PlayTableEnv, floor: float, walls: float) -> float:
    """Lowest release height (of the held block's bottom) over a floor at `floor` inside walls `walls` high:
    `DROP_CLEARANCE` above the floor, but with the hand's underside 1 cm above the walls."""
    name = env.snapshot().held()[0]
    tcp_above_bottom = BLOCK_HALF[name][2] + env.tcp_position()[2] - env.pose_of(env.blocks[name])[0][2]
    return max(floor + DROP_CLEARANCE, walls + 0.01 - PALM_ABOVE_TCP - tcp_above_bottom)


def place_in_drawer(env: PlayTableEnv) -> Iterator[Keypose]:
    """Carry the held block over the open drawer and let it down into the tray, fingers closing along y."""
    bottom = _drop_height(env, floor=TRAY_FLOOR_TOP, walls=TRAY_WALL_TOP)
    yield from _put_held_block(env, drawer_drop_point(env), bottom, _across_y_yaw(env))


def place_in_slider(env: PlayTableEnv) -> Iterator[Keypose]:
    """Carry the held block over the open half of the shelf and let it down, the hand above the walls."""
    bottom = _drop_height(env, floor=0.0, walls=SLIDER_HEIGHT)
    yield from _put_held_block(env, shelf_drop_point(env), bottom, _across_y_yaw(env))


def _drawer_grasp(env: PlayTableEnv, grasp: np.ndarray, block_yaw: float) -> tuple[np.ndarray, float]:
    """(TCP grasp position, yaw) for a block in the drawer, whose tray lies below the desk top, so the palm reaches
    below it: the fingers close along y (across the tray) unless the block's faces are within
    `DRAWER_GRASP_MAX_TURN` of that (the closing jaws square a block turned further); the hand keeps
    `DESK_EDGE_CLEARANCE` out from the desk edge and the open fingers inside the tray's side walls, so a block
    nearer the edge or a wall is gripped off-centre."""
    yaw = float(nearest_symmetric_yaw(block_yaw, np.pi / 2, 0.0))
    if abs(yaw) > DRAWER_GRASP_MAX_TURN:
        yaw = 0.0
    reach_x = HAND_HALF_LONG_REAL * abs(np.sin(yaw)) + HAND_HALF_THICK * abs(np.cos(yaw))
    grasp = grasp.copy()
    grasp[0] = min(grasp[0], DESK_X[0] - DESK_EDGE_CLEARANCE - reach_x)
    centre_y = env.pose_of(env.tray_link)[0][1]
    room = drawer_tray_interior()[1][1] - OPEN_FINGER_REACH
    grasp[1] = float(np.clip(grasp[1], centre_y - room, centre_y + room))
    return grasp, yaw


def lift_block_from_fixture(name: str) -> Expert:
    """Expert for lift_<name>_block_slider / _drawer: a top-down grasp with the fingers closing about y
    (the hand's long side along the shelf or tray), then raise the block by 0.10 m.

    Over the drawer the hand first stops at `DRAWER_HOVER_Z`, above the blocks on the desk, and
    grips as `_drawer_grasp` says; over the shelf it stops above the shelf's walls, and grips a block
    near a side wall off-centre, so that the hand stays inside the walls."""

    def expert(env: PlayTableEnv) -> Iterator[Keypose]:
        pos, quat = env.pose_of(env.blocks[name])
        grasp = np.array([pos[0], pos[1], pos[2] + BLOCK_HALF[name][2] - GRASP_DEPTH])
        if grasp[2] < 0.0:  # in the drawer, below the desk top
            grasp, yaw = _drawer_grasp(env, grasp, yaw_of(quat))
            hover = DRAWER_HOVER_Z - grasp[2]
        else:  # in the shelf: the hand's long side (along y) stays inside its side walls, gripping off-centre
            yaw = nearest_symmetric_yaw(yaw_of(quat), np.pi / 2, 0.0)
            hover = max(HOVER, SLIDER_HEIGHT + 0.02 - grasp[2])
            middle = env.pose_of(env.slider)[0][1]
            room = slider_interior()[1][1] - HAND_HALF_LONG_REAL - 0.005
            # ... but never so far off-centre that an open finger would come down on the block
            most = max(0.0, OPEN_FINGER_GAP - block_extent(BLOCK_HALF[name], quat)[1] - 0.005)
            grasp[1] = float(np.clip(np.clip(grasp[1], middle - room, middle + room), pos[1] - most, pos[1] + most))
        q = down_quat(yaw)
        yield Keypose(grasp + [0.0, 0.0, hover], q, True)
        yield Keypose(grasp, q, False)
        yield Keypose(grasp + [0.0, 0.0, LIFT], q, False)

    return expert


def push_into_drawer(env: PlayTableEnv) -> Iterator[Keypose]:
    """Push the block that lies in the drawer's lane (the one nearest the edge) towards the robot over the desk
    edge, so that it drops into the open tray: closed fingers down behind it, the hand's long side across the
    push, a first stroke to `LANE_STAGING` from the edge, then, aimed again at where the block went (a long push
    turns it aside), a second one until the fingers pass the edge; then rise."""
    lane = env.snapshot().drawer_lane()
    if not lane:
        raise RuntimeError("push_into_drawer: no block lies in the drawer's lane")
    name = lane[0]
    q = down_quat(0.0)
    up = np.array([0.0, 0.0, HOVER])
    for final in (False, True):
        pos, quat = env.pose_of(env.blocks[name])
        ext = block_extent(BLOCK_HALF[name], quat)
        start = np.array([pos[0] + ext[0] + PUSH_GAP, pos[1], PUSH_TCP_Z])
        if not final and pos[0] - DESK_X[0] <= LANE_STAGING + 0.03:
            continue  # near the edge already: one stroke
        end_x = DESK_X[0] - PUSH_PAST_EDGE if final else DESK_X[0] + LANE_STAGING + ext[0] + FINGER_HALF
        end = np.array([end_x, pos[1], PUSH_TCP_Z])
        yield Keypose(start + (up if not final else up / 2), q, False)
        yield Keypose(start, q, False)
        yield Keypose(end, q, False)
        yield Keypose(end + (up if final else up / 2), q, False)


def _free_desk_spot(env: PlayTableEnv, moving: str) -> np.ndarray:
    """A desk point (xy) in the blocks' start region, clear of the fixtures, farthest from the other blocks."""
    low, high = BLOCK_REGION
    rects = env.footprints()
    others = [env.pose_of(env.blocks[n])[0][:2] for n in BLOCK_NAMES if n != moving]
    best, best_d = None, -1.0
    for x in np.linspace(low[0], high[0], 9):
        for y in np.linspace(low[1], high[1], 15):
            p = np.array([x, y])
            m = FREE_SPOT_MARGIN
            if any(x0 - m < x < x1 + m and y0 - m < y < y1 + m for x0, x1, y0, y1 in rects):
                continue
            d = min(float(np.linalg.norm(p - o)) for o in others)
            if d > best_d:
                best, best_d = p, d
    if best is None:
        raise RuntimeError("no free spot on the desk to put a block down")
    return best


def unstack_block(env: PlayTableEnv) -> Iterator[Keypose]:
    """Take the top block off the stack and set it down on a free spot of the desk."""
    top = env.snapshot().stacked()[0]
    grasp, yaw = _block_grasp(env, top)
    q = down_quat(yaw)
    yield Keypose(grasp + [0.0, 0.0, HOVER], q, True)
    yield Keypose(grasp, q, False)
    yield from _put_held_block(env, _free_desk_spot(env, top), RELEASE_GAP, yaw)


#: the subtasks that have a scripted expert, each mapped to its keypose generator
EXPERTS: dict[str, Expert] = {
    "open_drawer": open_drawer,
    "close_drawer": close_drawer,
    "move_slider_left": move_slider(1.0),
    "move_slider_right": move_slider(-1.0),
    "turn_on_led": press_button,
    "turn_off_led": press_button,
    "turn_on_lightbulb": flip_switch(True),
    "turn_off_lightbulb": flip_switch(False),
    "stack_block": stack_block,
    "unstack_block": unstack_block,
    "place_in_drawer": place_in_drawer,
    "place_in_slider": place_in_slider,
    "push_into_drawer": push_into_drawer,
}
for _c in BLOCK_NAMES:
    EXPERTS[f"lift_{_c}_block_table"] = lift_block(_c)
    EXPERTS[f"lift_{_c}_block_slider"] = lift_block_from_fixture(_c)
    EXPERTS[f"lift_{_c}_block_drawer"] = lift_block_from_fixture(_c)
    EXPERTS[f"push_{_c}_block_left"] = push_block(_c, 1.0)
    EXPERTS[f"push_{_c}_block_right"] = push_block(_c, -1.0)
    EXPERTS[f"rotate_{_c}_block_left"] = rotate_block(_c, 1.0)
    EXPERTS[f"rotate_{_c}_block_right"] = rotate_block(_c, -1.0)


@dataclass(frozen=True)
class SetUp:
    """How `set_up_subtask` went: the set-up chain it ran ([] when the reset's start was valid), or
    why there is no valid start (`failure`, with `chain` the planned chain or None)."""

    chain: list[str] | None
    failure: str | None = None


def set_up_subtask(env, executor, name: str, seed: int) -> SetUp:
    """Reset `env` with `seed` for subtask `name` and bring the desk to a state it can start from.

    A reset pins the subtask (`options={"subtask": name}`); a subtask whose start a reset cannot
    produce (a held block, a block in the drawer or the shelf, a stack) is set up by the experts of
    the shortest chain of subtasks that leads to it (`PlayTableEnv.path_to`). `name` is then the
    current subtask.
    """
    from maniskill_dda.data.expert import run_expert

    env.reset(seed=seed, options={"subtask": name})
    base = env.unwrapped
    if base.subtask_valid():
        return SetUp([])
    path = base.path_to(name)
    if path is None:
        return SetUp(None, "the reset gave no valid start and no chain of subtasks leads to one")
    for i, step in enumerate(path):
        base.set_subtask(step)
        run = run_expert(env, executor, mid_episode=i > 0)
        if not run.success:
            return SetUp(path, f"set-up step {step} failed: {run.failure or 'the oracle says not done'}")
    base.set_subtask(name)
    return SetUp(path)


def prepare_subtask(env, executor, name: str, seed: int) -> list[str] | None:
    """`set_up_subtask`'s chain, or None when there is no valid start."""
    setup = set_up_subtask(env, executor, name, seed)
    return setup.chain if setup.failure is None else None
