"""Open-top cups and mugs built from primitives, and the rim grasp the cup tasks' experts share.

A cup is one dynamic actor whose origin is the centre of its bottom face: a thin base disc and
`segments` wall boxes around it approximating a (possibly tapered) cylinder, so that tapered cups
nest inside each other. A mug adds a handle: a rectangular ring of three boxes on the cup's
local +x side, lying in the local x-z plane (its hole faces along local y).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_box, add_vertical_cylinder, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.poses import down_quat

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import axis_angle_to_quat, quat_multiply

GRASP_DEPTH = 0.015  # TCP below the rim when the fingers close across the cup
ABOVE_RIM = 0.06  # TCP height above the rim before descending around a cup


@dataclass(frozen=True)
class HandleSpec:
    """A mug handle: the hole's radial extent from the wall, its bottom and top heights, bar sizes."""

    reach: float = 0.026  # hole width, outward from the cup's outer wall
    bottom: float = 0.018  # hole bottom above the cup's bottom face
    top: float = 0.064  # hole top above the cup's bottom face
    bar: float = 0.006  # bar thickness
    half_width: float = 0.007  # bars' half extent along local y

    @property
    def middle(self) -> float:
        """Height of the hole's centre above the cup's bottom face."""
        return (self.bottom + self.top) / 2


@dataclass(frozen=True)
class CupSpec:
    """Cup geometry (metres): outer radii at the bottom and the rim, height, wall and base thickness."""

    bottom_radius: float = 0.021
    top_radius: float = 0.031
    height: float = 0.07
    wall: float = 0.004
    base: float = 0.004
    segments: int = 16
    handle: HandleSpec | None = None

    @property
    def slope(self) -> float:
        """Outward growth of the radius per metre of height."""
        return (self.top_radius - self.bottom_radius) / self.height

    def outer_radius(self, z: float) -> float:
        """Outer wall radius at height `z` above the bottom face."""
        return self.bottom_radius + self.slope * z

    @property
    def nest_offset(self) -> float:
        """How far above a cup's bottom an identical cup nested in it rests (tapered cups only)."""
        if self.slope <= 0:
            raise ValueError("only a tapered cup nests")
        tilt = np.arctan(self.slope)
        return float(self.wall / np.cos(tilt) / self.slope)


def build_cup(scene, name: str, spec: CupSpec, color, density: float = 300.0,
              initial_pose: sapien.Pose | None = None):
    """A dynamic open-top cup (a mug if `spec.handle` is set) with its origin at the bottom centre."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, spec.bottom_radius, spec.base / 2, color, pose=sapien.Pose(p=[0, 0, spec.base / 2]),
                          density=density)
    tilt = float(np.arctan(spec.slope))
    # The walls start halfway up the base disc, so only the disc touches what the cup stands on
    # (one contact patch instead of one per wall segment).
    z0 = spec.base / 2
    zm = (z0 + spec.height) / 2
    half_slant = (spec.height - z0) / 2 / np.cos(tilt)
    mid_r = spec.outer_radius(zm) - spec.wall / 2 / np.cos(tilt)
    half_len = np.tan(np.pi / spec.segments) * spec.outer_radius(zm)
    lean = axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), tilt)  # top outward
    for k in range(spec.segments):
        a = 2 * np.pi * k / spec.segments
        q = quat_multiply(yaw_quat(a), lean)
        add_box(b, [spec.wall / 2, half_len, half_slant], color,
                pose=sapien.Pose(p=[mid_r * np.cos(a), mid_r * np.sin(a), zm], q=q), density=density)
    if spec.handle is not None:
        h = spec.handle
        r0 = spec.outer_radius(h.top)
        x_in, x_out = r0 - spec.wall, r0 + h.reach + h.bar
        for z in (h.top + h.bar / 2, h.bottom - h.bar / 2):  # top and bottom bars
            add_box(b, [(x_out - x_in) / 2, h.half_width, h.bar / 2], color,
                    pose=sapien.Pose(p=[(x_out + x_in) / 2, 0, z]), density=density)
        add_box(b, [h.bar / 2, h.half_width, (h.top - h.bottom) / 2 + h.bar], color,
                pose=sapien.Pose(p=[r0 + h.reach + h.bar / 2, 0, h.middle]), density=density)
    b.initial_pose = initial_pose or sapien.Pose(p=[0.3, 0.3, 0.0])
    return b.build(name=name)


def pick_cup(env, cup, spec: CupSpec, hand_yaw: float, lift_z: float, quat_now: np.ndarray) -> Iterator[Keypose]:
    """Keyposes that grasp an upright cup across its rim (fingers closing along `hand_yaw` + 90 deg) and lift it.

    The TCP goes above the cup (from orientation `quat_now`), descends around the rim and closes there,
    then rises straight up until the TCP is at height `lift_z`.
    """
    pos, _ = env.pose_of(cup)
    rim = pos[2] + spec.height
    quat = down_quat(hand_yaw)
    tcp = env.tcp_position()
    yield from straight_hops(tcp, [pos[0], pos[1], max(rim + ABOVE_RIM, tcp[2])], quat_now, quat, gripper_open=True)
    grasp = np.array([pos[0], pos[1], rim - GRASP_DEPTH])
    yield Keypose(grasp, quat, False)  # descend around the rim and close
    yield Keypose([grasp[0], grasp[1], lift_z], quat, False)
