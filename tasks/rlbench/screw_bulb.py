"""RLB-ScrewBulb-v1: take the bulb out of the holder of the named colour and screw it into the lamp (RLBench's
light_bulb_in, "screw in the <colour> light bulb")."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import X_TO_Z, add_box, add_vertical_cylinder, material, set_color, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import down_quat, place_block, sample_reachable_xy
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_to_matrix

# Bulb, in its own frame: origin at the bottom centre of the screw base, axis along z.
SCREW_RADIUS = 0.012
SCREW_HALF_HEIGHT = 0.012
GLOBE_RADIUS = 0.022
GLOBE_Z = 2 * SCREW_HALF_HEIGHT + 0.016  # globe centre above the bulb's bottom
# A short upright cylinder band of the globe's radius at its equator (collision only): the flat finger pads
# hold a band along a line, where on a bare sphere they would touch a point and let the bulb swing.
BAND_HALF_HEIGHT = 0.006
GLASS_COLOR = (0.95, 0.95, 0.85)
SCREW_COLOR = (0.72, 0.72, 0.70)

# Sockets (the holders' and the lamp's): a 12-sided cup whose flat walls leave 2.5 mm around the screw base.
SOCKET_INNER_RADIUS = SCREW_RADIUS + 0.0025
SOCKET_WALL = 0.004
SOCKET_DEPTH = 0.016
SOCKET_SEGMENTS = 12

HOLDER_RADIUS = 0.028
HOLDER_FLOOR = 0.03  # the holder's socket floor (its pedestal top) above the table
LAMP_BASE_RADIUS = 0.05
LAMP_BASE_HALF = 0.008
LAMP_POST_RADIUS = 0.011
LAMP_FLOOR = 0.09  # the lamp socket's floor above the table
LAMP_SOCKET_RADIUS = SOCKET_INNER_RADIUS + SOCKET_WALL + 0.004
LAMP_SOCKET_HALF = 0.012  # of the socket body under the floor
LAMP_COLOR = (0.86, 0.82, 0.72)
LAMP_SOCKET_COLOR = (0.62, 0.5, 0.28)

SEAT_XY_TOL = 0.015
SEAT_Z_TOL = 0.006
SEAT_TILT_TOL = np.deg2rad(15.0)

PRE_GRASP = 0.08  # TCP above the grasp before descending
CARRY_Z = 0.21  # TCP height while carrying the bulb to the lamp
INSERT_GAP = 0.003  # bulb bottom above the socket floor while it is turned
INSERT_CLEARANCE = 0.008  # bulb bottom above the socket rim before it is lowered in
SCREW_TURNS = (-np.pi / 2, -np.pi / 2)  # clockwise seen from above, as a bulb screws in
RETREAT = 0.08


def add_socket_wall(builder, floor_z: float, color) -> None:
    """Add the wall of a socket cup standing on a floor at height `floor_z` (builder frame)."""
    r = SOCKET_INNER_RADIUS + SOCKET_WALL / 2
    half_len = np.tan(np.pi / SOCKET_SEGMENTS) * (SOCKET_INNER_RADIUS + SOCKET_WALL)
    for k in range(SOCKET_SEGMENTS):
        a = 2 * np.pi * k / SOCKET_SEGMENTS
        add_box(builder, [SOCKET_WALL / 2, half_len, SOCKET_DEPTH / 2], color,
                pose=sapien.Pose(p=[r * np.cos(a), r * np.sin(a), floor_z + SOCKET_DEPTH / 2], q=yaw_quat(a)))


def build_bulb(scene, name: str):
    """A light dynamic bulb: a cylindrical screw base with a glass globe on top (origin at the base's bottom)."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, SCREW_RADIUS, SCREW_HALF_HEIGHT, SCREW_COLOR,
                          pose=sapien.Pose(p=[0, 0, SCREW_HALF_HEIGHT]), density=800)
    b.add_sphere_collision(pose=sapien.Pose(p=[0, 0, GLOBE_Z]), radius=GLOBE_RADIUS, density=200)
    b.add_sphere_visual(pose=sapien.Pose(p=[0, 0, GLOBE_Z]), radius=GLOBE_RADIUS, material=material(GLASS_COLOR))
    b.add_cylinder_collision(pose=sapien.Pose(p=[0, 0, GLOBE_Z], q=X_TO_Z), radius=GLOBE_RADIUS,
                             half_length=BAND_HALF_HEIGHT, density=200)
    b.initial_pose = sapien.Pose(p=[0.3, 0.0, HOLDER_FLOOR])
    return b.build(name=name)


