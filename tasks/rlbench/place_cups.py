"""RLB-PlaceCups-v1: hang 1, 2 or 3 mugs by their handles on the spokes of a cup holder (RLBench's place_cups)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import add_box, add_vertical_cylinder, sample_separated_xy_one_by_one, yaw_quat
from maniskill_dda.tasks.common.cups import (
    GRASP_DEPTH,
    CupSpec,
    HandleSpec,
    build_cup,
    pick_cup,
)
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, along, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import down_quat, nearest_symmetric_yaw, place_actor, wrap_angle, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_to_matrix

HANDLE = HandleSpec()
MUG = CupSpec(bottom_radius=0.027, top_radius=0.027, height=0.08, wall=0.004, base=0.005, handle=HANDLE)
MUG_COLORS = ("white", "azure", "orange")
N_MUGS = 3
# Hole centre's distance from the mug axis, along the handle.
HOLE_REACH = MUG.top_radius + HANDLE.reach / 2

N_SPOKES = 3
POST_RADIUS = 0.012
PLATE_RADIUS = 0.05
PLATE_HALF = 0.005
SPOKE_Z = 0.15  # spoke axis height
SPOKE_HALF = 0.005  # half the spokes' square cross-section
SPOKE_START, SPOKE_END = 0.01, 0.11  # spoke extent from the post axis
POST_TOP = SPOKE_Z + 2 * SPOKE_HALF
HOLDER_COLOR = rgba(COLOR_NAMES.index("olive"))

HOLDER_LOW, HOLDER_HIGH = (-0.10, -0.06), (-0.03, 0.06)
MUG_LOW, MUG_HIGH = (-0.2, -0.3), (0.15, 0.3)
MUG_SEPARATION = 0.13
MUG_FROM_HOLDER = 0.23
MAX_REACH = 0.74

HANG_S = 0.07  # where along its spoke a mug is hung (hole centre from the post axis)
START_S = SPOKE_END + 0.035  # where threading starts: the hole just beyond the spoke tip
SPOKE_IN_HOLE = 0.008  # while threading, the spoke axis sits this far above the hole centre
# Held mug's bottom while carrying: just over the mugs on the table, or over the holder and its mugs.
LOW_CARRY_Z = 0.105 + MUG.height - GRASP_DEPTH  # (TCP heights)
HOLDER_CLEAR_Z = POST_TOP + 0.035
HIGH_CARRY_Z = HOLDER_CLEAR_Z + 0.015 + MUG.height - GRASP_DEPTH
# Below HOLDER_CLEAR_Z a carried mug's axis and its handle's end stay this far from the post axis (the
# threading start is just outside: axis ~0.151 m, handle end ~0.146 m).
AXIS_CLEAR_R = float(np.hypot(START_S, HOLE_REACH))
HANDLE_CLEAR_R = 0.135
RETREAT = 0.08

MIN_HANG_HEIGHT = 0.02  # a hanging mug's bottom centre stays above this (it does not rest on the table)


def decode_variation(variation: int) -> int:
    """How many mugs the variation asks to hang."""
    return variation + 1


def spoke_directions(holder_yaw: float) -> np.ndarray:
    """Unit xy directions (3, 2) of the holder's spokes."""
    a = holder_yaw + 2 * np.pi * np.arange(N_SPOKES) / N_SPOKES
    return np.stack([np.cos(a), np.sin(a)], -1)


def build_holder(scene, name: str = "cup_holder"):
    """A kinematic cup holder: a base plate, a vertical post and three horizontal square spokes.

    The actor origin is the post axis at table height; spoke k points along yaw 2 pi k / 3.
    """
    b = scene.create_actor_builder()
    add_vertical_cylinder(b, PLATE_RADIUS, PLATE_HALF, HOLDER_COLOR, pose=sapien.Pose(p=[0, 0, PLATE_HALF]))
    add_vertical_cylinder(b, POST_RADIUS, POST_TOP / 2, HOLDER_COLOR, pose=sapien.Pose(p=[0, 0, POST_TOP / 2]))
    half = (SPOKE_END - SPOKE_START) / 2
    for k in range(N_SPOKES):
        a = 2 * np.pi * k / N_SPOKES
        r = SPOKE_START + half
        add_box(b, [half, SPOKE_HALF, SPOKE_HALF], HOLDER_COLOR,
                pose=sapien.Pose(p=[r * np.cos(a), r * np.sin(a), SPOKE_Z], q=yaw_quat(a)))
    b.initial_pose = sapien.Pose(p=[-0.05, 0.0, 0.0])
    return b.build_kinematic(name=name)


