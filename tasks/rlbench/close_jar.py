"""RLB-CloseJar-v1: put the lid on the jar of the named colour."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import (
    add_box,
    add_vertical_cylinder,
    set_color,
    yaw_quat,
)
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import REST_DOWN
from maniskill_dda.tasks.common.poses import MAX_REACH
from maniskill_dda.tasks.common.poses import sample_reachable_xy as reachable_xy
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_to_matrix

JAR_RADIUS = 0.035
JAR_HEIGHT = 0.09
LID_RADIUS = 0.046
LID_HALF_THICKNESS = 0.005
SKIRT_HALF_HEIGHT = 0.008  # the rim hanging below the lid disc, which centres the lid on the jar
SKIRT_INNER_RADIUS = 0.0405
SKIRT_SEGMENTS = 12
KNOB_RADIUS = 0.013
KNOB_HALF_HEIGHT = 0.015
# Lid origin (disc centre) height above whatever the skirt stands on.
LID_ORIGIN_HEIGHT = 2 * SKIRT_HALF_HEIGHT + LID_HALF_THICKNESS
LID_COLOR = (0.85, 0.78, 0.62)

XY_LOW, XY_HIGH = (-0.15, -0.25), (0.14, 0.25)
MIN_SEPARATION = 0.15

SEAT_XY_TOL = 0.018
SEAT_Z_TOL = 0.01
SEAT_TILT_TOL = np.deg2rad(15.0)

GRASP_BELOW_KNOB_TOP = 0.012  # TCP depth below the knob top at the grasp
CARRY_Z = 0.21  # TCP height while carrying the lid between the objects
RELEASE_GAP = 0.004  # lid disc bottom above the jar top when the gripper opens
DOWN = REST_DOWN


def sample_reachable_xy(rng: np.random.RandomState, n: int, max_tries: int = 1000) -> np.ndarray:
    """`n` separated table positions for the jars that a top-down gripper can reach at carrying height."""
    return reachable_xy(rng, n, XY_LOW, XY_HIGH, MIN_SEPARATION, MAX_REACH, max_tries)


def build_jar(scene, name: str):
    """A closed upright cylinder (kinematic) whose base stands on the table."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, JAR_RADIUS, JAR_HEIGHT / 2, rgba(0), pose=sapien.Pose(p=[0, 0, JAR_HEIGHT / 2]))
    b.initial_pose = sapien.Pose(p=[0.0, 0.0, 0.0])
    return b.build_kinematic(name=name)


def build_lid(scene, name: str = "lid"):
    """A light dynamic lid: a disc with a skirt ring below it and a cylindrical knob on top.

    The actor origin is the disc centre.
    """
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, LID_RADIUS, LID_HALF_THICKNESS, LID_COLOR, density=400)
    add_vertical_cylinder(b, KNOB_RADIUS, KNOB_HALF_HEIGHT, LID_COLOR,
                          pose=sapien.Pose(p=[0, 0, LID_HALF_THICKNESS + KNOB_HALF_HEIGHT]), density=400)
    wall = (LID_RADIUS - SKIRT_INNER_RADIUS) / 2
    r = SKIRT_INNER_RADIUS + wall
    half_len = np.tan(np.pi / SKIRT_SEGMENTS) * SKIRT_INNER_RADIUS
    z = -LID_HALF_THICKNESS - SKIRT_HALF_HEIGHT
    for k in range(SKIRT_SEGMENTS):
        a = 2 * np.pi * k / SKIRT_SEGMENTS
        add_box(b, [wall, half_len, SKIRT_HALF_HEIGHT], LID_COLOR,
                pose=sapien.Pose(p=[r * np.cos(a), r * np.sin(a), z], q=yaw_quat(a)), density=400)
    b.initial_pose = sapien.Pose(p=[0.0, 0.3, LID_ORIGIN_HEIGHT])
    return b.build(name=name)


def lid_seated_on(lid_pos: np.ndarray, lid_quat: np.ndarray, jar_pos: np.ndarray) -> bool:
    """Whether a lid at this pose rests on top of the jar standing at `jar_pos` (its base centre)."""
    xy_err = np.linalg.norm(lid_pos[:2] - jar_pos[:2])
    z_err = abs(lid_pos[2] - (jar_pos[2] + JAR_HEIGHT + LID_HALF_THICKNESS))
    tilt = np.arccos(np.clip(quat_to_matrix(lid_quat)[2, 2], -1.0, 1.0))
    return bool(xy_err <= SEAT_XY_TOL and z_err <= SEAT_Z_TOL and tilt <= SEAT_TILT_TOL)


