"""RLB-DragStick-v1: use a stick to drag a block onto the target of the named colour (RLBench's reach_and_drag)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import add_box, build_box_actor, build_zone, set_color, yaw_quat
from maniskill_dda.tasks.common.motion import MAX_HOP
from maniskill_dda.tasks.common.named_objects import OTHER, REFERENT, NamedObject, along, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import REST_DOWN, ROBOT_BASE
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import pose_to_matrix, quat_multiply, quat_to_matrix

BLOCK_HALF = 0.025
BLOCK_COLOR = (0.95, 0.85, 0.55)
STICK_LENGTH = 0.28
STICK_HALF_WIDTH = 0.01  # half of the square cross-section
HANDLE_LENGTH = 0.07  # the dark grip at the stick's handle end (local -x)
HANDLE_INSET = 0.035  # the grasp point, from the handle end
MIN_STICK_CLEARANCE = 0.01  # the stick starts at least this far from the squares and the block
STICK_BODY_COLOR = (0.72, 0.55, 0.36)
STICK_HANDLE_COLOR = (0.2, 0.12, 0.08)
ZONE_HALF = 0.04
ZONE_DISTANCE = 0.16  # block centre to each zone centre
ZONE_ANGLES = np.deg2rad([120.0, 160.0, 200.0, 240.0])  # the zone fan, on the robot side of the block

GRASP_Z = 0.012  # TCP height at the grasp: the fingertips stay ~3 mm above the table
PRE_GRASP_Z = 0.08
CARRY_Z = 0.12  # TCP height while carrying the stick: it hangs well above the block top
DRAG_CLEARANCE = 0.004  # lowest point of the held stick above the table while dragging
BACK_GAP = 0.015  # gap between the block and the stick when the stick is lowered behind it
OVERSHOOT = 0.003  # how far past the zone centre the block is aimed
CONTACT_ARMS = (0.10, 0.12, 0.14, 0.16, 0.18)  # candidate grasp-to-block distances along the stick
# Where a low top-down TCP reliably has IK solutions.
REACH_X = (-0.17, 0.13)
REACH_Y = 0.26
MAX_REACH = 0.75


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def down_quat(yaw: float) -> np.ndarray:
    """TCP pointing down whose x axis (the held stick's axis) points along world `yaw`."""
    return quat_multiply(yaw_quat(yaw), REST_DOWN)


def reach_margin(points: np.ndarray) -> float:
    """Smallest distance (m) of the xy `points` (N, 2) inside the low top-down reachable region (< 0 outside)."""
    base = np.array(ROBOT_BASE[:2])
    margins = [
        points[:, 0] - REACH_X[0],
        REACH_X[1] - points[:, 0],
        REACH_Y - np.abs(points[:, 1]),
        MAX_REACH - np.linalg.norm(points - base, axis=1),
    ]
    return float(np.min(margins))


def wrist_centre_yaw(xy: np.ndarray) -> float:
    """TCP yaw (of `down_quat`) that puts the wrist joint near the middle of its range at `xy`.

    Fitted to IK solutions on the table: about 0.95 rad straight ahead of the robot, turning
    with the shoulder's direction.
    """
    shoulder = np.arctan2(xy[1] - ROBOT_BASE[1], xy[0] - ROBOT_BASE[0])
    return 0.95 + 1.5 * float(shoulder)


def block_extent(block_yaw: float, direction: np.ndarray) -> float:
    """Half-extent of the (square) block along the unit xy `direction`."""
    rel = float(np.arctan2(direction[1], direction[0])) - block_yaw
    return BLOCK_HALF * (abs(np.cos(rel)) + abs(np.sin(rel)))


def stick_clearance(grip: np.ndarray, yaw: float, zone_centres: np.ndarray, zone_yaws: np.ndarray,
                    block: np.ndarray) -> float:
    """Smallest xy gap (m) between a lying stick and the squares and the block.

    The stick has its grasp point at `grip` and points (handle to tip) along `yaw`; the block stands at the xy
    `block`, taken at its largest extent whatever its yaw.
    """
    u = np.linspace(-HANDLE_INSET, STICK_LENGTH - HANDLE_INSET, 57)
    axis = grip[None] + u[:, None] * _unit(yaw)[None]
    gaps = [float(np.min(np.linalg.norm(axis - block[None], axis=1))) - np.sqrt(2) * BLOCK_HALF]
    for centre, zone_yaw in zip(zone_centres, zone_yaws, strict=True):
        offset = axis - centre[None]
        c, s = np.cos(zone_yaw), np.sin(zone_yaw)
        local = np.stack([c * offset[:, 0] + s * offset[:, 1], -s * offset[:, 0] + c * offset[:, 1]], -1)
        gaps.append(float(np.min(np.linalg.norm(np.maximum(np.abs(local) - ZONE_HALF, 0.0), axis=1))))
    return min(gaps) - STICK_HALF_WIDTH


def build_stick(scene, name: str = "stick"):
    """A light square stick along its local x axis, with a dark grip at the -x (handle) end."""
    b = scene.create_actor_builder()
    half = STICK_HALF_WIDTH
    body = STICK_LENGTH - HANDLE_LENGTH
    add_box(b, [body / 2, half, half], STICK_BODY_COLOR, density=300,
            pose=sapien.Pose(p=[STICK_LENGTH / 2 - body / 2, 0, 0]))
    add_box(b, [HANDLE_LENGTH / 2, half, half], STICK_HANDLE_COLOR, density=300,
            pose=sapien.Pose(p=[-STICK_LENGTH / 2 + HANDLE_LENGTH / 2, 0, 0]))
    b.initial_pose = sapien.Pose(p=[-0.1, 0.35, half])
    return b.build(name=name)


def _at_rest(actor, position, yaw: float) -> None:
    actor.set_pose(sapien.Pose(p=list(position), q=yaw_quat(yaw)))
    actor.set_linear_velocity(torch.zeros((1, 3)))
    actor.set_angular_velocity(torch.zeros((1, 3)))


def hops(start: np.ndarray, goal: np.ndarray, yaw0: float, yaw1: float, gripper_open: bool) -> Iterator[Keypose]:
    """Top-down keyposes from `start` to `goal` in equal straight hops, turning the yaw evenly on the way.

    The planner's RRT knows nothing of the table or the objects, so long moves are split; the yaw is
    interpolated explicitly so each hop turns the wrist the intended way.
    """
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    n = max(1, int(np.ceil(np.linalg.norm(goal - start) / MAX_HOP)))
    for k in range(1, n + 1):
        t = k / n
        yield Keypose(start + (goal - start) * t, down_quat(yaw0 + (yaw1 - yaw0) * t), gripper_open)


@register_task("RLB-DragStick-v1")
class DragStickEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A stick with a dark handle, a block and four flat coloured target squares lie on the table; the squares
    fan out on the robot's side of the block. The robot must pick the stick up by its handle and use it,
    without touching the block with the gripper, to drag the block onto the square of the named colour.

    **Randomizations:**
    - the variation (target colour, one of the 20 palette colours) and the instruction paraphrase,
      from the episode seed
    - the colours of the three other squares, distinct palette colours other than the target's
    - the block's position, x in [0.03, 0.08] m and y in [-0.04, 0.04] m, and its yaw in [-pi/4, pi/4] rad
    - the square layout: centred on the block at 0.16 m in the directions 120, 160, 200 and 240 degrees,
      turned as a whole by a yaw in [-0.15, 0.15] rad, with the target in a random one of the four places
    - the stick's side (left or right of the block), its grasp point 3.5 cm from the handle end (x in
      [-0.12, -0.05] m, |y| in [0.24, 0.27] m) and its yaw (handle towards the robot, the stick turned 0.05 to
      0.35 rad from straight ahead towards the middle), redrawn until it lies at least 1 cm clear of the
      squares and the block

    **Success Conditions:**
    - the block's centre (xy) lies inside the target square and the block rests on the table
    """

    num_variations = len(PALETTE)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [
            f"use the stick to drag the cube onto the {c} target",
            f"drag the block to the {c} zone with the stick",
            f"pick up the stick and use it to pull the cube onto the {c} target",
            f"grasp the stick and drag the block onto the {c} square",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return COLOR_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.block = build_box_actor(self.scene, "block", [BLOCK_HALF] * 3, BLOCK_COLOR, density=300,
                                     initial_pose=sapien.Pose(p=[0.05, 0.0, BLOCK_HALF]))
        self.stick = build_stick(self.scene)
        self.zones = [build_zone(self.scene, f"zone_{k}", ZONE_HALF, rgba(k)) for k in range(len(ZONE_ANGLES))]
        self.zone_centres = np.zeros((len(ZONE_ANGLES), 2))
        self.zone_yaws = np.zeros(len(ZONE_ANGLES))
        self.zone_colors = list(range(len(ZONE_ANGLES)))
        self.target_zone = 0

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        block = np.array([rng.uniform(0.03, 0.08), rng.uniform(-0.04, 0.04)])
        block_yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        self.zone_yaws = ZONE_ANGLES + rng.uniform(-0.15, 0.15)
        self.zone_centres = block[None] + ZONE_DISTANCE * np.stack([np.cos(self.zone_yaws),
                                                                    np.sin(self.zone_yaws)], -1)
        self.target_zone = int(rng.randint(len(self.zones)))
        others = [i for i in range(len(PALETTE)) if i != self.variation]
        distractors = [int(c) for c in rng.choice(others, len(self.zones) - 1, replace=False)]
        self.zone_colors = distractors[:self.target_zone] + [self.variation] + distractors[self.target_zone:]
        for zone, (x, y), yaw, color in zip(self.zones, self.zone_centres, self.zone_yaws, self.zone_colors,
                                            strict=True):
            zone.set_pose(sapien.Pose(p=[x, y, 0.002], q=yaw_quat(yaw)))
            set_color(zone, rgba(color))
        _at_rest(self.block, [*block, BLOCK_HALF], block_yaw)
        side = 1.0 if rng.rand() < 0.5 else -1.0
        for _ in range(200):
            grip = np.array([rng.uniform(-0.12, -0.05), side * rng.uniform(0.24, 0.27)])
            stick_yaw = -side * rng.uniform(0.05, 0.35)
            if stick_clearance(grip, stick_yaw, self.zone_centres, self.zone_yaws, block) >= MIN_STICK_CLEARANCE:
                break
        else:
            raise RuntimeError("could not place the stick clear of the target squares")
        centre = grip + (STICK_LENGTH / 2 - HANDLE_INSET) * _unit(stick_yaw)
        _at_rest(self.stick, [*centre, STICK_HALF_WIDTH], stick_yaw)

    def _in_zone(self, zone: int) -> bool:
        pos, _ = self.pose_of(self.block)
        offset = pos[:2] - self.zone_centres[zone]
        c, s = np.cos(self.zone_yaws[zone]), np.sin(self.zone_yaws[zone])
        local = np.array([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])
        return bool(np.all(np.abs(local) <= ZONE_HALF))

    def _success(self) -> bool:
        pos, _ = self.pose_of(self.block)
        on_table = abs(pos[2] - BLOCK_HALF) < 0.01
        return on_table and self._in_zone(self.target_zone)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The four squares by colour (their centres), the named one the referent; the block, which the stick
        drags; the stick, which is grasped by its handle: its points are the grasp point and the stretch that
        meets the block (the contact arms the expert chooses from).

        The other squares are declared as other objects, not distractors: they fan out around the block, so
        a stick dragging the block onto the named square lies across its neighbours, and where the hand and
        the stick end cannot tell which square a drag aimed at (the task has no referent accuracy)."""
        objects = {f"{COLOR_NAMES[c]} target": NamedObject([x, y, 0.002], REFERENT if k == self.target_zone else OTHER)
                   for k, (c, (x, y)) in enumerate(zip(self.zone_colors, self.zone_centres, strict=True))}
        objects["block"] = NamedObject(self.pose_of(self.block)[0])
        grip = HANDLE_INSET - STICK_LENGTH / 2  # stick local x of the grasp point
        local = [(grip, 0, 0), *along((grip + CONTACT_ARMS[0], 0, 0), (grip + CONTACT_ARMS[-1], 0, 0), 5)]
        objects["stick"] = NamedObject(world_points(self.stick, local), grasp=self.stick)
        return objects

    # ------------------------------------------------------------- expert
    def _stick_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """(grasp point xy, handle-to-tip axis angle) of the stick now."""
        pos, q = self.pose_of(self.stick)
        axis = quat_to_matrix(q)[:, 0]
        yaw = float(np.arctan2(axis[1], axis[0]))
        return pos[:2] + (HANDLE_INSET - STICK_LENGTH / 2) * _unit(yaw), yaw

    def _drag_plan(self) -> tuple[np.ndarray, float, float, float]:
        """(drag direction d, stick axis angle while dragging, stick offset behind the block, contact arm).

        The stick is held across the drag direction, behind the block, on whichever side (and with
        whichever grasp-to-block distance) keeps the hand's whole path deepest inside the reachable region.
        """
        block, q = self.pose_of(self.block)
        rot = quat_to_matrix(q)
        block_yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        goal = self.zone_centres[self.target_zone]
        d = goal - block[:2]
        length = float(np.linalg.norm(d))
        d /= length
        behind = block_extent(block_yaw, d) + STICK_HALF_WIDTH + BACK_GAP
        travel = length + behind - (BLOCK_HALF + STICK_HALF_WIDTH - OVERSHOOT)
        best = None
        for side in (1.0, -1.0):
            e = side * np.array([-d[1], d[0]])  # handle-to-tip direction of the stick while dragging
            for arm in CONTACT_ARMS:
                start = block[:2] - behind * d - arm * e
                margin = reach_margin(np.stack([start, start + travel * d]))
                if best is None or margin > best[0]:
                    best = (margin, e, arm)
        _, e, arm = best
        return d, float(np.arctan2(e[1], e[0])), behind, arm

    def expert_keyposes(self) -> Iterator[Keypose]:
        grip, stick_yaw = self._stick_frame()
        d, drag_yaw, behind, arm = self._drag_plan()
        turn = _wrap(drag_yaw - stick_yaw)
        # The hand is symmetric under a half turn: take the grasp yaw that keeps the wrist nearest the
        # middle of its range over the whole turn towards the drag.
        centre = wrist_centre_yaw(grip)
        yaw0 = stick_yaw + np.pi * np.round((centre - stick_yaw - turn / 2) / np.pi)
        yield from hops(self.tcp_position(), [*grip, PRE_GRASP_Z], yaw0, yaw0, True)
        yield Keypose([*grip, GRASP_Z], down_quat(yaw0), True)
        yield Keypose([*grip, GRASP_Z], down_quat(yaw0), False)  # pinch the handle
        yield Keypose([*grip, CARRY_Z], down_quat(yaw0), False)  # lift

        # Where the stick actually sits in the hand decides where the hand goes.
        tcp_pos, tcp_q = self.pose_of(self.agent.tcp)
        stick_pos, stick_q = self.pose_of(self.stick)
        tcp_m = pose_to_matrix(tcp_pos, tcp_q)
        rel = np.linalg.inv(tcp_m) @ pose_to_matrix(stick_pos, stick_q)  # stick in the TCP frame
        _, held_yaw = self._stick_frame()
        yaw1 = yaw0 + _wrap(drag_yaw - held_yaw)
        # The stick local x of the point under the TCP, and the stick's lowest corner below the TCP.
        grasp_u = float((np.linalg.inv(rel) @ np.array([0.0, 0.0, 0.0, 1.0]))[0])
        corners = np.array([[sx * STICK_LENGTH / 2, sy * STICK_HALF_WIDTH, sz * STICK_HALF_WIDTH, 1.0]
                            for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        lowest = float(np.min((tcp_m @ rel @ corners.T)[2])) - tcp_pos[2]
        drag_z = DRAG_CLEARANCE - lowest
        contact_rel = (rel @ np.array([grasp_u + arm, 0.0, 0.0, 1.0]))[:3]  # in the TCP frame
        contact_offset = (quat_to_matrix(down_quat(yaw1)) @ contact_rel)[:2]  # world xy, at the drag yaw

        block, _ = self.pose_of(self.block)
        behind_point = block[:2] - behind * d
        start = behind_point - contact_offset
        yield from hops(np.array([*grip, CARRY_Z]), [*start, CARRY_Z], yaw0, yaw1, False)  # over the block's back
        yield Keypose([*start, drag_z], down_quat(yaw1), False)  # lower the stick behind the block
        goal = self.zone_centres[self.target_zone]
        end_line = goal - (BLOCK_HALF + STICK_HALF_WIDTH - OVERSHOOT) * d
        end = start + float(np.dot(end_line - behind_point, d)) * d
        yield Keypose([*end, drag_z], down_quat(yaw1), False)  # drag
        # If the block fell short (the stick slipped in the hand), drag on by what it still lacks.
        block, _ = self.pose_of(self.block)
        shortfall = float(np.dot(goal - block[:2], d))
        if shortfall > 0.012:
            tcp = self.tcp_position()
            yield Keypose([*(tcp[:2] + shortfall * d), drag_z], down_quat(yaw1), False)
        tcp = self.tcp_position()
        yield Keypose(tcp, down_quat(yaw1), True)  # let go of the stick
        yield Keypose([tcp[0], tcp[1], CARRY_Z], down_quat(yaw1), True)  # lift clear


def wrong_outcome(env) -> None:
    """Put the block, at rest, at the centre of a square of another colour than the target."""
    base = env.unwrapped
    wrong = (base.target_zone + 1) % len(base.zones)
    _at_rest(base.block, [*base.zone_centres[wrong], BLOCK_HALF], 0.0)
    hold = base.agent.robot.get_qpos()[0, :7].cpu().numpy()
    for _ in range(5):
        env.step(np.concatenate([hold, [1.0]]).astype(np.float32))