def hung_origin(post: np.ndarray, u: np.ndarray, s: float, handle: np.ndarray) -> np.ndarray:
    """Origin of an upright mug whose handle (pointing along `handle`) is threaded on the spoke along `u`.

    The hole's centre is `s` from the post axis, SPOKE_IN_HOLE below the spoke axis.
    """
    hole = np.array([*(post + s * u), SPOKE_Z - SPOKE_IN_HOLE])
    return hole - np.array([*(HOLE_REACH * handle), HANDLE.middle])


def threaded(mug_pos: np.ndarray, mug_quat: np.ndarray, spoke_a: np.ndarray, spoke_b: np.ndarray) -> bool:
    """Whether the spoke segment a-b (world points) passes through the mug's handle hole."""
    rot = quat_to_matrix(mug_quat)
    a, b = rot.T @ (spoke_a - mug_pos), rot.T @ (spoke_b - mug_pos)
    if abs(b[1] - a[1]) < 1e-6:
        return False
    t = -a[1] / (b[1] - a[1])
    if not 0.0 <= t <= 1.0:
        return False
    x, _, z = a + t * (b - a)
    r0 = MUG.outer_radius(HANDLE.top)
    return bool(r0 < x < r0 + HANDLE.reach and HANDLE.bottom < z < HANDLE.top)


