"""RLB-PutGroceriesInCupboard-v1: put the named grocery item in the cupboard (RLBench's put_groceries_in_cupboard)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import add_box, add_vertical_cylinder, yaw_quat
from maniskill_dda.tasks.common.held_object import hold_still, pose_in_tcp
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import pitched_down_quat, place_actor
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_slerp, quat_to_matrix


@dataclass(frozen=True)
class Grocery:
    """A grocery item: a box (half sizes long, thin, height) or an upright cylinder (radius, -, half height)."""

    name: str
    kind: str  # "box" | "cylinder"
    half: tuple[float, float, float]
    color: tuple[float, float, float]

    @property
    def half_height(self) -> float:
        """Half of the item's height."""
        return self.half[2]

    @property
    def footprint_radius(self) -> float:
        """Radius of the circle around the item's footprint."""
        return float(np.hypot(self.half[0], self.half[1])) if self.kind == "box" else self.half[0]


# RLBench's nine groceries (YCB-like meshes there), as primitives of distinct sizes and colours. Every
# item is at most 7 cm across its thin side (the Panda opens to 8 cm) and at most 11 cm tall.
GROCERIES: tuple[Grocery, ...] = (
    Grocery("crackers box", "box", (0.075, 0.03, 0.055), (0.85, 0.12, 0.1)),
    Grocery("chocolate jello box", "box", (0.043, 0.022, 0.03), (0.42, 0.24, 0.12)),
    Grocery("strawberry jello box", "box", (0.048, 0.025, 0.035), (0.96, 0.5, 0.66)),
    Grocery("soup can", "cylinder", (0.03, 0.0, 0.045), (0.98, 0.5, 0.12)),
    Grocery("spam tin", "box", (0.05, 0.03, 0.025), (0.15, 0.35, 0.8)),
    Grocery("mustard bottle", "cylinder", (0.027, 0.0, 0.055), (0.95, 0.85, 0.1)),
    Grocery("sugar box", "box", (0.045, 0.02, 0.052), (0.95, 0.95, 0.92)),
    Grocery("tuna can", "cylinder", (0.034, 0.0, 0.02), (0.55, 0.75, 0.8)),
    Grocery("coffee can", "cylinder", (0.035, 0.0, 0.055), (0.15, 0.15, 0.16)),
)
ITEMS_ON_TABLE = 5  # the target and four others; the rest wait under the table, out of every camera's view
ITEM_DENSITY = 200.0

# Cupboard frame: origin on the table at the centre of the open front, +x from the front into the cupboard.
CUP_DEPTH = 0.22
CUP_WIDTH = 0.32
CUP_WALL = 0.012
# Legs raise the floor above the tallest item: the tilted hand's wrist, low behind the hand, then passes over
# the items in front of the cupboard as the hand goes in and comes out.
CUP_FLOOR_TOP = 0.12
CUP_LEG = 0.02
CUP_INNER_HEIGHT = 0.33  # room for the tilted hand and the forearm behind it above the tallest item
CUP_COLOR = (0.62, 0.47, 0.33)
INTERIOR_LOW = np.array([0.0, -(CUP_WIDTH / 2 - CUP_WALL), CUP_FLOOR_TOP])
INTERIOR_HIGH = np.array([CUP_DEPTH - CUP_WALL, CUP_WIDTH / 2 - CUP_WALL, CUP_FLOOR_TOP + CUP_INNER_HEIGHT])

# The cupboard stands on the robot's left with its open front facing the table's centre (local +x = world +y).
CUP_X = (-0.20, -0.05)  # front centre, world x
CUP_FRONT_Y = (0.26, 0.30)  # front plane, world y
CUP_YAW_JITTER = 0.15

ITEM_LOW, ITEM_HIGH = np.array([-0.25, -0.30]), np.array([0.12, 0.09])
FRONT_CLEARANCE = 0.19  # item footprints stay this far in front of the cupboard (room for the insertion)
ITEM_GAP = 0.035  # between two item footprints (the open fingers need ~1.5 cm beside a grasped item)
MAX_REACH = 0.76
TARGET_REACH = (0.45, 0.72)  # the target's distance from the robot base: the tilted hand reaches it there

