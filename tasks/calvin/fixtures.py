"""Procedural articulations of the CALVIN-mirror desk: the slider cabinet, the drawer unit, the button, the switch.

Every fixture has a fixed base and one prismatic joint; nothing is loaded from disk. Frames:

- slider cabinet: origin on the desk at the middle of the front edge, +x into the shelf; the
  door slides along +y (q = 0: the door covers the right half of the opening);
- drawer unit: origin at the middle of its front face on the desk's top plane, at the desk's
  robot-side edge, +x into the unit (which hangs under the desk); the drawer opens along -x
  (towards the robot) for positive q;
- button: origin at the bottom of its housing; the cap moves down (q < 0 when pressed);
- switch: origin at the bottom of its base plate; the knob slides along +y (q > 0 towards on).
"""

from __future__ import annotations

import numpy as np
import sapien
from maniskill_dda.tasks.calvin.constants import (
    BUTTON_CAP_HALF_LENGTH,
    BUTTON_CAP_RADIUS,
    BUTTON_CAP_REST_Z,
    BUTTON_HOUSING_HALF,
    BUTTON_TRAVEL,
    DESK_THICKNESS,
    DOOR_HEIGHT,
    DOOR_KNOB_Z,
    DOOR_THICKNESS,
    DOOR_WIDTH,
    DRAWER_DEPTH,
    DRAWER_HEIGHT,
    DRAWER_KNOB_HALF,
    DRAWER_KNOB_Z,
    DRAWER_TRAVEL,
    DRAWER_WALL,
    DRAWER_WIDTH,
    KNOB_HALF,
    SLIDER_DEPTH,
    SLIDER_HEIGHT,
    SLIDER_TRAVEL,
    SLIDER_WALL,
    SLIDER_WIDTH,
    SWITCH_BASE_HALF,
    SWITCH_KNOB_HALF,
    SWITCH_TRAVEL,
    TRAY_FLOOR,
    TRAY_FLOOR_TOP,
    TRAY_WALL_TOP,
)
from maniskill_dda.tasks.common.builders import add_box, build_push_button

from maniskill_dda.geometry import quat_to_matrix

WOOD = (0.62, 0.46, 0.3, 1.0)
DOOR_COLOR = (0.8, 0.72, 0.55, 1.0)
KNOB_COLOR = (0.2, 0.2, 0.22, 1.0)
HOUSING_COLOR = (0.25, 0.25, 0.27, 1.0)
CAP_COLOR = (0.85, 0.85, 0.8, 1.0)
# Joint frames: SAPIEN's prismatic axis is the joint frame's x axis.
AXIS_MINUS_X = np.array([0.0, 0.0, 0.0, 1.0])  # x -> -x (half a turn about z)
AXIS_Y = np.array([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)])  # x -> +y


def block_extent(half, quat: np.ndarray) -> np.ndarray:
    """Half extents (x, y, z) of the world-aligned box around a turned box of half sizes `half`."""
    return np.abs(quat_to_matrix(np.asarray(quat, float))) @ np.asarray(half, float)


def slider_door_centre_y(q: float) -> float:
    """y of the door's centre in the cabinet frame for joint position `q`."""
    inner = SLIDER_WIDTH / 2 - SLIDER_WALL
    return -inner + DOOR_WIDTH / 2 + q


def slider_interior() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners of the shelf's interior in the cabinet frame, floor (the desk) to the wall tops."""
    inner = SLIDER_WIDTH / 2 - SLIDER_WALL
    return (np.array([DOOR_THICKNESS + 0.004, -inner, 0.0]),
            np.array([SLIDER_DEPTH - SLIDER_WALL, inner, SLIDER_HEIGHT]))