def build_holder(scene, name: str):
    """A bulb holder (kinematic): a coloured pedestal with a socket cup on top (origin on the table)."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, HOLDER_RADIUS, HOLDER_FLOOR / 2, rgba(0), pose=sapien.Pose(p=[0, 0, HOLDER_FLOOR / 2]))
    add_socket_wall(b, HOLDER_FLOOR, rgba(0))
    b.initial_pose = sapien.Pose(p=[0.3, 0.0, 0.0])
    return b.build_kinematic(name=name)


def build_lamp(scene, name: str = "lamp"):
    """The lamp (kinematic): a round foot, a post and an upward-facing socket (origin on the table)."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, LAMP_BASE_RADIUS, LAMP_BASE_HALF, LAMP_COLOR, pose=sapien.Pose(p=[0, 0, LAMP_BASE_HALF]))
    post_bottom, post_top = 2 * LAMP_BASE_HALF, LAMP_FLOOR - 2 * LAMP_SOCKET_HALF
    add_vertical_cylinder(b, LAMP_POST_RADIUS, (post_top - post_bottom) / 2, LAMP_COLOR,
                          pose=sapien.Pose(p=[0, 0, (post_top + post_bottom) / 2]))
    add_vertical_cylinder(b, LAMP_SOCKET_RADIUS, LAMP_SOCKET_HALF, LAMP_SOCKET_COLOR,
                          pose=sapien.Pose(p=[0, 0, LAMP_FLOOR - LAMP_SOCKET_HALF]))
    add_socket_wall(b, LAMP_FLOOR, LAMP_SOCKET_COLOR)
    b.initial_pose = sapien.Pose(p=[0.3, 0.2, 0.0])
    return b.build_kinematic(name=name)


def bulb_seated(bulb_pos: np.ndarray, bulb_quat: np.ndarray, socket_axis: np.ndarray, floor_z: float) -> bool:
    """Whether a bulb at this pose (origin at its bottom) sits upright in a socket of axis xy / floor height."""
    xy_err = np.linalg.norm(bulb_pos[:2] - socket_axis[:2])
    z_err = abs(bulb_pos[2] - floor_z)
    tilt = np.arccos(np.clip(quat_to_matrix(bulb_quat)[2, 2], -1.0, 1.0))
    return bool(xy_err <= SEAT_XY_TOL and z_err <= SEAT_Z_TOL and tilt <= SEAT_TILT_TOL)