GRASP_DEPTH = 0.018  # TCP below the item's top at the grasp
PRE_GRASP = 0.08
HOVER = 0.06  # TCP above the pre-grasp (or the tallest item) before going down to it
CARRY_CLEARANCE = 0.03  # held item's bottom above the tallest item while carrying
PLACE_DEPTH = 0.11  # item centre behind the cupboard's front plane when placed
ENTRY_OUTSIDE = 0.10  # item centre in front of the front plane before going in
ENTRY_GAP = 0.02  # held item's bottom above the floor while going in
RELEASE_GAP = 0.005
# Approach tilt from the vertical, towards the cupboard: nearly level, so that the forearm stays out of the
# cupboard (less tilt, and it hits the roof's front edge).
PITCH = 1.3
PALM_TO_TCP = 0.037  # the front face of the Panda hand's body to its TCP, along the approach
PALM_MARGIN = 0.008
CORRIDOR_BACK = 0.26  # the hand sweeps this far behind the target's centre, along the approach
CORRIDOR_HALF_WIDTH = 0.12
MAX_RESTING_SPEED = 0.2


def approach_heading(xy: np.ndarray, inward: np.ndarray) -> np.ndarray:
    """Horizontal unit direction in which the hand tilts to grasp an item at `xy`.

    Half way between the cupboard's inward axis and the direction away from the robot base: the pitched hand
    reaches both, and turns by about 45 degrees (about the vertical) on the way to the cupboard.
    """
    radial = np.asarray(xy, float)[:2] - np.array(ROBOT_BASE[:2])
    h = radial / np.linalg.norm(radial) + np.asarray(inward, float)[:2]
    return h / np.linalg.norm(h)


def _parking(index: int) -> np.ndarray:
    """Where item `index` waits when not on the table: on the floor under the table top."""
    return np.array([0.0, -0.45 + 0.11 * index, -0.76 + GROCERIES[index].half_height])


def build_grocery(scene, index: int):
    """A dynamic grocery actor (origin at its centre)."""
    g = GROCERIES[index]
    b = scene.create_actor_builder()
    if g.kind == "box":
        add_box(b, list(g.half), g.color, density=ITEM_DENSITY)
    else:
        add_vertical_cylinder(b, g.half[0], g.half[2], g.color, density=ITEM_DENSITY)
    b.initial_pose = sapien.Pose(p=list(_parking(index)))
    return b.build(name=g.name.replace(" ", "_"))


def build_cupboard(scene, name: str = "cupboard"):
    """A kinematic open-front cupboard on four legs: floor, two side walls, a back wall and a roof."""
    b = scene.create_actor_builder()
    d, w, t = CUP_DEPTH, CUP_WIDTH, CUP_WALL
    bottom, top = CUP_FLOOR_TOP - t, CUP_FLOOR_TOP + CUP_INNER_HEIGHT
    add_box(b, [d / 2, w / 2, t / 2], CUP_COLOR, sapien.Pose(p=[d / 2, 0, bottom + t / 2]))
    add_box(b, [d / 2, w / 2, t / 2], CUP_COLOR, sapien.Pose(p=[d / 2, 0, top + t / 2]))
    side_half = (top + t - bottom) / 2
    for s in (-1, 1):
        add_box(b, [d / 2, t / 2, side_half], CUP_COLOR,
                sapien.Pose(p=[d / 2, s * (w / 2 - t / 2), bottom + side_half]))
        for x in (CUP_LEG / 2, d - CUP_LEG / 2):
            add_box(b, [CUP_LEG / 2, CUP_LEG / 2, bottom / 2], CUP_COLOR,
                    sapien.Pose(p=[x, s * (w / 2 - CUP_LEG / 2), bottom / 2]))
    add_box(b, [t / 2, w / 2 - t, CUP_INNER_HEIGHT / 2], CUP_COLOR,
            sapien.Pose(p=[d - t / 2, 0, CUP_FLOOR_TOP + CUP_INNER_HEIGHT / 2]))
    b.initial_pose = sapien.Pose(p=[0.0, 0.4, 0.0])
    return b.build_kinematic(name=name)