@register_task("RLB-PlaceCups-v1")
class PlaceCupsEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Three mugs with handles stand on the table beside a cup holder: a post with three horizontal spokes
    (10 cm long, 15 cm above the table, 120 degrees apart). The robot must hang N (1, 2 or 3) of the mugs on
    the holder, each by its handle on a free spoke (the spoke passes through the handle). The holder is not
    simplified: the expert grasps a mug across its rim, brings the handle's hole in line with a spoke just
    beyond its tip, slides the handle along the spoke and lets go, and the mug swings down to hang from it.

    **Randomizations:**
    - the variation (N in {1, 2, 3}, N = v + 1) and the instruction paraphrase, from the episode seed
    - the holder's position, x in [-0.10, -0.03] m and y in [-0.06, 0.06] m, and its yaw
    - the mugs' positions, x in [-0.2, 0.15] m and y in [-0.3, 0.3] m, at most 0.74 m from the robot base,
      at least 0.23 m from the holder's post and pairwise at least 0.13 m apart, and their yaws (so the
      handles point anywhere)
    - the order in which the expert hangs the mugs

    **Success Conditions:**
    - at least N mugs hang on the holder: a spoke passes through each one's handle hole (the spoke's axis
      crosses the handle's plane inside the hole, 2.6 cm by 4.6 cm), the mug's bottom centre is more than
      2 cm above the table and the robot is not grasping it. RLBench likewise counts the mugs detected on
      the spokes (at least N); its mugs also hang by the handle.
    """

    num_variations = N_MUGS

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        n = decode_variation(variation)
        cups = "cup" if n == 1 else "cups"
        return [
            f"place {n} {cups} on the cup holder",
            f"pick up {n} {cups} and place them on the holder" if n > 1 else "pick up a cup and put it on the holder",
            f"hang {n} {cups} by the handle on the spokes of the mug tree",
            f"put {n} of the mugs on the cup holder",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return f"{decode_variation(variation)} cups"

    @property
    def cups_to_hang(self) -> int:
        """N, the number of mugs to hang."""
        return decode_variation(self.variation)

    def _load_objects(self, options: dict) -> None:
        self.mugs = [build_cup(self.scene, f"mug_{i}", MUG, rgba(COLOR_NAMES.index(c)),
                               initial_pose=sapien.Pose(p=[0.3, -0.2 + 0.1 * i, 0.0]))
                     for i, c in enumerate(MUG_COLORS)]
        self.holder = build_holder(self.scene)
        self.holder_xy = np.zeros(2)
        self.holder_yaw = 0.0
        self.hang_order = list(range(N_MUGS))

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        base = np.array(ROBOT_BASE[:2])
        for _ in range(1000):
            holder = rng.uniform(HOLDER_LOW, HOLDER_HIGH)
            xy = rng.uniform(MUG_LOW, MUG_HIGH, size=(N_MUGS, 2))
            d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(N_MUGS)
            if (d.min() >= MUG_SEPARATION and np.all(np.linalg.norm(xy - holder, axis=1) >= MUG_FROM_HOLDER)
                    and np.all(np.linalg.norm(xy - base, axis=1) <= MAX_REACH)):
                break
        else:  # joint draws keep failing: keep the last holder and place the mugs one at a time
            xy = sample_separated_xy_one_by_one(
                rng, N_MUGS, MUG_LOW, MUG_HIGH, MUG_SEPARATION,
                accept=lambda p, h=holder: np.linalg.norm(p - h) >= MUG_FROM_HOLDER
                and np.linalg.norm(p - base) <= MAX_REACH)
        self.holder_xy = holder
        self.holder_yaw = float(rng.uniform(-np.pi, np.pi))
        self.holder.set_pose(sapien.Pose(p=[holder[0], holder[1], 0.0], q=yaw_quat(self.holder_yaw)))
        yaws = rng.uniform(-np.pi, np.pi, size=N_MUGS)
        self.hang_order = [int(i) for i in rng.permutation(N_MUGS)]
        for mug, (x, y), yaw in zip(self.mugs, xy, yaws, strict=True):
            place_actor(mug, [x, y, 0.0], yaw_quat(yaw))

    # ------------------------------------------------------------- success
    def spoke_segments(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """World end points (start, tip) of each spoke's axis."""
        pos, quat = self.pose_of(self.holder)
        dirs = spoke_directions(yaw_of(quat))
        return [(np.array([*(pos[:2] + SPOKE_START * u), SPOKE_Z]), np.array([*(pos[:2] + SPOKE_END * u), SPOKE_Z]))
                for u in dirs]

    def hanging(self, mug) -> bool:
        """Whether `mug` hangs by its handle on one of the spokes, released."""
        pos, quat = self.pose_of(mug)
        if pos[2] < MIN_HANG_HEIGHT or not any(threaded(pos, quat, a, b) for a, b in self.spoke_segments()):
            return False
        return not bool(self.agent.is_grasping(mug)[0])  # a contact query: the costly test, asked last

    def hanging_count(self) -> int:
        """How many mugs hang on the holder."""
        return sum(self.hanging(m) for m in self.mugs)

    def _success(self) -> bool:
        return self.hanging_count() >= self.cups_to_hang

    def declare_objects(self) -> dict[str, NamedObject]:
        """No referent: the instruction names a number of cups, not one. The three mugs by colour (their axes,
        bottom to rim), each grasped by its rim; the cup holder (points along its spokes), which they hang on."""
        axis = along((0, 0, 0), (0, 0, MUG.height), 3)
        objects = {f"{c} mug": NamedObject(world_points(mug, axis), grasp=mug)
                   for c, mug in zip(MUG_COLORS, self.mugs, strict=True)}
        spokes = np.concatenate([along(a, b, 3) for a, b in self.spoke_segments()])
        objects["cup holder"] = NamedObject(spokes)
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        quat = self.pose_of(self.agent.tcp)[1]
        post = self.pose_of(self.holder)[0][:2]
        dirs = spoke_directions(yaw_of(self.pose_of(self.holder)[1]))
        free = list(range(N_SPOKES))
        order = self.hang_order[: self.cups_to_hang]
        for n, index in enumerate(order):
            mug = self.mugs[index]
            pos, mug_quat = self.pose_of(mug)
            # The fingers close across the mug, perpendicular to the handle.
            grasp_yaw = nearest_symmetric_yaw(yaw_of(mug_quat), np.pi)
            # The free spoke whose threading start is nearest the mug.
            k = min(free, key=lambda j: np.linalg.norm(post + START_S * dirs[j] - pos[:2]))
            free.remove(k)
            u = dirs[k]
            # Fingers closing along the spoke; of the two such hand yaws the one nearer the rest pose.
            yaw = nearest_symmetric_yaw(float(np.arctan2(u[1], u[0])) - np.pi / 2, np.pi)
            # Carry low and straight to the threading start when that path keeps the mug clear of the
            # holder (predicted from the grasp); otherwise over the holder's top and down from above.
            held = np.array([0.0, 0.0, GRASP_DEPTH - MUG.height])
            rel = wrap_angle(yaw_of(mug_quat) - grasp_yaw)
            start = hung_origin(post, u, START_S, _unit(yaw + rel)) - held
            low = np.array([pos[0], pos[1], LOW_CARRY_Z])
            direct = carry_is_clear(post, low, start, grasp_yaw, yaw, rel)
            yield from pick_cup(self, mug, MUG, grasp_yaw, LOW_CARRY_Z if direct else HIGH_CARRY_Z, quat)
            # How the mug actually sits in the hand: its offset from the TCP and its yaw, in the hand's yaw frame.
            mug_pos, mug_quat = self.pose_of(mug)
            tcp, tcp_quat = self.tcp_position(), self.pose_of(self.agent.tcp)[1]
            hand_yaw = yaw_of(tcp_quat)
            rel = wrap_angle(yaw_of(mug_quat) - hand_yaw)
            offset = _rotate(mug_pos - tcp, -hand_yaw)
            quat = down_quat(yaw)
            start, end = (hung_origin(post, u, d, _unit(yaw + rel)) - _rotate(offset, yaw) for d in (START_S, HANG_S))
            if direct:
                yield from straight_hops(tcp, start, tcp_quat, quat, gripper_open=False)
            else:
                yield from straight_hops(tcp, [start[0], start[1], HIGH_CARRY_Z], tcp_quat, quat, gripper_open=False)
                yield Keypose(start, quat, False)  # down beside the spoke tip, the hole in line with the spoke
            yield Keypose(end, quat, True)  # slide the handle along the spoke, then let go
            if n + 1 < len(order):
                yield Keypose(end + [0, 0, RETREAT], quat, True)


