"""RLB-PlaceWine-v1: lay the wine bottle in the named slot of a wine rack (RLBench's place_wine_at_rack_location)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import X_TO_Z, add_box, add_vertical_cylinder, material, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, along, choices, world_points
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import pitched_down_quat, place_actor, to_local
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import axis_angle_to_quat, matrix_to_quat, quat_to_matrix

SLOT_NAMES = ("left", "middle", "right")

# Bottle, in its own frame: origin on the axis at the body's centre, +z towards the neck.
BODY_RADIUS = 0.03
BODY_HALF = 0.09
SHOULDER_RADIUS = 0.02
SHOULDER_HALF = 0.015
NECK_RADIUS = 0.012
NECK_HALF = 0.035
BOTTLE_DENSITY = 300.0
BOTTLE_COLOR = (0.1, 0.28, 0.12)
LABEL_COLOR = (0.92, 0.88, 0.78)
CAP_COLOR = (0.45, 0.05, 0.08)
COM_ABOVE_ORIGIN = 0.015  # the centre of mass, along the axis (the neck is light)

# Rack, in its own frame: origin on the table at its centre, +x along the slots (away from the robot), +y to the
# robot's left. Two notched ribs across the slots carry the lying bottle; the space between them is open.
SLOT_PITCH = 0.095
SLOT_Y = (SLOT_PITCH, 0.0, -SLOT_PITCH)  # left, middle, right
NOTCH_WIDTH = 0.075
TOOTH_WIDTH = SLOT_PITCH - NOTCH_WIDTH
TOOTH_HEIGHT = 0.02
RIB_X = 0.06  # the ribs' centres, at -+RIB_X
RIB_THICKNESS = 0.02
NOTCH_FLOOR = 0.05  # height of the ribs under the notches
RACK_HALF_WIDTH = 1.5 * SLOT_PITCH + NOTCH_WIDTH / 2
RACK_COLOR = (0.55, 0.36, 0.2)
REST_Z = NOTCH_FLOOR + BODY_RADIUS  # the bottle's axis height when lying in a slot

RACK_X = (-0.08, -0.02)
RACK_Y = (-0.1, 0.1)
RACK_YAW = (-0.3, 0.3)
BOTTLE_X = (-0.12, -0.02)
BOTTLE_SIDE_GAP = (0.25, 0.3)  # bottle axis to the rack's centre, sideways (either side)
BOTTLE_Y_LIMIT = 0.32

SLOT_XY_TOL = 0.03
SLOT_Z_TOL = 0.02
AXIS_TOL = np.deg2rad(15.0)

GRASP_PITCH = 1.0  # the side grasp's approach, from vertical
PRE_GRASP = 0.1  # back along the approach
# Where the hand turns to the side grasp: this far behind the bottle (towards the robot), the first reachable.
STAGE_BACK = (0.2, 0.16, 0.12)
STAGE_UP = 0.06  # and this much above the grasp
CARRY_Z = 0.2  # TCP height while the bottle is turned and carried
RELEASE_GAP = 0.004  # bottle bottom above the notch floor when the gripper opens
RETREAT = 0.1
TURN_HOP = 0.1  # the turn to lying is spread over hops of this length


def build_bottle(scene, name: str = "bottle"):
    """A dynamic wine bottle: body, shoulder and neck cylinders along local z, a label and a capsule."""
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, BODY_RADIUS, BODY_HALF, BOTTLE_COLOR, density=BOTTLE_DENSITY)
    b.add_cylinder_visual(pose=sapien.Pose(q=X_TO_Z), radius=BODY_RADIUS + 0.001, half_length=0.04,
                          material=material(LABEL_COLOR))
    add_vertical_cylinder(b, SHOULDER_RADIUS, SHOULDER_HALF, BOTTLE_COLOR, density=BOTTLE_DENSITY,
                          pose=sapien.Pose(p=[0, 0, BODY_HALF + SHOULDER_HALF]))
    neck_z = BODY_HALF + 2 * SHOULDER_HALF + NECK_HALF
    add_vertical_cylinder(b, NECK_RADIUS, NECK_HALF, BOTTLE_COLOR, density=BOTTLE_DENSITY,
                          pose=sapien.Pose(p=[0, 0, neck_z]))
    add_vertical_cylinder(b, NECK_RADIUS + 0.001, 0.012, CAP_COLOR, collision=False,
                          pose=sapien.Pose(p=[0, 0, neck_z + NECK_HALF - 0.011]))
    b.initial_pose = sapien.Pose(p=[-0.1, 0.3, BODY_HALF])
    return b.build(name=name)


def build_rack(scene, name: str = "rack"):
    """A kinematic wine rack: two notched ribs across three slots, joined by two side rails."""
    b = scene.create_actor_builder()
    for sx in (-1, 1):
        x = sx * RIB_X
        add_box(b, [RIB_THICKNESS / 2, RACK_HALF_WIDTH + TOOTH_WIDTH, NOTCH_FLOOR / 2], RACK_COLOR,
                sapien.Pose(p=[x, 0, NOTCH_FLOOR / 2]))
        for k in range(4):  # teeth between and beside the notches
            y = (k - 1.5) * SLOT_PITCH
            add_box(b, [RIB_THICKNESS / 2, TOOTH_WIDTH / 2, TOOTH_HEIGHT / 2], RACK_COLOR,
                    sapien.Pose(p=[x, y, NOTCH_FLOOR + TOOTH_HEIGHT / 2]))
    for sy in (-1, 1):
        add_box(b, [RIB_X, TOOTH_WIDTH / 2, 0.01], RACK_COLOR,
                sapien.Pose(p=[0, sy * (RACK_HALF_WIDTH + TOOTH_WIDTH / 2), 0.01]))
    b.initial_pose = sapien.Pose(p=[0.1, 0, 0])
    return b.build_kinematic(name=name)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking unit vector `a` onto unit vector `b`."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return quat_to_matrix(axis_angle_to_quat(perp, np.pi))
    return quat_to_matrix(axis_angle_to_quat(axis, np.arctan2(s, c)))


@register_task("RLB-PlaceWine-v1")
class PlaceWineEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A wooden wine rack with three slots side by side (left, middle, right, seen from the robot) stands on the
    table, and a wine bottle (28 cm tall, 6 cm across) stands upright beside it. The robot must pick up the
    bottle, turn it to lie horizontally and lay it in the named slot, neck first along the slot.

    **Randomizations:**
    - the variation (target slot) and the instruction paraphrase, from the episode seed
    - the rack's position, x in [-0.08, -0.02] m and y in [-0.1, 0.1] m, and its yaw in [-0.3, 0.3] rad
    - the bottle's position, x in [-0.12, -0.02] m and 0.25 to 0.3 m to either side of the rack's centre
      (|y| <= 0.32 m), and its turn about its own axis

    **Success Conditions:**
    - in the rack's frame, the bottle's body centre lies within 3 cm (horizontally) of the target slot's centre
      and within 2 cm of the height of a bottle resting in the slot, its axis lies within 15 degrees of the slot's
      direction (either way round; so it is horizontal), and the robot is not grasping it. The slots are 9.5 cm
      apart, so no other slot is within the tolerance. RLBench tests the bottle against a proximity sensor in
      the slot.
    """

    num_variations = len(SLOT_NAMES)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        s = SLOT_NAMES[variation]
        return [
            f"stack the wine bottle to the {s} of the rack",
            f"slide the bottle onto the {s} part of the wine rack",
            f"put the wine away in the {s} slot of the rack",
            f"lay the wine bottle in the {s} slot of the wine rack",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return SLOT_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.rack = build_rack(self.scene)
        self.bottle = build_bottle(self.scene)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        centre = np.array([rng.uniform(*RACK_X), rng.uniform(*RACK_Y)])
        self.rack.set_pose(sapien.Pose(p=[centre[0], centre[1], 0.0], q=yaw_quat(rng.uniform(*RACK_YAW))))
        side = 1.0 if rng.rand() < 0.5 else -1.0
        x = rng.uniform(*BOTTLE_X)
        gap = rng.uniform(*BOTTLE_SIDE_GAP)
        y = centre[1] + side * gap
        if abs(y) > BOTTLE_Y_LIMIT:  # no room on that side: the other side has it
            y = centre[1] - side * gap
        place_actor(self.bottle, np.array([x, y, BODY_HALF]), yaw_quat(rng.uniform(-np.pi, np.pi)))

    # ------------------------------------------------------------- success
    def _rack_rotation(self) -> np.ndarray:
        return quat_to_matrix(self.pose_of(self.rack)[1])

    def _bottle_in(self, slot: int) -> bool:
        pos, quat = self.pose_of(self.bottle)
        local = to_local(self.rack, pos)
        axis = self._rack_rotation().T @ quat_to_matrix(quat)[:, 2]
        near = np.linalg.norm(local[:2] - np.array([0.0, SLOT_Y[slot]])) <= SLOT_XY_TOL
        level = abs(local[2] - REST_Z) <= SLOT_Z_TOL
        along = np.arccos(np.clip(abs(axis[0]), 0.0, 1.0)) <= AXIS_TOL
        return bool(near and level and along)

    def _success(self) -> bool:
        return self._bottle_in(self.variation) and not bool(self.agent.is_grasping(self.bottle)[0])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The rack's three slots by position (where a bottle lies in each), the named one the referent; the
        bottle (points along its axis), which is grasped and laid in it."""
        slots = {f"{name} slot": world_points(self.rack, [(0.0, y, REST_Z)])
                 for name, y in zip(SLOT_NAMES, SLOT_Y, strict=True)}
        objects = choices(slots, f"{SLOT_NAMES[self.variation]} slot")
        axis = along((0, 0, -BODY_HALF), (0, 0, BODY_HALF + 2 * SHOULDER_HALF + 2 * NECK_HALF), 5)
        objects["bottle"] = NamedObject(world_points(self.bottle, axis), grasp=self.bottle)
        return objects

    # ------------------------------------------------------------- expert
    def _held(self) -> tuple[np.ndarray, np.ndarray]:
        """(bottle origin, bottle axis) in the TCP frame now."""
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        pos, quat = self.pose_of(self.bottle)
        tcp_rot = quat_to_matrix(tcp_quat)
        return tcp_rot.T @ (pos - tcp_pos), tcp_rot.T @ quat_to_matrix(quat)[:, 2]

    def _lying_rotation(self, rel_axis: np.ndarray) -> np.ndarray:
        """TCP rotation that lays a bottle held with axis `rel_axis` (TCP frame) along the target slot, neck first.

        Of all such rotations, the one nearest a top-down hand whose x axis points along the slot.
        """
        slot_dir = self._rack_rotation()[:, 0]
        nominal = quat_to_matrix(pitched_down_quat(slot_dir, 0.0))
        return rotation_between(nominal @ rel_axis, slot_dir) @ nominal

    def expert_keyposes(self) -> Iterator[Keypose]:
        pos, _ = self.pose_of(self.bottle)
        radial = pos[:2] - np.array(ROBOT_BASE[:2])
        # A side grasp tilted down, fingers closing horizontally: from it the turn to lying keeps the wrist in its
        # usual posture (a level hand would need a flipped wrist this near the robot).
        side_q = pitched_down_quat(radial, GRASP_PITCH)
        approach = quat_to_matrix(side_q)[:, 2]
        grasp = pos + np.array([0.0, 0.0, COM_ABOVE_ORIGIN])
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        # Turn the hand well behind the bottle: the turn may take a joint-space move, which must not sweep it over.
        back = np.array([radial[0], radial[1], 0.0]) / np.linalg.norm(radial)
        for distance in STAGE_BACK:  # the furthest back that the arm can reach
            turn = grasp - distance * back + np.array([0.0, 0.0, STAGE_UP])
            if self.kinematics is None or self.kinematics.solve(np.concatenate([turn, side_q]),
                                                                self.joint_state()) is not None:
                break
        yield from straight_hops(tcp_pos, turn, tcp_quat, side_q, True)
        yield Keypose(grasp - PRE_GRASP * approach, side_q, True)
        yield Keypose(grasp, side_q, True)
        yield Keypose(grasp, side_q, False)
        # Turn the bottle to lying while lifting it, by where it actually sits in the hand.
        lift = np.array([grasp[0], grasp[1], CARRY_Z])
        turn_q = matrix_to_quat(self._lying_rotation(self._held()[1]))
        yield from straight_hops(grasp, lift, side_q, turn_q, False, max_hop=TURN_HOP)
        offset, rel_axis = self._held()
        place_rot = self._lying_rotation(rel_axis)
        place_q = matrix_to_quat(place_rot)
        rack_pos = self.pose_of(self.rack)[0]
        target = rack_pos + self._rack_rotation() @ np.array([0.0, SLOT_Y[self.variation], REST_Z + RELEASE_GAP])
        release = target - place_rot @ offset
        above = np.array([release[0], release[1], CARRY_Z])
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        yield from straight_hops(tcp_pos, above, tcp_quat, place_q, False)
        yield from straight_hops(above, release, place_q, None, False)
        yield Keypose(release, place_q, True)
        yield Keypose(release + np.array([0.0, 0.0, RETREAT]), place_q, True)


def wrong_outcome(env) -> None:
    """Lay the bottle at rest in another slot of the rack than the named one."""
    base = env.unwrapped
    wrong = (base.variation + 1) % base.num_variations
    rack_pos, rack_quat = base.pose_of(base.rack)
    rot = quat_to_matrix(rack_quat)
    spot = rack_pos + rot @ np.array([0.0, SLOT_Y[wrong], REST_Z + 0.002])
    # Bottle axis (local z) along the rack's x: a quarter turn about the rack's y.
    quat = matrix_to_quat(rot @ quat_to_matrix(axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), np.pi / 2)))
    place_actor(base.bottle, spot, quat)
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
