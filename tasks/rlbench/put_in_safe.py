"""RLB-PutInSafe-v1: put the stack of money away on the named shelf of an open safe (RLBench's put_money_in_safe)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_box, build_box_actor, material, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, along, choices, world_points
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import in_local_box, pitched_down_quat, place_actor, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_to_matrix

SHELF_NAMES = ("bottom", "middle", "top")

# Safe, in its own frame: origin on the table at the centre of the footprint, +x from the open front (facing
# the robot) to the back wall.
SAFE_DEPTH = 0.22
SAFE_WIDTH = 0.28
WALL = 0.012
PLINTH = 0.03  # the bottom shelf's floor
SHELF_HEIGHT = 0.13  # clear height of each compartment
SAFE_HEIGHT = PLINTH + 3 * SHELF_HEIGHT + 3 * WALL
SAFE_COLOR = (0.36, 0.38, 0.42)
DOOR_COLOR = (0.22, 0.23, 0.26)
DIAL_COLOR = (0.75, 0.75, 0.72)

# The money: a stack of bank notes, long along its local x.
MONEY_HALF = (0.075, 0.032, 0.014)
MONEY_COLOR = (0.36, 0.62, 0.36)
MONEY_DENSITY = 400.0

SAFE_FRONT_X = (0.03, 0.09)  # world x of the safe's front face before the yaw
SAFE_Y = (-0.14, 0.14)
SAFE_YAW = (-0.25, 0.25)
MONEY_X = (-0.05, 0.03)
MONEY_SIDE_GAP = (0.24, 0.32)  # money centre to the safe's centre line, sideways (either side)
MONEY_YAW = np.pi / 4  # the money's long axis within this of world x (either way round)
MONEY_Y_LIMIT = 0.32

# Tilt of the approach from vertical towards the money's far end: the hand stays below the ceiling's front edge
# while the fingertips are inside; a steeper tilt runs the Panda's wrist (joint 6) into its limit.
PITCH = 0.55
GRASP_INSET = 0.02  # grasp point from the money's near end, along its length
GRASP_ABOVE_CENTRE = 0.006  # TCP above the money's centre: the fingertips stay clear of the table
PRE_GRASP = 0.08  # back along the approach
CARRY_CLEARANCE = 0.1  # TCP lift above the grasp, at least (and at least the shelf's height)
PRE_INSERT_GAP = 0.03  # money's far end in front of the safe's front face before sliding it in
STAGE_BACK = 0.03  # further back, where the money crosses in front of the safe
MAX_TCP_INSET = 0.03  # TCP behind the safe's front face at the release, at most
CEILING_MARGIN = 0.012  # the hand's front face to the ceiling's front edge, at the release
DROP = 0.004  # money's lowest corner above the shelf floor when released
RETREAT = 0.14  # back out of the shelf after the release


def shelf_floor(shelf: int) -> float:
    """Height of the floor of compartment `shelf` (0 = bottom) in the safe frame."""
    return PLINTH + shelf * (SHELF_HEIGHT + WALL)


def shelf_interior(shelf: int) -> tuple[np.ndarray, np.ndarray]:
    """Corners (low, high) of the inside of compartment `shelf` in the safe frame: front face to back wall,
    side wall to side wall, floor to ceiling."""
    low = np.array([-SAFE_DEPTH / 2, -(SAFE_WIDTH / 2 - WALL), shelf_floor(shelf)])
    high = np.array([SAFE_DEPTH / 2 - WALL, SAFE_WIDTH / 2 - WALL, shelf_floor(shelf) + SHELF_HEIGHT])
    return low, high


def tcp_inset(pitch: float) -> float:
    """How far behind the safe's front face the TCP goes at the release, at approach tilt `pitch`.

    The Panda hand is a box 6.4 cm thick (across the approach) starting 3.7 cm behind the TCP; at the height
    of the compartment's ceiling its front face must stay `CEILING_MARGIN` in front of the safe.
    """
    half_thick = 0.032
    ceiling = SHELF_HEIGHT - (MONEY_HALF[2] + GRASP_ABOVE_CENTRE + DROP)  # above the TCP
    along = (ceiling - half_thick * np.sin(pitch)) / np.cos(pitch)  # TCP to that height, along the approach
    return float(min(MAX_TCP_INSET, along * np.sin(pitch) - half_thick * np.cos(pitch) - CEILING_MARGIN))


def build_safe(scene, name: str = "safe"):
    """A kinematic safe with three open compartments; its door stands open, folded back against the left wall."""
    b = scene.create_actor_builder()
    d, w, h, t = SAFE_DEPTH, SAFE_WIDTH, SAFE_HEIGHT, WALL
    add_box(b, [d / 2, w / 2, PLINTH / 2], SAFE_COLOR, sapien.Pose(p=[0, 0, PLINTH / 2]))
    for s in (-1, 1):
        add_box(b, [d / 2, t / 2, h / 2], SAFE_COLOR, sapien.Pose(p=[0, s * (w / 2 - t / 2), h / 2]))
    add_box(b, [t / 2, w / 2, h / 2], SAFE_COLOR, sapien.Pose(p=[d / 2 - t / 2, 0, h / 2]))
    for k in range(3):  # the ceiling of each compartment (the top one is the safe's lid)
        add_box(b, [d / 2, w / 2, t / 2], SAFE_COLOR, sapien.Pose(p=[0, 0, shelf_floor(k) + SHELF_HEIGHT + t / 2]))
    # The door, swung open through 270 degrees about its hinge on the front left edge: flat against the wall.
    door_t = 0.01
    add_box(b, [d / 2 - 0.005, door_t / 2, h / 2 - 0.005], DOOR_COLOR,
            sapien.Pose(p=[-0.005, w / 2 + door_t / 2, h / 2]))
    b.add_cylinder_visual(pose=sapien.Pose(p=[0, w / 2 + door_t + 0.004, h * 0.6], q=[0.7071068, 0, 0, 0.7071068]),
                          radius=0.025, half_length=0.004, material=material(DIAL_COLOR))
    b.initial_pose = sapien.Pose(p=[0.2, 0, 0])
    return b.build_kinematic(name=name)


@register_task("RLB-PutInSafe-v1")
class PutInSafeEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    An open safe with three compartments (bottom, middle, top; 13 cm clear height each, open towards the robot)
    stands on the table and a stack of bank notes (15 x 6.4 x 2.8 cm) lies beside it. The robot must pick up
    the money and put it away on the named shelf of the safe.

    **Randomizations:**
    - the variation (target shelf) and the instruction paraphrase, from the episode seed
    - the safe's position, front face at x in [0.03, 0.09] m and y in [-0.14, 0.14] m, and its yaw in
      [-0.25, 0.25] rad
    - the money's position, x in [-0.05, 0.03] m and 0.24 to 0.32 m to either side of the safe's centre line
      (|y| <= 0.32 m), and its yaw (long axis within 45 degrees of the robot's forward axis, either way round)

    **Success Conditions:**
    - the money's centre lies inside the target compartment (in the safe's frame: between the front face and the
      back wall, the two side walls, the shelf floor and its ceiling: 20.8 x 25.6 x 13 cm) and the robot is not
      grasping it. RLBench tests the same with a proximity sensor filling the shelf.
    """

    num_variations = len(SHELF_NAMES)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        s = SHELF_NAMES[variation]
        return [
            f"put the money away in the safe on the {s} shelf",
            f"leave the money on the {s} shelf of the safe",
            f"place the stack of bank notes on the {s} shelf of the safe",
            f"store the cash in the {s} compartment of the safe",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return SHELF_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.safe = build_safe(self.scene)
        self.money = build_box_actor(self.scene, "money", list(MONEY_HALF), MONEY_COLOR, density=MONEY_DENSITY,
                                     initial_pose=sapien.Pose(p=[-0.1, 0.3, MONEY_HALF[2]]))

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        front = np.array([rng.uniform(*SAFE_FRONT_X), rng.uniform(*SAFE_Y)])
        yaw = rng.uniform(*SAFE_YAW)
        inward = np.array([np.cos(yaw), np.sin(yaw)])
        centre = front + SAFE_DEPTH / 2 * inward
        self.safe.set_pose(sapien.Pose(p=[centre[0], centre[1], 0.0], q=yaw_quat(yaw)))
        side = 1.0 if rng.rand() < 0.5 else -1.0
        x = rng.uniform(*MONEY_X)
        gap = rng.uniform(*MONEY_SIDE_GAP)
        y = centre[1] + side * gap
        if abs(y) > MONEY_Y_LIMIT:  # no room on that side: the other side has it
            y = centre[1] - side * gap
        money_yaw = rng.uniform(-MONEY_YAW, MONEY_YAW) + np.pi * rng.randint(2)
        place_actor(self.money, np.array([x, y, MONEY_HALF[2]]), yaw_quat(money_yaw))

    # ------------------------------------------------------------- success
    def _money_in(self, shelf: int) -> bool:
        low, high = shelf_interior(shelf)
        return in_local_box(self.safe, self.pose_of(self.money)[0], low, high)

    def _success(self) -> bool:
        return self._money_in(self.variation) and not bool(self.agent.is_grasping(self.money)[0])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The safe's three shelves by position (the middle of each compartment's floor), the named one the
        referent; the money (points along its length), which is grasped by an end and slid in."""
        shelves = {f"{name} shelf": world_points(self.safe, [((low + high) / 2)[:2].tolist() + [low[2]]])
                   for name, (low, high) in zip(SHELF_NAMES, map(shelf_interior, range(len(SHELF_NAMES))),
                                                strict=True)}
        objects = choices(shelves, f"{SHELF_NAMES[self.variation]} shelf")
        reach = MONEY_HALF[0] - GRASP_INSET
        objects["money"] = NamedObject(world_points(self.money, along((-reach, 0, 0), (reach, 0, 0), 3)),
                                       grasp=self.money)
        return objects

    # ------------------------------------------------------------- expert
    def _safe_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(safe origin, rotation) in the world."""
        pos, quat = self.pose_of(self.safe)
        return pos, quat_to_matrix(quat)

    def _pick(self, pitch: float) -> tuple[np.ndarray, np.ndarray, list[Keypose]]:
        """(grasp position, orientation, keyposes to the closed grasp) for the money's nearer end at `pitch`."""
        money_pos, money_quat = self.pose_of(self.money)
        axis = quat_to_matrix(money_quat)[:, 0]
        # Grasp the end nearer the robot, the hand tilted towards the far end.
        radial = money_pos[:2] - np.array(ROBOT_BASE[:2])
        forward = axis if float(np.dot(axis[:2], radial)) >= 0 else -axis
        pick_q = pitched_down_quat(forward, pitch)
        forward = np.array([forward[0], forward[1], 0.0]) / np.linalg.norm(forward[:2])
        grasp = money_pos - (MONEY_HALF[0] - GRASP_INSET) * forward + np.array([0.0, 0.0, GRASP_ABOVE_CENTRE])
        pre = grasp - PRE_GRASP * quat_to_matrix(pick_q)[:, 2]
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        path = straight_hops(tcp_pos, pre, tcp_quat, pick_q, True)
        return grasp, pick_q, [*path, Keypose(grasp, pick_q, True), Keypose(grasp, pick_q, False)]

    def _place(self, pitch: float, grasp: tuple, offset: np.ndarray, rel_rot: np.ndarray) -> list[Keypose]:
        """Keyposes from the grasp (TCP pose `grasp`) into the target shelf, the release and the retreat.

        `offset` is the money's centre in the TCP frame and `rel_rot` its orientation in it.
        """
        safe_pos, safe_rot = self._safe_frame()
        inward = safe_rot[:, 0]
        place_q = pitched_down_quat(inward, pitch)
        place_rot = quat_to_matrix(place_q)
        money_rot = place_rot @ rel_rot
        lowest = float(np.abs(money_rot[2]) @ np.asarray(MONEY_HALF))  # centre to lowest corner, vertically
        reach_ahead = float(np.abs(money_rot[:, 0] @ inward) * MONEY_HALF[0])  # centre to far end along inward
        floor = safe_pos[2] + shelf_floor(self.variation)
        inset = tcp_inset(pitch) + MONEY_HALF[0] - GRASP_INSET
        target = safe_pos + safe_rot @ np.array([-SAFE_DEPTH / 2 + inset, 0.0, 0.0])
        target[2] = floor + lowest + DROP
        release = target - place_rot @ offset
        # Slide in level, from where the money's far end is just in front of the safe.
        pre_insert = release - (inset + reach_ahead + PRE_INSERT_GAP) * inward + np.array([0.0, 0.0, 0.01])
        # Cross in front of the safe further back still, so the money's far end passes clear of its front.
        stage = pre_insert - STAGE_BACK * inward
        carry_z = max(grasp[0][2] + CARRY_CLEARANCE, pre_insert[2])
        lift = np.array([grasp[0][0], grasp[0][1], carry_z])
        back = lift - max(0.0, float((lift - stage) @ inward)) * inward
        stage[2] = carry_z
        path = straight_hops(grasp[0], lift, grasp[1], place_q, False)
        if np.linalg.norm(back - lift) > 1e-3:
            path += straight_hops(lift, back, place_q, None, False)
        path += straight_hops(back, stage, place_q, None, False)
        path += straight_hops(stage, pre_insert, place_q, None, False)
        out = release - RETREAT * inward + np.array([0.0, 0.0, 0.01])
        return [*path, Keypose(release + np.array([0.0, 0.0, 0.01]), place_q, False), Keypose(release, place_q, False),
                Keypose(release, place_q, True), Keypose(out, place_q, True)]

    def expert_keyposes(self) -> Iterator[Keypose]:
        pitch = PITCH
        _, _, path = self._pick(pitch)
        yield from path
        # Place by where the money actually sits in the hand.
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        money_pos, money_quat = self.pose_of(self.money)
        tcp_rot = quat_to_matrix(tcp_quat)
        yield from self._place(pitch, (tcp_pos, tcp_quat), tcp_rot.T @ (money_pos - tcp_pos),
                               tcp_rot.T @ quat_to_matrix(money_quat))


def wrong_outcome(env) -> None:
    """Put the money at rest on another shelf of the safe than the named one."""
    base = env.unwrapped
    wrong = (base.variation + 1) % base.num_variations
    pos, rot = base._safe_frame()
    spot = pos + rot @ np.array([-SAFE_DEPTH / 2 + 0.08, 0.0, shelf_floor(wrong) + MONEY_HALF[2] + 0.002])
    place_actor(base.money, spot, yaw_quat(yaw_of(base.pose_of(base.safe)[1])))
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