def _unit(yaw: float) -> np.ndarray:
    """The xy unit vector at `yaw`."""
    return np.array([np.cos(yaw), np.sin(yaw)])


def carry_is_clear(post: np.ndarray, a: np.ndarray, b: np.ndarray, yaw_a: float, yaw_b: float, rel: float,
                   samples: int = 40) -> bool:
    """Whether carrying a mug with the TCP on the line a-b (turning the hand from `yaw_a` to `yaw_b`) keeps it
    clear of the holder.

    The mug hangs straight below the TCP with its handle at `rel` from the hand's yaw. Wherever the mug's
    bottom is below the top of the holder and of the mugs hanging on it, the mug's axis and its handle's
    outer end must stay outside the spokes' (and the hung mugs') reach around the post.
    """
    turn = wrap_angle(yaw_b - yaw_a)
    for t in np.linspace(0.0, 1.0, samples):
        p = a + t * (b - a)
        if p[2] - (MUG.height - GRASP_DEPTH) >= HOLDER_CLEAR_Z:
            continue
        handle_end = p[:2] + (MUG.top_radius + HANDLE.reach + HANDLE.bar) * _unit(yaw_a + t * turn + rel)
        if np.linalg.norm(p[:2] - post) < AXIS_CLEAR_R - 1e-3 or np.linalg.norm(handle_end - post) < HANDLE_CLEAR_R:
            return False
    return True


def _rotate(v: np.ndarray, yaw: float) -> np.ndarray:
    """`v` (3,) rotated by `yaw` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def wrong_outcome(env) -> None:
    """Hang one mug too few (N - 1) on the holder; the others stay on the table."""
    base = env.unwrapped
    post = base.holder_xy
    dirs = spoke_directions(base.holder_yaw)
    for k, mug in enumerate(base.mugs[: base.cups_to_hang - 1]):
        u = dirs[k]
        handle = np.array([-u[1], u[0]])
        place_actor(mug, hung_origin(post, u, HANG_S, handle), yaw_quat(float(np.arctan2(handle[1], handle[0]))))
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