@register_task("RLB-CloseJar-v1")
class CloseJarEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Two jars of different colours stand on the table and a lid lies beside them. The robot must
    pick up the lid and put it on the jar of the named colour.

    **Randomizations:**
    - the variation (target jar colour, one of the 20 palette colours) and the instruction paraphrase,
      from the episode seed
    - the colour of the other jar, a different palette colour
    - which of the two jars is the target
    - the xy positions of both jars and of the lid, x in [-0.15, 0.14] m and y in [-0.25, 0.25] m,
      at most 0.76 m from the robot base, pairwise at least 0.15 m apart, and the lid's yaw

    **Success Conditions:**
    - the lid's centre is within 1.8 cm (xy) of the target jar's axis and within 1 cm of the height of
      a lid resting on the jar top, the lid is tilted by less than 15 degrees, and the robot is not
      grasping the lid
    """

    num_variations = len(PALETTE)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [
            f"close the {c} jar",
            f"screw on the {c} jar lid",
            f"put the lid on the {c} jar",
            f"grasp the lid and put it on the {c} jar",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return COLOR_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.jars = [build_jar(self.scene, "jar_0"), build_jar(self.scene, "jar_1")]
        self.lid = build_lid(self.scene)
        self.target_index = 0
        self.distractor_color = 1

    @property
    def target_jar(self):
        """The jar of the instructed colour."""
        return self.jars[self.target_index]

    @property
    def other_jar(self):
        """The jar of the distractor colour."""
        return self.jars[1 - self.target_index]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        self.target_index = int(rng.randint(2))
        others = [i for i in range(len(PALETTE)) if i != self.variation]
        self.distractor_color = int(others[rng.randint(len(others))])
        set_color(self.target_jar, rgba(self.variation))
        set_color(self.other_jar, rgba(self.distractor_color))
        xy = sample_reachable_xy(rng, 3)
        for jar, p in zip(self.jars, xy[:2], strict=True):
            jar.set_pose(sapien.Pose(p=[p[0], p[1], 0.0]))
        yaw = rng.uniform(-np.pi, np.pi)
        self.lid.set_pose(sapien.Pose(p=[xy[2, 0], xy[2, 1], LID_ORIGIN_HEIGHT], q=yaw_quat(yaw)))
        self.lid.set_linear_velocity(torch.zeros(1, 3))
        self.lid.set_angular_velocity(torch.zeros(1, 3))

    def _lid_on(self, jar) -> bool:
        lid_pos, lid_quat = self.pose_of(self.lid)
        return lid_seated_on(lid_pos, lid_quat, self.pose_of(jar)[0])

    def _success(self) -> bool:
        return self._lid_on(self.target_jar) and not bool(self.agent.is_grasping(self.lid)[0])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The two jars by colour (their top centres), the named one the referent; the lid (its knob), which is
        grasped and carried to it."""
        colors = {self.target_index: self.variation, 1 - self.target_index: self.distractor_color}
        jars = {f"{COLOR_NAMES[colors[i]]} jar": world_points(jar, [(0, 0, JAR_HEIGHT)])
                for i, jar in enumerate(self.jars)}
        objects = choices(jars, f"{COLOR_NAMES[self.variation]} jar")
        knob = world_points(self.lid, [(0, 0, LID_HALF_THICKNESS + KNOB_HALF_HEIGHT)])
        objects["lid"] = NamedObject(knob, grasp=self.lid)
        return objects

    def expert_keyposes(self) -> Iterator[Keypose]:
        lid_pos, _ = self.pose_of(self.lid)
        knob_top = lid_pos[2] + LID_HALF_THICKNESS + 2 * KNOB_HALF_HEIGHT
        grasp = np.array([lid_pos[0], lid_pos[1], knob_top - GRASP_BELOW_KNOB_TOP])
        # pre-grasp above the knob
        yield from straight_hops(self.tcp_position(), grasp + [0, 0, 0.08], DOWN, gripper_open=True)
        yield Keypose(grasp, DOWN, True)
        yield Keypose(grasp, DOWN, False)  # close on the knob
        yield Keypose([grasp[0], grasp[1], CARRY_Z], DOWN, False)  # lift
        # Place by where the lid actually sits in the hand, not where it was grasped.
        offset = self.pose_of(self.lid)[0] - self.tcp_position()
        jar_pos, _ = self.pose_of(self.target_jar)
        seat = np.array([jar_pos[0], jar_pos[1], jar_pos[2] + JAR_HEIGHT + LID_HALF_THICKNESS + RELEASE_GAP])
        release = seat - offset
        above = np.array([release[0], release[1], CARRY_Z])
        yield from straight_hops(self.tcp_position(), above, DOWN, gripper_open=False)  # above the target jar
        yield Keypose(release, DOWN, False)  # lower onto the jar
        yield Keypose(release, DOWN, True)  # let go
        yield Keypose(release + [0, 0, 0.08], DOWN, True)  # retreat


def wrong_outcome(env) -> None:
    """Seat the lid on the other (distractor-coloured) jar of a reset env."""
    base = env.unwrapped
    jar_pos, _ = base.pose_of(base.other_jar)
    base.lid.set_pose(sapien.Pose(p=[jar_pos[0], jar_pos[1], JAR_HEIGHT + LID_HALF_THICKNESS + 0.001]))
    base.lid.set_linear_velocity(torch.zeros(1, 3))
    base.lid.set_angular_velocity(torch.zeros(1, 3))
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