def build_slider_cabinet(scene, name: str = "slider"):
    """A roofless shelf (back and side walls on the desk) with a sliding door along its front."""
    ab = scene.create_articulation_builder()
    ab.initial_pose = sapien.Pose()
    body = ab.create_link_builder()
    body.set_name(f"{name}_body")
    d, w, h, t = SLIDER_DEPTH, SLIDER_WIDTH, SLIDER_HEIGHT, SLIDER_WALL
    add_box(body, [t / 2, w / 2, h / 2], WOOD, sapien.Pose(p=[d - t / 2, 0, h / 2]))
    for s in (-1, 1):
        add_box(body, [d / 2, t / 2, h / 2], WOOD, sapien.Pose(p=[d / 2, s * (w / 2 - t / 2), h / 2]))
    # A low rail the door runs on (visual only: the door floats on its joint).
    body.add_box_visual(pose=sapien.Pose(p=[DOOR_THICKNESS / 2, 0, 0.003]),
                        half_size=[DOOR_THICKNESS / 2 + 0.003, w / 2 - t, 0.003],
                        material=sapien.render.RenderMaterial(base_color=list(KNOB_COLOR)))
    door = ab.create_link_builder(body)
    door.set_name(f"{name}_door")
    # Door frame: the door's centre on the desk plane; it rises from z = 0.008.
    add_box(door, [DOOR_THICKNESS / 2, DOOR_WIDTH / 2, DOOR_HEIGHT / 2], DOOR_COLOR,
            sapien.Pose(p=[0, 0, 0.008 + DOOR_HEIGHT / 2]))
    add_box(door, list(KNOB_HALF), KNOB_COLOR,
            sapien.Pose(p=[-DOOR_THICKNESS / 2 - KNOB_HALF[0], 0, DOOR_KNOB_Z]))
    door.set_joint_name(f"{name}_joint")
    door.set_joint_properties(
        "prismatic",
        limits=[[0.0, SLIDER_TRAVEL]],
        pose_in_parent=sapien.Pose(p=[DOOR_THICKNESS / 2, slider_door_centre_y(0.0), 0.0], q=AXIS_Y),
        pose_in_child=sapien.Pose(q=AXIS_Y),
        friction=0.0,
        damping=10.0,
    )
    return ab.build(name=name, fix_root_link=True)


def drawer_tray_interior() -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners of the drawer tray's inside in the drawer link frame.

    The frame's origin is the middle of the drawer front on the desk's top plane (z = 0); the tray
    extends to +x and lies below the desk's underside. The box reaches 2 cm above the walls, so that
    a block let go just above them already counts as in the drawer.
    """
    inner_w = DRAWER_WIDTH - 2 * DRAWER_WALL - 0.006
    depth = DRAWER_DEPTH - DRAWER_WALL - 0.004
    return (np.array([0.012, -inner_w / 2 + 0.008, TRAY_FLOOR_TOP - 0.005]),
            np.array([depth - 0.008, inner_w / 2 - 0.008, TRAY_WALL_TOP + 0.02]))


def build_drawer_unit(scene, name: str = "drawer"):
    """A drawer hanging under the desktop at its edge: a housing (sides, back, bottom) below the desk's
    underside and a tray that slides out towards the robot, with a knob standing off its front.

    The housing's top is the desk itself; the tray's walls stop just under the desk's underside, so
    the closed tray slides in under the desk and a block in it rides along.
    """
    ab = scene.create_articulation_builder()
    ab.initial_pose = sapien.Pose()
    body = ab.create_link_builder()
    body.set_name(f"{name}_body")
    d, w, h, t = DRAWER_DEPTH, DRAWER_WIDTH, DRAWER_HEIGHT, DRAWER_WALL
    top = -DESK_THICKNESS  # the desk's underside
    bottom = top - h
    for s in (-1, 1):
        add_box(body, [d / 2, t / 2, h / 2], WOOD, sapien.Pose(p=[d / 2, s * (w / 2 - t / 2), top - h / 2]))
    add_box(body, [t / 2, w / 2, h / 2], WOOD, sapien.Pose(p=[d - t / 2, 0, top - h / 2]))  # back
    add_box(body, [d / 2, w / 2, t / 2], WOOD, sapien.Pose(p=[d / 2, 0, bottom + t / 2]))  # bottom
    link = ab.create_link_builder(body)
    link.set_name(f"{name}_tray")
    inner_w = w - 2 * t - 0.006
    depth = d - t - 0.004
    floor_z = TRAY_FLOOR_TOP - TRAY_FLOOR
    wall_h = TRAY_WALL_TOP - floor_z
    panel_top = top - 0.004
    panel_bottom = bottom + t + 0.002
    # Drawer frame: the middle of its front panel, on the desk's top plane; the tray extends to +x.
    add_box(link, [0.006, inner_w / 2, (panel_top - panel_bottom) / 2], DOOR_COLOR,
            sapien.Pose(p=[0.006, 0, (panel_top + panel_bottom) / 2]))
    add_box(link, [depth / 2, inner_w / 2, TRAY_FLOOR], DOOR_COLOR, sapien.Pose(p=[depth / 2, 0, floor_z]))
    for s in (-1, 1):
        add_box(link, [depth / 2, 0.004, wall_h / 2], DOOR_COLOR,
                sapien.Pose(p=[depth / 2, s * (inner_w / 2 - 0.004), floor_z + wall_h / 2]))
    add_box(link, [0.004, inner_w / 2, wall_h / 2], DOOR_COLOR,
            sapien.Pose(p=[depth - 0.004, 0, floor_z + wall_h / 2]))
    add_box(link, list(DRAWER_KNOB_HALF), KNOB_COLOR, sapien.Pose(p=[-DRAWER_KNOB_HALF[0], 0, DRAWER_KNOB_Z]))
    link.set_joint_name(f"{name}_joint")
    link.set_joint_properties(
        "prismatic",
        limits=[[0.0, DRAWER_TRAVEL]],
        pose_in_parent=sapien.Pose(p=[0.0, 0, 0.0], q=AXIS_MINUS_X),
        pose_in_child=sapien.Pose(q=AXIS_MINUS_X),
        friction=0.0,
        damping=10.0,
    )
    return ab.build(name=name, fix_root_link=True)


def build_button(scene, name: str = "button"):
    """The play table's push button: a box housing and a round cap on a sprung vertical prismatic joint."""
    return build_push_button(scene, name, BUTTON_HOUSING_HALF, HOUSING_COLOR, BUTTON_CAP_RADIUS,
                             BUTTON_CAP_HALF_LENGTH, CAP_COLOR, BUTTON_CAP_REST_Z, BUTTON_TRAVEL)


