"""RLB-PutItemInDrawer-v1: open the named drawer of a cabinet and put the block lying on the cabinet into it."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import build_box_actor, yaw_quat
from maniskill_dda.tasks.common.cabinet import (
    DRAWER_NAMES,
    GEOM,
    build_cabinet,
    choose_handle_pitch,
    drawer_link,
    drawer_objects,
    drawer_qpos,
    drawer_to_world,
    handle_grasp_frame,
    handle_grasp_quat,
    in_tray,
    place_cabinet,
    tray_interior,
    world_to_drawer,
)
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject
from maniskill_dda.tasks.common.palette import COLOR_NAMES, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import pitched_down_quat
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_slerp, quat_to_matrix

BLOCK_HALF = 0.02
BLOCK_COLOR = rgba(COLOR_NAMES.index("red"))
# The cabinet stands a little nearer the robot than in RLB-OpenDrawer-v1: its top (0.46 m) is barely in reach.
FRONT_X = (0.15, 0.19)
CABINET_Y = (-0.12, 0.12)
CABINET_YAW = (-0.3, 0.3)
# Block centre on the top panel, in the cabinet frame measured from the front face's centre.
BLOCK_INSET = (0.03, 0.06)
BLOCK_LATERAL = (-0.10, 0.10)
MAX_BLOCK_REACH = 0.88  # horizontal distance from the robot base: further, the arm cannot lift the block

STANDOFF = 0.10  # handle pre-grasp distance (as in RLB-OpenDrawer-v1)
PULL = 0.21  # of the 0.25 m travel: the drawer ends ~0.2 m open
PICK_PITCHES = (1.2, 1.0, 1.4, 0.8)  # tilt of the approach from vertical, away from the robot
PLACE_PITCHES = (0.0, 0.2, 0.4)
PRE_GRASP = 0.07  # along the approach, before the block
GRASP_ABOVE_CENTRE = 0.004  # keeps the fingertips off the top panel
LIFT = 0.06  # carrying height above the grasp
CLEAR_Z = 0.56  # TCP height in front of the cabinet before moving over its top
CLEAR_BACK = 0.24  # how far in front of the cabinet that point is: about above the pulled handle
# Home poses: (distance back from the retreat, height, approach pitch from vertical), see _home_candidates.
HOMES = ((0.03, 0.45, 0.5), (0.08, 0.30, 0.0), (0.05, 0.40, 0.0), (0.0, 0.50, 0.0))
PLACE_X = 0.08  # block centre in the drawer frame (from the front panel) when placed
PLACE_Y = 0.06  # at most this far off the tray's centre line
DROP = 0.008  # gap between the block's lowest corner and the tray floor when released
RETREAT_UP = 0.08
SCREW_MAX_DISTANCE = 0.25
IK_STEP = 0.03
# Bounding boxes (low, high corners in the link frame) of the collision meshes of ManiSkill's Panda, and a
# margin added to each: the forearm and wrist pass closest to the open drawers, where the executor's screw
# motions stray most from the replayed lines.
ARM_BOXES = {
    "panda_link3": ((-0.055, -0.055, -0.121), (0.138, 0.111, 0.055), 0.0),
    "panda_link4": ((-0.138, -0.055, -0.055), (0.055, 0.124, 0.111), 0.0),
    "panda_link5": ((-0.055, -0.055, -0.265), (0.055, 0.13, 0.052), 0.01),
    "panda_link6": ((-0.048, -0.051, -0.044), (0.132, 0.082, 0.056), 0.01),
    "panda_link7": ((-0.044, -0.044, 0.052), (0.081, 0.081, 0.107), 0.005),
    "panda_hand": ((-0.032, -0.104, -0.026), (0.032, 0.1, 0.066), 0.0),
    "panda_leftfinger": ((-0.011, 0.0, 0.0), (0.011, 0.026, 0.0545), 0.0),
    "panda_rightfinger": ((-0.011, -0.026, 0.0), (0.011, 0.0, 0.0545), 0.0),
}


def approach_of(quat: np.ndarray) -> np.ndarray:
    """The approach direction (TCP z axis) of a TCP orientation."""
    return quat_to_matrix(quat)[:, 2]



def boxes_overlap(ca, ra, ha, cb, rb, hb) -> np.ndarray:
    """(N, M) whether each of N oriented boxes overlaps each of M others (separating-axis test).

    A box is a centre (3,), a rotation (3, 3) whose columns are its axes, and half sizes (3,).
    """
    rot = np.einsum("nki,mkj->nmij", ra, rb)  # box b's axes in box a's frame
    t = np.einsum("nki,nmk->nmi", ra, cb[None] - ca[:, None])
    absr = np.abs(rot) + 1e-9
    ha, hb = ha[:, None], hb[None]
    sep = np.any(np.abs(t) > ha + np.einsum("nmij,nmj->nmi", absr, np.broadcast_to(hb, t.shape)), axis=-1)
    tb = np.einsum("nmij,nmi->nmj", rot, t)
    sep |= np.any(np.abs(tb) > np.einsum("nmij,nmi->nmj", absr, np.broadcast_to(ha, t.shape)) + hb, axis=-1)
    for i in range(3):
        i1, i2 = (i + 1) % 3, (i + 2) % 3
        for j in range(3):
            j1, j2 = (j + 1) % 3, (j + 2) % 3
            r_a = ha[..., i1] * absr[..., i2, j] + ha[..., i2] * absr[..., i1, j]
            r_b = hb[..., j1] * absr[..., i, j2] + hb[..., j2] * absr[..., i, j1]
            sep |= np.abs(t[..., i2] * rot[..., i1, j] - t[..., i1] * rot[..., i2, j]) > r_a + r_b
    return ~sep


class ArmReplay:
    """Replays the executor's moves by IK, with a box model of the arm checked against boxes (the cabinet).

    The executor plans against the robot alone; this is how the expert keeps the arm off the cabinet. A move
    is replayed as the executor runs it: a straight TCP line (screw or IK along the line) if it is at most
    SCREW_MAX_DISTANCE long, else a straight joint line to the IK goal nearest the current joints (or the
    TCP line when there is no goal). The path must also be clear of the boxes.
    """

    def __init__(self, kinematics, boxes: list[tuple[np.ndarray, np.ndarray, np.ndarray]]) -> None:
        self.ik = kinematics
        centres, rots, halves = zip(*boxes, strict=True)
        self.obstacles = np.array(centres), np.array(rots), np.array(halves)
        planner = kinematics.planner
        self.model = planner.pinocchio_model
        self.links = [planner.link_name_2_idx[name] for name in ARM_BOXES]
        low, high, margin = (np.array(v, dtype=np.float64) for v in zip(*ARM_BOXES.values(), strict=True))
        self.box_centre, self.box_half = (low + high) / 2, (high - low) / 2 + margin[:, None]
        self.base = np.array(ROBOT_BASE)

    def arm_boxes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centres (world), rotations and half sizes of the arm's link boxes at joints `q`."""
        self.model.compute_forward_kinematics(np.asarray(q, dtype=np.float64))
        poses = np.array([self.model.get_link_pose(i) for i in self.links])
        rots = quat_to_matrix(poses[:, 3:])
        return poses[:, :3] + self.base + np.einsum("nij,nj->ni", rots, self.box_centre), rots, self.box_half

    def clear(self, q: np.ndarray) -> bool:
        """Whether no link box at joints `q` overlaps an obstacle box (separating-axis test)."""
        return not np.any(boxes_overlap(*self.arm_boxes(q), *self.obstacles))

    def _line(self, q: np.ndarray, pose: tuple, kp: Keypose) -> list[np.ndarray] | None:
        pos, quat = pose
        n = max(1, int(np.ceil(np.linalg.norm(kp.position - pos) / IK_STEP)))
        ts = np.arange(1, n + 1) / n
        path = []
        for p, qt in zip(pos + ts[:, None] * (kp.position - pos), quat_slerp(quat, kp.quat, ts), strict=True):
            nxt = self.ik.solve(np.concatenate([p, qt]), q, restarts=False)
            if nxt is None or np.abs(nxt[:7] - q[:7]).max() > 0.3:  # a jump is a branch switch
                return None
            q = nxt
            path.append(q)
        return path

    def _joint_line(self, q: np.ndarray, kp: Keypose) -> list[np.ndarray] | None:
        goal = self.ik.solve(kp.pose7(), q)
        if goal is None:
            return None
        n = max(2, int(np.ceil(np.abs(goal[:7] - q[:7]).max() / 0.05)) + 1)
        return list(q + np.linspace(0.0, 1.0, n)[1:, None] * (goal - q))

    def move(self, q: np.ndarray, pose: tuple, kp: Keypose, fallback: bool = False) -> np.ndarray | None:
        """Joints after the executor's move from `pose` (at joints `q`) to `kp`, or None (infeasible or a hit).

        A short move must be a straight line unless `fallback`: then, as in the executor, a joint line when
        there is no straight one (which depends on the exact joints: only the next move is replayed exactly).
        """
        if np.linalg.norm(kp.position - pose[0]) <= SCREW_MAX_DISTANCE:
            path = self._line(q, pose, kp) or (self._joint_line(q, kp) if fallback else None)
        else:
            path = self._joint_line(q, kp) or self._line(q, pose, kp)
        if path is None or not all(self.clear(p) for p in path):
            return None
        return path[-1]

    def follow(self, q: np.ndarray, pose: tuple, keyposes: list[Keypose]) -> np.ndarray | None:
        """Joints after the moves to `keyposes` in turn, or None if one fails."""
        for kp in keyposes:
            q = self.move(q, pose, kp)
            if q is None:
                return None
            pose = (kp.position, kp.quat)
        return q


