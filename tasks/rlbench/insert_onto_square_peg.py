"""RLB-InsertOntoSquarePeg-v1: put the square ring on the peg of the named colour (RLBench's
insert_onto_square_peg, "put the ring on the <colour> spoke")."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_box, build_box_actor, set_color, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import down_quat, place_block, wrap_angle, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_multiply, quat_to_matrix

# Pegs: three square posts in a row on a base plate. Plate frame: origin on the table under the plate centre,
# the pegs along local y.
PEG_HALF = 0.017  # half the side of a peg's square section
PEG_HEIGHT = 0.06  # above the plate top
PEG_SPACING = 0.12
PLATE_HALF = (0.04, 0.17, 0.006)
PLATE_TOP = 2 * PLATE_HALF[2]
PEG_TOP = PLATE_TOP + PEG_HEIGHT
PLATE_COLOR = (0.55, 0.42, 0.3)

# The ring: a square frame of four bars. Ring frame: origin at its centre, the hole's sides along local x and y.
HOLE_HALF = PEG_HALF + 0.003  # 3 mm of clearance on every side of the peg
BAR_HALF = 0.0075  # half a bar's width
BAR_CENTRE = HOLE_HALF + BAR_HALF  # from the ring centre to a bar's centre line
RING_OUTER_HALF = HOLE_HALF + 2 * BAR_HALF
RING_HALF_THICKNESS = 0.012
RING_COLOR = (0.88, 0.78, 0.6)

XY_LOW, XY_HIGH = (-0.15, -0.25), (0.14, 0.25)
PLATE_X, PLATE_Y = (-0.06, 0.08), (-0.12, 0.12)
MAX_REACH = 0.74  # horizontal distance from the robot base of every peg and of the ring
# Ring centre to any peg: the open fingers and the hand, whose bottom is below the peg tops at the grasp, stay off
# the pegs.
RING_PEG_CLEARANCE = 0.14
RING_PLATE_CLEARANCE = 0.07  # ring centre to the plate's edge

ENGAGED_TOL = PEG_HEIGHT / 2  # ring bottom at most this far above the plate top
TILT_TOL = np.deg2rad(20.0)

# Grasp: the fingers pinch one bar across its width. Open, they are 8 cm apart, wider than the ring, so the TCP
# goes down beside the bar's centre line, outward, to bring the inner finger down in the hole; closing pulls the
# ring under the TCP.
GRASP_SHIFT = 0.018
GRASP_BELOW_TOP = 0.002  # TCP below the ring top: the pads (9.5 mm below the TCP) hold its upper half
# Half extents (TCP x, TCP y) of the hand's body, with a 1 cm margin, for keeping it off the pegs at the grasp.
HAND_FOOTPRINT = np.array([0.042, 0.114])
PRE_GRASP = 0.07
CARRY_RING_CLEARANCE = 0.025  # ring bottom above the peg tops while carrying
PRE_INSERT_CLEARANCE = 0.008  # ring bottom above the peg top before it is lowered on
# The ring bottom goes this far below the peg top before the gripper opens: the ring is on the peg, and the
# fingertips (inside the ring's hole, over the peg) are still above the peg top.
INSERT_DEPTH = 0.006
RETREAT = 0.08


def peg_offsets() -> np.ndarray:
    """(3, 2) xy of the pegs in the plate frame."""
    return np.array([[0.0, (i - 1) * PEG_SPACING] for i in range(3)])


def sample_layout(rng: np.random.RandomState, max_tries: int = 2000) -> tuple[np.ndarray, float, np.ndarray]:
    """(plate xy, plate yaw, ring xy): every peg and the ring in reach, the ring clear of the plate and the pegs."""
    base = np.array(ROBOT_BASE[:2])
    for _ in range(max_tries):
        plate = rng.uniform([PLATE_X[0], PLATE_Y[0]], [PLATE_X[1], PLATE_Y[1]])
        yaw = rng.uniform(-np.pi / 2, np.pi / 2)
        ring = rng.uniform(XY_LOW, XY_HIGH)
        rot = quat_to_matrix(yaw_quat(yaw))[:2, :2]
        pegs = plate + peg_offsets() @ rot.T
        local = rot.T @ (ring - plate)
        outside = np.maximum(np.abs(local) - np.array(PLATE_HALF[:2]), 0.0)
        if (np.all(np.linalg.norm(pegs - base, axis=1) <= MAX_REACH) and np.linalg.norm(ring - base) <= MAX_REACH
                and np.min(np.linalg.norm(pegs - ring, axis=1)) >= RING_PEG_CLEARANCE
                and np.linalg.norm(outside) >= RING_PLATE_CLEARANCE):
            return plate, float(yaw), ring
    raise RuntimeError("could not place the pegs and the ring")


def build_ring(scene, name: str = "ring"):
    """The square ring (dynamic): four bars around a square hole, lying flat (origin at its centre)."""
    b = scene.create_actor_builder()
    t = RING_HALF_THICKNESS
    for s in (-1.0, 1.0):
        add_box(b, [RING_OUTER_HALF, BAR_HALF, t], RING_COLOR, pose=sapien.Pose(p=[0.0, s * BAR_CENTRE, 0.0]),
                density=300)
        add_box(b, [BAR_HALF, HOLE_HALF, t], RING_COLOR, pose=sapien.Pose(p=[s * BAR_CENTRE, 0.0, 0.0]),
                density=300)
    b.initial_pose = sapien.Pose(p=[-0.1, 0.2, t])
    return b.build(name=name)


def nearest_quarter_turn(yaw: float, reference: float) -> float:
    """Of the yaws `yaw + k * pi/2` (a square's symmetries) the one nearest `reference`."""
    return reference + wrap_angle(yaw - reference) - (np.pi / 2) * np.round(wrap_angle(yaw - reference) / (np.pi / 2))


@register_task("RLB-InsertOntoSquarePeg-v1")
class InsertOntoSquarePegEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Three square pegs of different colours stand in a row on a base plate, and a square ring (a square frame)
    lies flat on the table. The robot must pick the ring up by one of its sides and lower it over the peg of
    the named colour, so that the peg passes through the ring's square hole.

    **Randomizations:**
    - the variation (target peg colour, one of the 20 palette colours) and the instruction paraphrase, from the
      episode seed
    - the colours of the other two pegs, two different palette colours other than the target's
    - which of the three pegs is the target
    - the plate's position, x in [-0.06, 0.08] m and y in [-0.12, 0.12] m, and yaw in [-pi/2, pi/2]
    - the ring's position, x in [-0.15, 0.14] m and y in [-0.25, 0.25] m, at least 0.14 m from every peg and
      0.07 m from the plate's edge, and its yaw; every peg and the ring lie within 0.74 m of the robot base

    **Success Conditions:**
    - the target peg's axis passes through the ring's hole (it lies inside the hole's 4.0 cm square, in the
      ring's frame), the ring's bottom is at most 3 cm (half the peg's 6 cm height) above the plate top, and the
      ring is tilted by less than 20 degrees. The hole leaves 3 mm of clearance on every side of the 3.4 cm
      peg, so a ring that far down the peg is within 3 mm of its axis and within about 10 degrees of its yaw.
      Whether the gripper still holds the ring is not tested. RLBench's test is a proximity sensor on the
      target spoke that must detect the ring; its ring and spoke dimensions are not reproduced: the 3 mm
      clearance is this task's choice of a tight fit, which needs the ring aligned in yaw and centred to within
      millimetres before it goes on.
    """

    num_variations = len(PALETTE)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [
            f"put the ring on the {c} spoke",
            f"slide the ring onto the {c} colored spoke",
            f"place the ring onto the {c} spoke",
            f"pick up the square ring and put it over the {c} peg",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return COLOR_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.plate = build_box_actor(self.scene, "peg_plate", list(PLATE_HALF), PLATE_COLOR, kind="kinematic",
                                     initial_pose=sapien.Pose(p=[0.05, 0.0, PLATE_HALF[2]]))
        self.pegs = [
            build_box_actor(self.scene, f"peg_{i}", [PEG_HALF, PEG_HALF, PEG_HEIGHT / 2], rgba(i), kind="kinematic",
                            initial_pose=sapien.Pose(p=[0.05, (i - 1) * PEG_SPACING, PLATE_TOP + PEG_HEIGHT / 2]))
            for i in range(3)
        ]
        self.ring = build_ring(self.scene)
        self.target_index = 0
        self.peg_colors = [0, 1, 2]

    @property
    def target_peg(self):
        """The peg of the instructed colour."""
        return self.pegs[self.target_index]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        self.target_index = int(rng.randint(3))
        others = [i for i in range(len(PALETTE)) if i != self.variation]
        distractors = [int(others[i]) for i in rng.choice(len(others), size=2, replace=False)]
        self.peg_colors = distractors[: self.target_index] + [self.variation] + distractors[self.target_index:]
        for peg, color in zip(self.pegs, self.peg_colors, strict=True):
            set_color(peg, rgba(color))
        plate, yaw, ring = sample_layout(rng)
        q = yaw_quat(yaw)
        self.plate.set_pose(sapien.Pose(p=[plate[0], plate[1], PLATE_HALF[2]], q=q))
        rot = quat_to_matrix(q)[:2, :2]
        for peg, off in zip(self.pegs, peg_offsets(), strict=True):
            x, y = plate + rot @ off
            peg.set_pose(sapien.Pose(p=[x, y, PLATE_TOP + PEG_HEIGHT / 2], q=q))
        place_block(self.ring, np.array([ring[0], ring[1], RING_HALF_THICKNESS]), rng.uniform(-np.pi, np.pi))

    # ------------------------------------------------------------- success
    def ring_on(self, peg) -> bool:
        """Whether the ring is down around `peg`: the peg's axis in its hole, low enough and nearly flat."""
        ring_pos, ring_quat = self.pose_of(self.ring)
        peg_pos, _ = self.pose_of(peg)
        rot = quat_to_matrix(ring_quat)
        axis_in_ring = rot.T @ (np.array([peg_pos[0], peg_pos[1], ring_pos[2]]) - ring_pos)
        tilt = np.arccos(np.clip(rot[2, 2], -1.0, 1.0))
        low = ring_pos[2] - RING_HALF_THICKNESS <= PLATE_TOP + ENGAGED_TOL
        return bool(np.all(np.abs(axis_in_ring[:2]) < HOLE_HALF) and low and tilt <= TILT_TOL)

    def _success(self) -> bool:
        return self.ring_on(self.target_peg)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three pegs by colour (their tops), the named one the referent; the ring (the middles of its four
        bars), which is grasped by a bar and lowered over it."""
        pegs = {f"{COLOR_NAMES[c]} peg": world_points(peg, [(0, 0, PEG_HEIGHT / 2)])
                for peg, c in zip(self.pegs, self.peg_colors, strict=True)}
        objects = choices(pegs, f"{COLOR_NAMES[self.variation]} peg")
        bars = [(s * BAR_CENTRE, 0, 0) for s in (-1, 1)] + [(0, s * BAR_CENTRE, 0) for s in (-1, 1)]
        objects["ring"] = NamedObject(world_points(self.ring, bars), grasp=self.ring)
        return objects

    # ------------------------------------------------------------- expert
    def _ring_goal_tcp(self, quat: np.ndarray, ring_bottom: float) -> tuple[np.ndarray, np.ndarray]:
        """TCP (position, wxyz) that puts the held ring over the target peg, aligned with it, at `ring_bottom`.

        Uses where the ring sits in the hand now; the hand only turns about the vertical.
        """
        ring_pos, ring_quat = self.pose_of(self.ring)
        tcp = self.tcp_position()
        peg_pos, peg_quat = self.pose_of(self.target_peg)
        ring_yaw = yaw_of(ring_quat)
        turn = nearest_quarter_turn(yaw_of(peg_quat), ring_yaw) - ring_yaw
        rot = quat_to_matrix(yaw_quat(turn))
        goal = np.array([peg_pos[0], peg_pos[1], ring_bottom + RING_HALF_THICKNESS])
        return goal + rot @ (tcp - ring_pos), quat_multiply(yaw_quat(turn), quat)

    def _grasp(self) -> tuple[np.ndarray, float]:
        """(TCP position, hand yaw) of the grasp on one of the ring's four bars.

        Each bar is pinched by the hand yaw nearest the rest pose's that closes the fingers across it. The hand's
        bottom is below the peg tops at the grasp, so bars that would put the hand over a peg are avoided; of the
        others the one with the least turn of the hand wins, and of two such the one nearer the robot.
        """
        ring_pos, ring_quat = self.pose_of(self.ring)
        ring_yaw = yaw_of(ring_quat)
        pegs = np.array([self.pose_of(peg)[0][:2] for peg in self.pegs])
        options = []
        for k in range(4):
            a = ring_yaw + k * np.pi / 2
            across = np.array([np.cos(a), np.sin(a)])  # the bar's outward normal: the fingers close along it
            # TCP y is (sin yaw, -cos yaw): of the two yaws that put it along `across` take the nearer to 0.
            hand_yaw = wrap_angle(a + np.pi / 2)
            if abs(hand_yaw) > np.pi / 2:
                hand_yaw = wrap_angle(hand_yaw + np.pi)
            tcp = ring_pos[:2] + (BAR_CENTRE + GRASP_SHIFT) * across
            frame = np.array([[np.cos(hand_yaw), np.sin(hand_yaw)], [np.sin(hand_yaw), -np.cos(hand_yaw)]])
            local = np.abs((pegs - tcp) @ frame.T)
            over_peg = np.any(np.all(local < HAND_FOOTPRINT + PEG_HALF * np.sqrt(2), axis=1))
            reach = float(np.linalg.norm(tcp - np.array(ROBOT_BASE[:2])))
            options.append((bool(over_peg), round(abs(hand_yaw), 6), reach, tcp, hand_yaw))
        *_, tcp, hand_yaw = min(options, key=lambda o: o[:3])
        top = ring_pos[2] + RING_HALF_THICKNESS
        return np.array([tcp[0], tcp[1], top - GRASP_BELOW_TOP]), hand_yaw

    def expert_keyposes(self) -> Iterator[Keypose]:
        grasp, hand_yaw = self._grasp()
        quat = down_quat(hand_yaw)
        top = self.pose_of(self.ring)[0][2] + RING_HALF_THICKNESS
        yield from straight_hops(self.tcp_position(), grasp + [0, 0, PRE_GRASP], quat, gripper_open=True)
        yield Keypose(grasp, quat, True)
        yield Keypose(grasp, quat, False)  # pinch the bar
        lift = grasp[2] + (PEG_TOP + CARRY_RING_CLEARANCE - (top - 2 * RING_HALF_THICKNESS))
        yield Keypose([grasp[0], grasp[1], lift], quat, False)
        carry, carry_quat = self._ring_goal_tcp(quat, PEG_TOP + CARRY_RING_CLEARANCE)
        yield from straight_hops(self.tcp_position(), carry, quat, carry_quat, gripper_open=False)
        quat = carry_quat
        # Stop just above the peg and correct for where the ring hangs now (the arm lags a long move by a few
        # millimetres, the clearance is 3 mm).
        above, quat = self._ring_goal_tcp(quat, PEG_TOP + PRE_INSERT_CLEARANCE)
        yield Keypose(above, quat, False)
        insert, quat = self._ring_goal_tcp(quat, PEG_TOP - INSERT_DEPTH)
        yield Keypose(insert, quat, False)  # lower the ring onto the peg
        yield Keypose(insert, quat, True)  # let go: the ring slides down the peg
        yield Keypose(insert + [0, 0, RETREAT], quat, True)


def wrong_outcome(env) -> None:
    """Put the ring down around a peg of another colour."""
    base = env.unwrapped
    peg = base.pegs[(base.target_index + 1) % 3]
    peg_pos, peg_quat = base.pose_of(peg)
    place_block(base.ring, np.array([peg_pos[0], peg_pos[1], PLATE_TOP + RING_HALF_THICKNESS + 0.001]),
                yaw_of(peg_quat))
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