@register_task("RLB-PutGroceriesInCupboard-v1")
class PutGroceriesInCupboardEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Five of nine grocery items (crackers box, chocolate jello box, strawberry jello box, soup can, spam tin,
    mustard bottle, sugar box, tuna can, coffee can; boxes and upright cylinders of distinct sizes and colours)
    lie on the table, and an open-front cupboard on legs (0.32 m wide, 0.22 m deep, its floor 0.12 m above the
    table and 0.33 m of room inside) stands on the robot's left, its opening facing the table. The robot must
    pick up the named item and put it inside the cupboard. The expert grasps with its hand tilted 1.3 rad from
    the vertical towards the cupboard and slides the item in through the open front.

    **Randomizations:**
    - the variation (the target item, one of 9) and the instruction paraphrase, from the episode seed
    - which four other items lie on the table with the target (the other four wait out of view under the table)
    - the cupboard's front centre, x in [-0.20, -0.05] m and front plane y in [0.26, 0.30] m, and its yaw,
      facing +y within 0.15 rad
    - the items' positions, x in [-0.25, 0.12] m and y in [-0.30, 0.09] m, at least 0.19 m (plus their own
      footprint radius) in front of the cupboard, at most 0.76 m from the robot base (the target 0.45 to
      0.72 m, where the tilted hand reaches it), footprints at least 3.5 cm apart, the other items out of the
      0.26 m long, 0.24 m wide corridor behind the target that the tilted hand sweeps; and the items' yaws
      (a box target's long axis within 0.6 rad of the direction the hand tilts in, half way between the
      cupboard's inward axis and the direction away from the robot, either way round)

    **Success Conditions:**
    - the target item's centre lies inside the cupboard's interior, in the cupboard frame (origin at the centre
      of the open front on the table, x inwards): x in [0, 0.208] m (open front plane to the back wall),
      |y| <= 0.148 m (between the side walls), z in [0.12, 0.45] m (floor to roof); the robot does not grasp
      it and it moves slower than 0.2 m/s. RLBench instead checks the item with a proximity sensor inside
      its cupboard, which covers about the same volume; no orientation is required in either.
    """

    num_variations = len(GROCERIES)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        item = GROCERIES[variation].name
        return [
            f"put the {item} in the cupboard",
            f"pick up the {item} and place it in the cupboard",
            f"move the {item} to the bottom shelf",
            f"put away the {item} in the cupboard",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return GROCERIES[variation].name

    def _load_objects(self, options: dict) -> None:
        self.items = [build_grocery(self.scene, i) for i in range(len(GROCERIES))]
        self.cupboard = build_cupboard(self.scene)
        self.on_table = list(range(ITEMS_ON_TABLE))

    @property
    def target(self):
        """The named item's actor."""
        return self.items[self.variation]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        others = [i for i in range(len(GROCERIES)) if i != self.variation]
        chosen = [int(i) for i in rng.choice(others, ITEMS_ON_TABLE - 1, replace=False)]
        self.on_table = [self.variation, *chosen]
        front = np.array([rng.uniform(*CUP_X), rng.uniform(*CUP_FRONT_Y)])
        yaw = np.pi / 2 + rng.uniform(-CUP_YAW_JITTER, CUP_YAW_JITTER)
        self.cupboard.set_pose(sapien.Pose(p=[front[0], front[1], 0.0], q=yaw_quat(yaw)))
        xy, yaws = self._sample_items(rng, front, np.array([np.cos(yaw), np.sin(yaw)]))
        for i in range(len(GROCERIES)):
            place_actor(self.items[i], _parking(i), [1, 0, 0, 0])
        for i, p, a in zip(self.on_table, xy, yaws, strict=True):
            place_actor(self.items[i], [p[0], p[1], GROCERIES[i].half_height], yaw_quat(a))

    def _sample_items(self, rng: np.random.RandomState, front: np.ndarray, inward: np.ndarray
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Item centres and yaws, the target first; one by one by rejection, all again if one finds no place.

        The other items keep out of the corridor that the pitched hand sweeps behind the target.
        """
        radii = [GROCERIES[i].footprint_radius for i in self.on_table]
        base = np.array(ROBOT_BASE[:2])
        for _ in range(200):
            pts: list[np.ndarray] = []
            yaws = rng.uniform(-np.pi, np.pi, size=len(radii))
            forward = np.zeros(2)
            for k, r in enumerate(radii):
                for _ in range(300):
                    c = rng.uniform(ITEM_LOW, ITEM_HIGH)
                    if np.dot(c - front, inward) > -(FRONT_CLEARANCE + r) or np.linalg.norm(c - base) > MAX_REACH:
                        continue
                    if any(np.linalg.norm(c - q) < r + rq + ITEM_GAP for q, rq in zip(pts, radii, strict=False)):
                        continue
                    if k == 0 and not TARGET_REACH[0] <= np.linalg.norm(c - base) <= TARGET_REACH[1]:
                        continue
                    if k > 0:
                        rel = c - pts[0]
                        along, across = float(rel @ forward), abs(float(rel @ [-forward[1], forward[0]]))
                        if -CORRIDOR_BACK - r < along < r + radii[0] and across < CORRIDOR_HALF_WIDTH + r:
                            continue
                    pts.append(c)
                    break
                else:
                    break
                if k == 0:
                    forward = approach_heading(c, inward)
                    if GROCERIES[self.on_table[0]].kind == "box":
                        # the long axis within 0.6 rad of the approach heading, either way round; the hand
                        # approaches along it
                        turn = rng.uniform(-0.6, 0.6)
                        yaws[0] = np.arctan2(forward[1], forward[0]) + turn + np.pi * rng.randint(2)
                        forward = np.array([np.cos(yaws[0]), np.sin(yaws[0])])
                        forward = forward if forward @ approach_heading(c, inward) >= 0 else -forward
            if len(pts) == len(radii):
                return np.array(pts), yaws
        raise RuntimeError("could not place the groceries")

    # ------------------------------------------------------------- success
    def to_cupboard(self, point: np.ndarray) -> np.ndarray:
        """A world point in the cupboard frame."""
        pos, quat = self.pose_of(self.cupboard)
        return quat_to_matrix(quat).T @ (np.asarray(point, float) - pos)

    def in_cupboard(self, actor) -> bool:
        """Whether the actor's centre lies inside the cupboard's interior."""
        local = self.to_cupboard(self.pose_of(actor)[0])
        return bool(np.all(local >= INTERIOR_LOW) and np.all(local <= INTERIOR_HIGH))

    def _success(self) -> bool:
        item = self.target
        return (self.in_cupboard(item) and not bool(self.agent.is_grasping(item)[0])
                and float(torch.linalg.norm(item.linear_velocity[0])) <= MAX_RESTING_SPEED)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The groceries on the table by name (their centres and tops), the named one the referent, each
        grasped; the cupboard (the middle of its floor), which it goes in. The items waiting under the table
        are out of the scene and not declared."""
        items = {GROCERIES[i].name: world_points(self.items[i], [(0, 0, 0), (0, 0, GROCERIES[i].half_height)])
                 for i in self.on_table}
        objects = choices(items, GROCERIES[self.variation].name,
                          grasp={GROCERIES[i].name: self.items[i] for i in self.on_table})
        floor = (INTERIOR_LOW + INTERIOR_HIGH) / 2
        objects["cupboard"] = NamedObject(world_points(self.cupboard, [(floor[0], floor[1], CUP_FLOOR_TOP)]))
        return objects

    # ------------------------------------------------------------- expert
    def _choose_hand(self, forward: np.ndarray, inward: np.ndarray, grasp: np.ndarray, hover_z: float,
                     place: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(grasp, place) TCP orientations: of the two wrist flips the first that the arm can execute.

        With kinematics (PandaIK and the current joints) the approach is replayed by IK as the executor runs
        it, straight lines from the current TCP pose to the hover point above the pre-grasp, down to the
        pre-grasp and on to the grasp, in 2 cm steps each warm-started from the last (no branch jump); IK
        must also reach the place pose. A move the executor cannot make straight would swing the fingers
        into the table.
        """
        for flip in (False, True) if self.kinematics is not None else ():
            gq, pq = pitched_down_quat(forward, PITCH, flip), pitched_down_quat(inward, PITCH, flip)
            pre = grasp - quat_to_matrix(gq)[:, 2] * PRE_GRASP
            hover = np.array([pre[0], pre[1], hover_z])
            q = self._follow_line(self.joint_state(), self.pose_of(self.agent.tcp), (hover, gq))
            q = self._follow_line(q, (hover, gq), (pre, gq))
            q = self._follow_line(q, (pre, gq), (grasp, gq))
            if q is not None and self.kinematics.solve(np.concatenate([place, pq]), q) is not None:
                return gq, pq
        return pitched_down_quat(forward, PITCH), pitched_down_quat(inward, PITCH)

    def _follow_line(self, q: np.ndarray | None, start: tuple, end: tuple, step: float = 0.02) -> np.ndarray | None:
        """Joints at the end of a straight TCP move (slerped orientation) replayed by IK from joints `q`, or None."""
        if q is None:
            return None
        n = max(1, int(np.ceil(np.linalg.norm(end[0] - start[0]) / step)))
        ts = np.arange(1, n + 1) / n
        for pos, quat in zip(start[0] + ts[:, None] * (end[0] - start[0]), quat_slerp(start[1], end[1], ts),
                             strict=True):
            nxt = self.kinematics.solve(np.concatenate([pos, quat]), q, restarts=False)
            if nxt is None or np.abs(nxt[:7] - q[:7]).max() > 0.3:  # a jump is a branch switch
                return None
            q = nxt
        return q

    def expert_keyposes(self) -> Iterator[Keypose]:
        g = GROCERIES[self.variation]
        item = self.target
        pos, item_quat = self.pose_of(item)
        cup_pos, cup_quat = self.pose_of(self.cupboard)
        cup_rot = quat_to_matrix(cup_quat)
        inward = cup_rot[:, 0]
        # The hand is pitched towards the cupboard: a top-down hand could not go in, its forearm would hit the
        # roof. A box is grasped across its thin side, the approach tilted along its long axis (the end nearer
        # the cupboard's direction); the hand then turns about the vertical to point into the cupboard.
        heading = approach_heading(pos, inward)
        if g.kind == "box":
            long_axis = quat_to_matrix(item_quat)[:, 0]
            forward = long_axis if np.dot(long_axis[:2], heading) >= 0 else -long_axis
        else:
            forward = np.array([heading[0], heading[1], 0.0])
        forward = np.array([forward[0], forward[1], 0.0]) / np.linalg.norm(forward[:2])
        top = pos[2] + g.half_height
        # Grasp nearer the hand's end of a long item (g.half[0] is a box's half length or a cylinder's radius):
        # the hand's body would hit the item's top edge behind the fingers.
        shift = max(0.0, g.half[0] - (PALM_TO_TCP - PALM_MARGIN - GRASP_DEPTH * np.cos(PITCH)) / np.sin(PITCH))
        grasp = np.array([pos[0], pos[1], top - GRASP_DEPTH]) - shift * forward
        tallest = max(2 * GROCERIES[i].half_height for i in self.on_table)
        # Over the pre-grasp from above: the tilted hand's pre-grasp is barely higher than the grasp, and a
        # straight move there would sweep the fingers through the item.
        hover_z = max(grasp[2] + PRE_GRASP, tallest) + HOVER
        grasp_q, place_q = self._choose_hand(forward, inward, grasp, hover_z, cup_pos + cup_rot @ np.array(
            [PLACE_DEPTH, 0.0, CUP_FLOOR_TOP + g.half_height]) + (grasp - pos))
        pre = grasp - quat_to_matrix(grasp_q)[:, 2] * PRE_GRASP
        quat = self.pose_of(self.agent.tcp)[1]
        yield from straight_hops(self.tcp_position(), [pre[0], pre[1], hover_z], quat, grasp_q, True)
        yield Keypose(pre, grasp_q, True)
        yield Keypose(grasp, grasp_q, False)
        grasp_above_bottom = grasp[2] - (pos[2] - g.half_height)
        # Carry the item over the others, or at the height it goes into the (raised) cupboard if that is higher.
        carry_z = max(tallest + CARRY_CLEARANCE, CUP_FLOOR_TOP + ENTRY_GAP) + grasp_above_bottom
        yield Keypose([grasp[0], grasp[1], carry_z], grasp_q, False)
        # Place by where the item actually sits in the hand.
        offset = pose_in_tcp(self.pose_of(self.agent.tcp), self.pose_of(item))[0]
        place_rot = quat_to_matrix(place_q)

        def tcp_at(depth: float, gap: float) -> np.ndarray:
            centre = cup_pos + cup_rot @ np.array([depth, 0.0, CUP_FLOOR_TOP + gap + g.half_height])
            return centre - place_rot @ offset

        entry = tcp_at(-ENTRY_OUTSIDE, ENTRY_GAP)
        hops = straight_hops(self.tcp_position(), [entry[0], entry[1], carry_z], grasp_q, place_q, False)
        yield from hops
        if np.linalg.norm(entry - hops[-1].position) > 0.005:
            yield Keypose(entry, place_q, False)
        yield Keypose(tcp_at(PLACE_DEPTH, ENTRY_GAP), place_q, False)
        release = tcp_at(PLACE_DEPTH, RELEASE_GAP)
        yield Keypose(release, place_q, True)
        out = release - inward * (PLACE_DEPTH + ENTRY_OUTSIDE)
        yield Keypose(out, place_q, True)
        yield Keypose(out + [0, 0, 0.08], place_q, True)


def wrong_outcome(env) -> None:
    """Put another item that is on the table inside the cupboard, at rest; the target stays on the table."""
    base = env.unwrapped
    wrong = base.on_table[1]
    cup_pos, cup_quat = base.pose_of(base.cupboard)
    rot = quat_to_matrix(cup_quat)
    spot = cup_pos + rot @ np.array([PLACE_DEPTH, 0.0, CUP_FLOOR_TOP + GROCERIES[wrong].half_height + 0.002])
    place_actor(base.items[wrong], spot, cup_quat)
    hold_still(env)