def build_switch(scene, name: str = "switch"):
    """A slide switch: a thin base plate with a slot and a knob that slides along y."""
    ab = scene.create_articulation_builder()
    ab.initial_pose = sapien.Pose()
    base = ab.create_link_builder()
    base.set_name(f"{name}_base")
    add_box(base, list(SWITCH_BASE_HALF), HOUSING_COLOR, sapien.Pose(p=[0, 0, SWITCH_BASE_HALF[2]]))
    knob = ab.create_link_builder(base)
    knob.set_name(f"{name}_knob")
    add_box(knob, list(SWITCH_KNOB_HALF), CAP_COLOR, sapien.Pose(p=[0, 0, SWITCH_KNOB_HALF[2]]))
    knob.set_joint_name(f"{name}_joint")
    knob.set_joint_properties(
        "prismatic",
        limits=[[0.0, SWITCH_TRAVEL]],
        pose_in_parent=sapien.Pose(p=[0, -SWITCH_TRAVEL / 2, 2 * SWITCH_BASE_HALF[2] + 0.001], q=AXIS_Y),
        pose_in_child=sapien.Pose(q=AXIS_Y),
        friction=0.0,
        damping=20.0,
    )
    return ab.build(name=name, fix_root_link=True)


def build_light(scene, name: str, radius: float, color, post_height: float = 0.0):
    """A visual-only light (a sphere, on a thin post if `post_height` > 0) whose colour shows its state."""
    b = scene.create_actor_builder()
    mat = sapien.render.RenderMaterial(base_color=list(color), roughness=0.3)
    b.add_sphere_visual(pose=sapien.Pose(p=[0, 0, post_height + radius * 0.8]), radius=radius, material=mat)
    if post_height > 0:
        b.add_box_visual(pose=sapien.Pose(p=[0, 0, post_height / 2]), half_size=[0.005, 0.005, post_height / 2],
                         material=sapien.render.RenderMaterial(base_color=list(KNOB_COLOR)))
    b.initial_pose = sapien.Pose()
    return b.build_kinematic(name=name)
