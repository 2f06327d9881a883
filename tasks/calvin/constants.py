"""Numbers of the CALVIN-mirror play desk: cameras, fixture geometry, the four environment layouts, thresholds.

World frame (shared with the RLBench mirror): the desk top is the plane z = 0, the robot base
stands at x = -0.615 facing +x. "Left" and "right" are as the robot sees them: left is +y,
right is -y; turning "left" is counter-clockwise seen from above (positive yaw about +z).

Facts about CALVIN that these numbers follow (Mees et al., "CALVIN: A Benchmark for
Language-Conditioned Policy Learning for Long-Horizon Robot Manipulation Tasks"):

- four environments A, B, C and D share one robot and the same kinds of objects but differ in
  the desk's texture and in where the sliding door, the drawer, the button and the switch
  are; the ABC->D protocol trains on A, B and C and tests on D with chains of 5 instructions;
- the scene: a Franka Panda at a desk with a sliding door (the "slider") in front of a shelf,
  a drawer, a push button that toggles a green LED, a switch that turns a light bulb on and
  off, and three blocks (red, blue, pink);
- two cameras: a static one looking at the desk and one on the gripper;
- 34 subtasks whose success is decided by a task oracle that compares the state at the start
  of the subtask with the current one. The oracle's thresholds used here: a drawer moved by
  more than 0.12 m, the slider by more than 0.15 m, a block lifted by more than 0.05 m from
  the desk or the drawer and by more than 0.03 m from the slider's shelf, pushed by more than
  0.1 m sideways, turned by more than 60 degrees about the vertical (tilting by less than 30
  degrees about the horizontal axes).

As in CALVIN, the drawer is under the desktop and opens out of the desk's front, here its
robot-side edge, beside the robot (which is mounted at desk height and reaches into the tray
top-down); the shelf behind the slider has no roof, so that a block in it can be taken from
above.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# ----------------------------------------------------------------------------- cameras
CALVIN_CAMERAS: tuple[str, ...] = ("static", "gripper")
STATIC_SIZE = 128  # default square resolution of the static camera
GRIPPER_SIZE = 84  # default square resolution of the gripper camera (CALVIN's own is 84 px)
# eye and look-at target of the static camera (world frame): behind the desk and to its right, high,
# looking down over the slider cabinet at the whole desk, its robot-side edge and the open drawer
# beside the robot included
STATIC_EYE = (0.22, -0.42, 0.95)
STATIC_TARGET = (-0.27, 0.0, -0.03)

# ----------------------------------------------------------------------------- desk
DESK_X = (-0.42, 0.30)  # extent of the desktop (x) in the world frame
DESK_Y = (-0.55, 0.55)
DESK_THICKNESS = 0.04

# ----------------------------------------------------------------------------- slider cabinet
# Cabinet frame: origin on the desk at the middle of the front edge, +x into the shelf.
SLIDER_DEPTH = 0.13  # front edge to the back face (x)
SLIDER_WIDTH = 0.44  # outer width (y)
SLIDER_HEIGHT = 0.14
SLIDER_WALL = 0.012
DOOR_WIDTH = 0.20  # the door covers a little under half of the opening
DOOR_HEIGHT = 0.12
DOOR_THICKNESS = 0.012
#: the door's travel (m): q = 0 covers the right half of the opening, q = SLIDER_TRAVEL the left half
SLIDER_TRAVEL = 0.20
# A knob on the door's front, standing off towards the robot, grasped from above.
KNOB_HALF = (0.025, 0.012, 0.012)  # half sizes (x out of the face, y, z)
DOOR_KNOB_Z = 0.09

# ----------------------------------------------------------------------------- drawer unit
# The drawer hangs under the desktop at its robot-side edge, as CALVIN's does: it opens out of
# the desk front towards the robot, beside the robot's stand, and a block pushed off the desk
# edge in front of it falls into the open tray (push_into_drawer).
# Drawer-unit frame: origin at the middle of the housing's front face, on the desk's top plane
# (z = 0) at its robot-side edge; +x into the unit, which hangs below the desk's underside.
DRAWER_DEPTH = 0.24
DRAWER_WIDTH = 0.24
DRAWER_HEIGHT = 0.09  # housing height below the desk's underside
DRAWER_WALL = 0.01
#: how far the drawer opens (m); positive q pulls it towards the robot, out from under the desk
DRAWER_TRAVEL = 0.16
DRAWER_KNOB_HALF = (0.03, 0.012, 0.012)  # the drawer's knob stands 6 cm off its front (x, y, z half sizes)
DRAWER_KNOB_Z = -0.062  # knob centre, below the desk top
TRAY_FLOOR = 0.006  # half thickness of the tray floor
TRAY_FLOOR_TOP = -0.10  # the tray floor's upper face, below the desk top
TRAY_WALL_TOP = -0.05  # tray walls: 5 cm above its floor (a hand gripping a flat block in it stays above them)
#: a block in this lane (m either side of the drawer's centre line, on the desk) can be pushed into the open drawer
DRAWER_LANE_HALF = 0.045
#: ... if it starts at most this far (m) from the desk edge in front of the drawer
DRAWER_LANE_DEPTH = 0.26

# ----------------------------------------------------------------------------- button and LED
BUTTON_HOUSING_HALF = (0.03, 0.03, 0.012)
BUTTON_CAP_RADIUS = 0.018
BUTTON_CAP_HALF_LENGTH = 0.01
BUTTON_CAP_REST_Z = 2 * BUTTON_HOUSING_HALF[2] + BUTTON_CAP_HALF_LENGTH - 0.003
BUTTON_TRAVEL = 0.012
BUTTON_PRESS_THRESHOLD = 0.7 * BUTTON_TRAVEL  # a press past this toggles the LED once
BUTTON_RELEASE_THRESHOLD = 0.3 * BUTTON_TRAVEL  # the cap must come back above this before the next toggle
BUTTON_SPRING = (500.0, 5.0)  # stiffness, damping of the cap's return spring
LED_OFFSET = (0.055, 0.0)  # LED position relative to the button (xy, world-aligned)
LED_RADIUS = 0.012
LED_ON_COLOR = (0.1, 1.0, 0.2, 1.0)
LED_OFF_COLOR = (0.08, 0.2, 0.1, 1.0)

# ----------------------------------------------------------------------------- switch and bulb
# The switch stands on the desk, on the other side from the drawer: a knob that slides along y in a slot;
# towards +y (left) turns the bulb on.
SWITCH_BASE_HALF = (0.025, 0.06, 0.006)
SWITCH_KNOB_HALF = (0.012, 0.012, 0.02)
SWITCH_TRAVEL = 0.07
SWITCH_ON_FRACTION = 0.6  # the bulb turns on past this fraction of the travel...
SWITCH_OFF_FRACTION = 0.4  # ... and off below this one (hysteresis)
BULB_RADIUS = 0.022
BULB_POST_HEIGHT = 0.07
BULB_OFFSET = (0.055, 0.0)  # bulb position relative to the switch centre (xy, unit frame)
BULB_ON_COLOR = (1.0, 0.9, 0.3, 1.0)
BULB_OFF_COLOR = (0.35, 0.35, 0.32, 1.0)

# ----------------------------------------------------------------------------- moving between places
#: TCP height (m) for moving between places: above the shelf's walls and the bulb; the rest pose hangs
#: just above the slider cabinet, so experts rise to this height before long moves
TRAVEL_Z = 0.25

# ----------------------------------------------------------------------------- blocks
BLOCK_NAMES: tuple[str, ...] = ("red", "blue", "pink")
#: half sizes (x, y, z) of each block: a cube, a bar, a flat square
BLOCK_HALF: dict[str, tuple[float, float, float]] = {
    "red": (0.0225, 0.0225, 0.0225),
    "blue": (0.03, 0.0175, 0.0175),
    "pink": (0.02, 0.02, 0.016),
}
BLOCK_COLOR: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.08, 0.08, 1.0),
    "blue": (0.1, 0.25, 0.9, 1.0),
    "pink": (1.0, 0.45, 0.7, 1.0),
}
BLOCK_DENSITY = 400.0
BLOCK_REGION = ((-0.30, -0.40), (-0.11, 0.40))  # (low, high) xy where blocks start on the desk
BLOCK_SEPARATION = 0.10

# ----------------------------------------------------------------------------- oracle thresholds
# CALVIN's own task configuration (its rollout task file) uses these: the drawer's 0.12 m, the
# slider's 0.15 m, the push's 0.1 m, the rotation's 60 degrees, and a lift of 0.05 m from the desk
# or the drawer but 0.03 m from the slider's shelf.
DRAWER_MOVE = 0.12  # open_drawer / close_drawer: relative drawer motion (m)
SLIDER_MOVE = 0.15  # move_slider_left / right: relative door motion (m)
LIFT_HEIGHT = 0.05  # lift_*_block_table / _drawer: rise of the block (m)
LIFT_HEIGHT_SLIDER = 0.03  # lift_*_block_slider: rise of the block (m)
PUSH_DISTANCE = 0.10  # push_*: sideways displacement (m)
ROTATE_ANGLE = np.deg2rad(60.0)  # rotate_*: turn about the vertical
MAX_TILT = np.deg2rad(30.0)  # rotate_*: the block may tilt at most this much
SUPPORT_TOL = 0.012  # a block rests on a surface when its lowest point is within this of it
HELD_DISTANCE = 0.035  # a block is held when its centre is this close to the TCP, fingers closed on it


@dataclass(frozen=True)
class VariantLayout:
    """Where the fixtures stand in one environment variant (world frame, metres).

    slider_y: y of the slider cabinet's centre (its front edge is at x = `SLIDER_FRONT_X`);
    drawer_y: y of the drawer's centre (its front is the desk's robot-side edge, `DESK_X[0]`);
    switch_xy: the switch centre on the desk (on the other side from the drawer, whose lane it
    leaves free); button_xy: the button centre.
    desk_color / trim_color: the desktop and its edge strips (CALVIN's variants differ in
    desk texture; here a colour and a stripe pattern).
    """

    slider_y: float
    drawer_y: float
    switch_xy: tuple[float, float]
    button_xy: tuple[float, float]
    desk_color: tuple[float, float, float, float]
    trim_color: tuple[float, float, float, float]
    stripes: int

    @property
    def drawer_xy(self) -> tuple[float, float]:
        """The drawer unit's frame origin (world xy): the middle of its front, at the desk edge."""
        return (DESK_X[0], self.drawer_y)