@register_task("RLB-ScrewBulb-v1")
class ScrewBulbEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Two bulb holders of different colours stand on the table, each with a light bulb standing in its socket,
    next to a lamp whose socket faces up. The robot must take the bulb out of the holder of the named colour,
    lower it into the lamp's socket and screw it in (two clockwise quarter turns), then let go of it.

    **Randomizations:**
    - the variation (target holder colour, one of the 20 palette colours) and the instruction paraphrase,
      from the episode seed
    - the colour of the other holder, a different palette colour
    - which of the two holders is the target
    - the xy positions of the two holders and of the lamp, x in [-0.15, 0.14] m and y in [-0.25, 0.25] m,
      at most 0.76 m from the robot base and pairwise at least 0.15 m apart, and the yaws of the bulbs,
      the holders and the lamp

    **Success Conditions:**
    - the target holder's bulb sits upright in the lamp socket: its screw base's centre is within 1.5 cm
      (horizontally) of the socket axis and its bottom within 6 mm of the socket floor (a bulb resting on the
      socket rim is 16 mm higher), it is tilted by less than 15 degrees, and the robot is not grasping it. The
      socket leaves 2.5 mm around the screw base, so a seated bulb is in fact within 2.5 mm of the axis.
      RLBench's test is of the same kind (the bulb detected by a small proximity-sensor volume in the lamp
      socket, with nothing grasped); its sensor volume is not reproduced, the tolerances above take its place.
      The screwing turns are part of the demonstration, not of the test: the socket has no thread to engage.
    """

    num_variations = len(PALETTE)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [
            f"screw in the {c} light bulb",
            f"screw the light bulb from the {c} holder into the lamp",
            f"pick up the light bulb from the {c} stand, lift it up to just above the lamp, then screw it down "
            "into the lamp in a clockwise fashion",
            f"put the bulb from the {c} casing into the lamp",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return COLOR_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.holders = [build_holder(self.scene, "holder_0"), build_holder(self.scene, "holder_1")]
        self.bulbs = [build_bulb(self.scene, "bulb_0"), build_bulb(self.scene, "bulb_1")]
        self.lamp = build_lamp(self.scene)
        self.target_index = 0
        self.distractor_color = 1

    @property
    def target_bulb(self):
        """The bulb standing in the holder of the instructed colour."""
        return self.bulbs[self.target_index]

    @property
    def other_bulb(self):
        """The bulb standing in the distractor-coloured holder."""
        return self.bulbs[1 - self.target_index]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        self.target_index = int(rng.randint(2))
        others = [i for i in range(len(PALETTE)) if i != self.variation]
        self.distractor_color = int(others[rng.randint(len(others))])
        set_color(self.holders[self.target_index], rgba(self.variation))
        set_color(self.holders[1 - self.target_index], rgba(self.distractor_color))
        xy = sample_reachable_xy(rng, 3)
        yaws = rng.uniform(-np.pi, np.pi, size=5)
        for holder, bulb, p, yh, yb in zip(self.holders, self.bulbs, xy[:2], yaws[:2], yaws[2:4], strict=True):
            holder.set_pose(sapien.Pose(p=[p[0], p[1], 0.0], q=yaw_quat(yh)))
            place_block(bulb, [p[0], p[1], HOLDER_FLOOR], yb)
        self.lamp.set_pose(sapien.Pose(p=[xy[2, 0], xy[2, 1], 0.0], q=yaw_quat(yaws[4])))

    # ------------------------------------------------------------- success
    def bulb_in_lamp(self, bulb) -> bool:
        """Whether `bulb` sits upright in the lamp socket (grasped or not)."""
        pos, quat = self.pose_of(bulb)
        lamp_pos, _ = self.pose_of(self.lamp)
        return bulb_seated(pos, quat, lamp_pos, lamp_pos[2] + LAMP_FLOOR)

    def _success(self) -> bool:
        return self.bulb_in_lamp(self.target_bulb) and not bool(self.agent.is_grasping(self.target_bulb)[0])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The two bulbs by the colour of the holder each stands in (their globes), the named holder's bulb the
        referent, each grasped by its globe; the lamp (its socket floor), which the bulb is screwed into."""
        colors = {self.target_index: self.variation, 1 - self.target_index: self.distractor_color}
        names = {i: f"bulb in the {COLOR_NAMES[colors[i]]} holder" for i in colors}
        bulbs = {names[i]: world_points(bulb, [(0, 0, GLOBE_Z)]) for i, bulb in enumerate(self.bulbs)}
        objects = choices(bulbs, names[self.target_index], grasp={names[i]: b for i, b in enumerate(self.bulbs)})
        objects["lamp"] = NamedObject(world_points(self.lamp, [(0, 0, LAMP_FLOOR)]))
        return objects

    # ------------------------------------------------------------- expert
    def _grasp_yaw(self, lamp_xy: np.ndarray) -> float:
        """Yaw of the grasp that keeps the wrist joint mid-range over the screwing turns at the lamp.

        For a top-down hand the last joint turns opposite to the hand's yaw, and sits at about pi/4 when the
        hand has the rest orientation above the robot's x axis; the hand's yaw follows the shoulder's.
        """
        shoulder = float(np.arctan2(lamp_xy[1] - ROBOT_BASE[1], lamp_xy[0] - ROBOT_BASE[0]))
        return shoulder + np.pi / 4 - sum(SCREW_TURNS) / 2

    def expert_keyposes(self) -> Iterator[Keypose]:
        bulb = self.target_bulb
        pos, _ = self.pose_of(bulb)
        lamp_pos, _ = self.pose_of(self.lamp)
        yaw = self._grasp_yaw(lamp_pos[:2])
        quat = down_quat(yaw)
        grasp = pos + [0.0, 0.0, GLOBE_Z]
        yield from straight_hops(self.tcp_position(), grasp + [0, 0, PRE_GRASP], quat, gripper_open=True)
        yield Keypose(grasp, quat, True)
        yield Keypose(grasp, quat, False)  # close on the globe
        yield Keypose([grasp[0], grasp[1], CARRY_Z], quat, False)  # pull the bulb out of its holder
        # Place by where the bulb actually sits in the hand, not where it was grasped.
        offset = self.pose_of(bulb)[0] - self.tcp_position()
        seat = lamp_pos + [0.0, 0.0, LAMP_FLOOR + INSERT_GAP]
        insert = seat - offset
        yield from straight_hops(self.tcp_position(), [insert[0], insert[1], CARRY_Z], quat, gripper_open=False)
        # Stop just above the socket and correct for where the bulb hangs now: the arm lags its plan by a few
        # millimetres during a long move, more than the socket's clearance.
        yield Keypose(insert + [0.0, 0.0, SOCKET_DEPTH + INSERT_CLEARANCE], quat, False)
        insert = seat - (self.pose_of(bulb)[0] - self.tcp_position())
        yield Keypose(insert, quat, False)  # lower the screw base into the socket
        # Screw: turn the hand about the socket axis (the screw planner follows that arc exactly).
        axis = np.array([lamp_pos[0], lamp_pos[1], insert[2]])
        for turn in SCREW_TURNS:
            tcp = self.tcp_position()
            rot = quat_to_matrix(yaw_quat(turn))
            yaw += turn
            quat = down_quat(yaw)
            yield Keypose(axis + rot @ (np.array([tcp[0], tcp[1], insert[2]]) - axis), quat, False)
        yield Keypose(self.tcp_position(), quat, True)  # let go
        yield Keypose(self.tcp_position() + [0, 0, RETREAT], quat, True)


def wrong_outcome(env) -> None:
    """Seat the distractor-coloured holder's bulb in the lamp (the target bulb stays in its holder)."""
    base = env.unwrapped
    lamp_pos, _ = base.pose_of(base.lamp)
    place_block(base.other_bulb, [lamp_pos[0], lamp_pos[1], LAMP_FLOOR + 0.001], 0.0)
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