def cabinet_boxes(cabinet, g=GEOM) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(centre, rotation, half size) in the world of the boxes the arm must keep off: the cabinet's body,
    the drawer fronts, handles and the walls of open trays."""
    cab_pos, cab_quat = RLBenchMirrorEnv.pose_of(cabinet)
    rot = quat_to_matrix(cab_quat)
    boxes = [(cab_pos + rot @ np.array([0.0, 0.0, g.height / 2]), rot, np.array([g.depth, g.width, g.height]) / 2)]
    parts = [
        (np.array([0.0, 0.0, 0.0]), np.array([0.008, g.inner_width / 2, g.slot / 2])),  # front panel
        (np.array([-g.handle_reach / 2, 0.0, 0.0]), np.array([g.handle_reach / 2 + 0.009, 0.065, 0.009])),
    ]
    for s in (-1, 1):  # side walls of the tray, a floor-high box each
        parts.append((np.array([g.tray_depth / 2, s * (g.inner_width / 2 - 0.004), -0.01]),
                      np.array([g.tray_depth / 2, 0.004, g.tray_height / 2 - 0.01])))
    for d in range(len(DRAWER_NAMES)):
        link_pos, link_quat = RLBenchMirrorEnv.pose_of(drawer_link(cabinet, d))
        link_rot = quat_to_matrix(link_quat)
        boxes += [(link_pos + link_rot @ c, link_rot, h) for c, h in parts]
    return boxes


def lowest_corner(rotation: np.ndarray, half: float) -> float:
    """How far below its centre the lowest corner of a cube of half size `half` lies, at this orientation."""
    return float(half * np.abs(rotation[2]).sum())


@register_task("RLB-PutItemInDrawer-v1")
class PutItemInDrawerEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A cabinet with three closed drawers (top, middle, bottom) stands on the table and a block lies on
    its top. The robot must open the named drawer, pick up the block and put it inside that drawer.

    **Randomizations:**
    - the variation (target drawer) and the instruction paraphrase, from the episode seed
    - the cabinet's position, x in [0.15, 0.19] m (front face) and y in [-0.12, 0.12] m, and its yaw in
      [-0.3, 0.3] rad
    - the block's position on the cabinet top, 0.03 to 0.06 m behind the front face and within 0.1 m of
      the cabinet's centre line sideways, and its yaw (cabinet and block are drawn again in the rare case
      that the block lies over 0.88 m, horizontally, from the robot base)

    **Success Conditions:**
    - the block's centre lies inside the target drawer's tray (between its front panel, back wall and side
      walls, below the top of the walls), in the drawer's frame; the drawer may be open
    """

    num_variations = 3

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        d = DRAWER_NAMES[variation]
        return [
            f"put the item in the {d} drawer",
            f"put the block away in the {d} drawer",
            f"open the {d} drawer and place the block inside of it",
            f"leave the block in the {d} drawer",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return DRAWER_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.cabinet = build_cabinet(self.scene)
        self.block = build_box_actor(self.scene, "block", [BLOCK_HALF] * 3, BLOCK_COLOR,
                                     initial_pose=sapien.Pose(p=[0.3, 0.0, GEOM.height + BLOCK_HALF]))

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        for _ in range(1000):
            front = np.array([rng.uniform(*FRONT_X), rng.uniform(*CABINET_Y)])
            yaw = rng.uniform(*CABINET_YAW)
            forward, across = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
            xy = front + rng.uniform(*BLOCK_INSET) * forward + rng.uniform(*BLOCK_LATERAL) * across
            block_yaw = yaw + rng.uniform(-np.pi / 4, np.pi / 4)
            if np.linalg.norm(xy - np.array(ROBOT_BASE[:2])) <= MAX_BLOCK_REACH:
                break
        else:
            raise RuntimeError("could not place the block within reach")
        # The sampled x is the cabinet front; the articulation origin is the footprint centre.
        centre = front + GEOM.depth / 2 * forward
        place_cabinet(self.cabinet, centre[0], centre[1], yaw)
        self._place_block(np.array([*xy, GEOM.height + BLOCK_HALF]), block_yaw)

    def _place_block(self, position: np.ndarray, yaw: float) -> None:
        self.block.set_pose(sapien.Pose(p=list(position), q=yaw_quat(yaw)))
        self.block.set_linear_velocity(torch.zeros((1, 3)))
        self.block.set_angular_velocity(torch.zeros((1, 3)))

    def _block_in(self, drawer: int) -> bool:
        return in_tray(self.cabinet, drawer, self.pose_of(self.block)[0])

    def _success(self) -> bool:
        return self._block_in(self.variation)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three drawers (each its handle and its tray), the named one the referent (`drawer_objects`); the
        block, which is grasped and put in the named drawer's tray."""
        objects = drawer_objects(self.cabinet, self.variation)
        objects["block"] = NamedObject(self.pose_of(self.block)[0], grasp=self.block)
        return objects

    # ------------------------------------------------------------- expert
    def _pick_candidates(self, block_pos: np.ndarray, block_quat: np.ndarray) -> list[np.ndarray]:
        """Grasp orientations for the block, best first: tilted away from the robot across a pair of faces."""
        radial = block_pos[:2] - np.array(ROBOT_BASE[:2])
        normals = [quat_to_matrix(block_quat)[:2, k] * s for k in (0, 1) for s in (1, -1)]
        normals.sort(key=lambda n: -float(np.dot(n, radial)) / np.linalg.norm(n))
        return [pitched_down_quat(n, p, flip) for n in normals[:2] for p in PICK_PITCHES for flip in (False, True)]

    def _place_candidates(self, inward: np.ndarray, pick_quat: np.ndarray) -> list[np.ndarray]:
        """Place orientations, tilted along the drawer's rail; the wrist turn from the grasp smallest first."""
        return [q for p in PLACE_PITCHES
                for q in sorted((pitched_down_quat(inward, p, flip) for flip in (False, True)),
                                key=lambda q: float(quat_angle(q, pick_quat)))]

    def _grasp_path(self, block_pos: np.ndarray, quat: np.ndarray, start: tuple) -> list[Keypose]:
        """From `start` (position, orientation) in front of the cabinet: over its top to the pre-grasp, the grasp."""
        grasp = block_pos + np.array([0.0, 0.0, GRASP_ABOVE_CENTRE])
        pre = grasp - PRE_GRASP * approach_of(quat)
        return [*straight_hops(start[0], pre, start[1], quat, True), Keypose(grasp, quat, False)]

    @staticmethod
    def _home_candidates(tcp: tuple, inward: np.ndarray) -> list[Keypose]:
        """Poses in front of the cabinet, near the retreat, that the arm reaches only in its usual posture.

        Pulling a drawer so near the robot takes a flipped wrist; the executor can reach such a pose only
        by a straight joint line, which turns the wrist back before the arm reaches over the cabinet.
        """
        back = np.array([-inward[0], -inward[1], 0.0])
        return [Keypose(np.array([*(tcp[0] + b * back)[:2], z]), pitched_down_quat(inward, pitch), True)
                for b, z, pitch in HOMES]

    def _place_path(self, target: np.ndarray, offset_tcp: np.ndarray, rel_rot: np.ndarray, quat: np.ndarray,
                    grasp: tuple) -> list[Keypose]:
        """Keyposes from the grasped block (TCP pose `grasp`) to the release over the tray and the retreat above.

        `offset_tcp` is the block centre in the TCP frame and `rel_rot` its orientation in it. The block
        rises while drawn back over the cabinet's front edge, then goes down into the tray.
        """
        rot = quat_to_matrix(quat)
        centre = target + np.array([0.0, 0.0, lowest_corner(rot @ rel_rot, BLOCK_HALF) + DROP])
        release = centre - rot @ offset_tcp
        above = np.array([release[0], release[1], grasp[0][2] + LIFT])
        # Turn the hand on the way down: at the carrying height the place orientation is out of reach.
        path = straight_hops(grasp[0], above, grasp[1], grasp[1], False)
        path += straight_hops(above, release, grasp[1], quat, False)
        path[-1].gripper_open = True
        path.append(Keypose(release + np.array([0.0, 0.0, RETREAT_UP]), quat, True))
        return path

    def _tray_target(self, drawer: int, block_pos: np.ndarray) -> np.ndarray:
        """World point on the tray floor under the place spot: in the exposed part of the open drawer's tray,
        across the drawer from about where the block lies."""
        low, _ = tray_interior()
        x = max(min(PLACE_X, drawer_qpos(self.cabinet, drawer) - 0.12), low[0] + 0.04)
        y = np.clip(world_to_drawer(self.cabinet, drawer, block_pos)[1], -PLACE_Y, PLACE_Y)
        return drawer_to_world(self.cabinet, drawer, np.array([x, y, low[2]]))

    def _tcp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.pose_of(self.agent.tcp)

    def expert_keyposes(self) -> Iterator[Keypose]:
        d = self.variation
        handle, inward = handle_grasp_frame(self.cabinet, d)
        pitch = choose_handle_pitch(handle, inward, STANDOFF, PULL, self.kinematics, self.joint_state)
        q = handle_grasp_quat(handle, inward, pitch)
        yield Keypose(handle - STANDOFF * inward, q, True)  # pre-grasp, in front of the handle
        yield Keypose(handle, q, False)  # grasp
        yield Keypose(handle - PULL * inward, q, False)  # pull along the rail
        yield Keypose(handle - PULL * inward, q, True)  # release
        yield Keypose(handle - (PULL + 0.06) * inward + np.array([0.0, 0.0, 0.03]), q, True)  # retreat

        block_pos, block_quat = self.pose_of(self.block)
        cab_pos, cab_quat = self.pose_of(self.cabinet)
        front = cab_pos - GEOM.depth / 2 * quat_to_matrix(cab_quat)[:, 0]
        clear = np.array([*(front - CLEAR_BACK * inward)[:2], CLEAR_Z])
        tcp = self._tcp_pose()
        path, place_quat = self._choose(block_pos, block_quat, tcp, clear, self._tray_target(d, block_pos), inward)
        yield from path
        # Place by where the block actually sits in the hand, and where the drawer actually is.
        target = self._tray_target(d, block_pos)
        grasp = self._tcp_pose()
        block_pos, block_quat = self.pose_of(self.block)
        tcp_rot = quat_to_matrix(grasp[1])
        offset = tcp_rot.T @ (block_pos - grasp[0])
        rel_rot = tcp_rot.T @ quat_to_matrix(block_quat)
        if self.kinematics is not None:  # choose again, from where the arm and the drawer actually are
            arm = ArmReplay(self.kinematics, cabinet_boxes(self.cabinet))
            again = self._choose_place(arm, self.joint_state(), grasp, target, inward, offset, rel_rot)
            place_quat = place_quat if again is None else again
        yield from self._place_path(target, offset, rel_rot, place_quat, grasp)

    def _choose(self, block_pos, block_quat, tcp, clear, target, inward) -> tuple[list[Keypose], np.ndarray]:
        """The keyposes from the retreat to the grasp, and the place orientation, such that the arm can follow
        the whole path to the release clear of the cabinet (replayed by IK); or first guesses.

        Tried in turn: via a pose where the arm is back in its usual posture (see `_home_candidates`), then
        from the retreat itself; from there straight to the block, or first up to the clear point (in
        hops or, from the retreat, in one long move).
        """
        picks = self._pick_candidates(block_pos, block_quat)
        up = straight_hops(tcp[0], clear, tcp[1], picks[0], True)
        first = up + self._grasp_path(block_pos, picks[0], (clear, picks[0]))
        if self.kinematics is None:
            return first, self._place_candidates(inward, picks[0])[0]
        arm = ArmReplay(self.kinematics, cabinet_boxes(self.cabinet))

        def starts():
            for home in self._home_candidates(tcp, inward):
                q = arm.move(self.joint_state(), tcp, home, fallback=True)
                if q is not None and np.all(np.abs(q[[0, 2, 4]]) < 1.2):  # shoulder, upper arm, wrist unturned
                    yield [home], q, (home.position, home.quat)
            yield [], self.joint_state(), tcp

        for prefix, q_start, start in starts():
            for pick_quat in picks:
                ways = [[], straight_hops(start[0], clear, start[1], pick_quat, True)]
                if not prefix:
                    ways.append([Keypose(clear, pick_quat, True)])
                for way in ways:
                    via = (way[-1].position, pick_quat) if way else start
                    path = prefix + way + self._grasp_path(block_pos, pick_quat, via)
                    q = arm.follow(q_start, start, path[len(prefix):])
                    if q is None:
                        continue
                    rot = quat_to_matrix(pick_quat)
                    # Nominal grasp: the block level, GRASP_ABOVE_CENTRE below the TCP.
                    offset = rot.T @ (block_pos - path[-1].position)
                    place_quat = self._choose_place(arm, q, (path[-1].position, pick_quat), target, inward, offset,
                                                    rot.T @ quat_to_matrix(block_quat))
                    if place_quat is not None:
                        return path, place_quat
        return first, self._place_candidates(inward, picks[0])[0]

    def _choose_place(self, arm: ArmReplay, q: np.ndarray, grasp: tuple, target: np.ndarray, inward: np.ndarray,
                      offset: np.ndarray, rel_rot: np.ndarray) -> np.ndarray | None:
        """The first place orientation whose path from the grasp (at joints `q`) the arm can follow."""
        for place_quat in self._place_candidates(inward, grasp[1]):
            place = self._place_path(target, offset, rel_rot, place_quat, grasp)
            if arm.follow(q, grasp, place) is not None:
                return place_quat
        return None


def wrong_outcome(env) -> None:
    """Open a drawer other than the target one a little and put the block inside its tray, at rest.

    (Opened further, the top and middle drawers would run into the arm at its rest pose.)
    """
    base = env.unwrapped
    wrong = (base.variation + 1) % base.num_variations
    qpos = np.zeros(3, dtype=np.float32)
    qpos[wrong] = 0.06
    base.cabinet.set_qpos(qpos[None])
    base.cabinet.set_qvel(np.zeros((1, 3), dtype=np.float32))
    low, _ = tray_interior()
    spot = drawer_to_world(base.cabinet, wrong, np.array([0.15, 0.0, low[2] + BLOCK_HALF + 0.002]))
    inward = quat_to_matrix(base.pose_of(base.cabinet)[1])[:, 0]
    base._place_block(spot, float(np.arctan2(inward[1], inward[0])))
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