SLIDER_FRONT_X = -0.03

#: the four environments; D is the held-out one of the ABC->D protocol
VARIANTS: dict[str, VariantLayout] = {
    "A": VariantLayout(slider_y=-0.16, drawer_y=0.30, switch_xy=(-0.30, -0.43),
                       button_xy=(0.02, 0.14), desk_color=(0.72, 0.55, 0.36, 1.0),
                       trim_color=(0.45, 0.32, 0.2, 1.0), stripes=3),
    "B": VariantLayout(slider_y=0.16, drawer_y=-0.30, switch_xy=(-0.28, 0.43),
                       button_xy=(0.02, -0.14), desk_color=(0.35, 0.24, 0.16, 1.0),
                       trim_color=(0.2, 0.13, 0.08, 1.0), stripes=5),
    "C": VariantLayout(slider_y=0.05, drawer_y=-0.37, switch_xy=(-0.10, 0.44),
                       button_xy=(-0.27, 0.27), desk_color=(0.6, 0.63, 0.66, 1.0),
                       trim_color=(0.3, 0.33, 0.38, 1.0), stripes=2),
    "D": VariantLayout(slider_y=-0.05, drawer_y=0.37, switch_xy=(-0.12, -0.45),
                       button_xy=(-0.27, -0.27), desk_color=(0.88, 0.86, 0.8, 1.0),
                       trim_color=(0.55, 0.5, 0.42, 1.0), stripes=4),
}
