"""RLB-MeatOffGrill-v1: take the chicken or the steak off the grill (RLBench's meat_off_grill)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import add_box, material, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices
from maniskill_dda.tasks.common.panda_env import REST_DOWN, ROBOT_BASE
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_multiply, quat_to_matrix

MEAT_NAMES = ("chicken", "steak")

# Grill, in its own frame: origin on the table under the grate centre, bars along local x.
GRILL_HALF_X = 0.15
GRILL_HALF_Y = 0.08
BAR_TOP = 0.09  # height of the top of the bars (the grate) above the table
BAR_RADIUS = 0.004
BAR_SPACING = 0.02
RIM_THICKNESS = 0.008
RIM_ABOVE_BARS = 0.006  # the rim stands this much above the grate
RIM_DEPTH = 0.03  # the rim's height
LEG_HALF = 0.008
GRILL_COLOR = (0.12, 0.12, 0.13)
BAR_COLOR = (0.42, 0.42, 0.44)
COAL_COLOR = (0.25, 0.08, 0.03)

# Meats: both lie with their long axis along the actor's local x.
CHICKEN_RADIUS = 0.022
CHICKEN_HALF_LENGTH = 0.03  # of the capsule's cylindrical part
# A flat strip under the capsule (collision only) keeps the round chicken from rolling along the bars.
CHICKEN_KEEL_HALF = (CHICKEN_HALF_LENGTH, 0.012, 0.004)
CHICKEN_BOTTOM = CHICKEN_RADIUS + 0.001  # from the actor origin (the capsule axis) down to the keel's underside
CHICKEN_COLOR = (0.82, 0.56, 0.26)
STEAK_HALF = (0.05, 0.027, 0.014)
STEAK_COLOR = (0.52, 0.16, 0.12)
MEAT_DENSITY = 600.0
MEAT_BOTTOM = (CHICKEN_BOTTOM, STEAK_HALF[2])  # actor origin above its resting surface, per meat
# The grasp height (TCP) above the actor origin, per meat: finger pads on the meat, fingertips clear of the bars.
GRASP_ABOVE_ORIGIN = (0.0, 0.004)

# Meat slots on the grate: local x = +-SLOT_X, with jitter.
SLOT_X = 0.07
SLOT_JITTER = 0.01
MEAT_YAW_JITTER = 0.2

GRILL_X = (-0.03, 0.03)
GRILL_Y = (-0.08, 0.08)
GRILL_YAW = (-0.3, 0.3)

# Where the expert puts the meat: beside a long side of the grill, centre DROP_OFFSET from the grill's axis.
DROP_OFFSET = 0.16
REACH_LOW, REACH_HIGH = np.array([-0.14, -0.24]), np.array([0.13, 0.24])
MAX_REACH = 0.74
OFF_GRILL_MARGIN = 0.02  # the meat's centre must be this far outside the grill's footprint
ON_TABLE_TOL = 0.02  # the meat's origin at most this much above its resting height on the table

PREGRASP_HEIGHT = 0.08
CARRY_Z = 0.20
RELEASE_GAP = 0.008
RETREAT_HEIGHT = 0.10


def build_grill(scene, name: str = "grill"):
    """A kinematic grill: four legs, a rim and parallel bars (along local x) with a glowing coal bed below."""
    b = scene.create_actor_builder()
    rim_z = BAR_TOP + RIM_ABOVE_BARS - RIM_DEPTH / 2
    for sx in (-1, 1):
        add_box(b, [RIM_THICKNESS / 2, GRILL_HALF_Y, RIM_DEPTH / 2], GRILL_COLOR,
                pose=sapien.Pose(p=[sx * (GRILL_HALF_X - RIM_THICKNESS / 2), 0, rim_z]))
    for sy in (-1, 1):
        add_box(b, [GRILL_HALF_X, RIM_THICKNESS / 2, RIM_DEPTH / 2], GRILL_COLOR,
                pose=sapien.Pose(p=[0, sy * (GRILL_HALF_Y - RIM_THICKNESS / 2), rim_z]))
    leg_top = rim_z - RIM_DEPTH / 2
    for sx in (-1, 1):
        for sy in (-1, 1):
            add_box(b, [LEG_HALF, LEG_HALF, leg_top / 2], GRILL_COLOR,
                    pose=sapien.Pose(p=[sx * (GRILL_HALF_X - LEG_HALF), sy * (GRILL_HALF_Y - LEG_HALF), leg_top / 2]))
    inner_x = GRILL_HALF_X - RIM_THICKNESS
    inner_y = GRILL_HALF_Y - RIM_THICKNESS
    n_bars = int(np.floor(2 * inner_y / BAR_SPACING))
    for k in range(n_bars):
        y = (k - (n_bars - 1) / 2) * BAR_SPACING
        pose = sapien.Pose(p=[0, y, BAR_TOP - BAR_RADIUS])  # SAPIEN cylinders lie along local x, as the bars do
        b.add_cylinder_collision(pose=pose, radius=BAR_RADIUS, half_length=inner_x)
        b.add_cylinder_visual(pose=pose, radius=BAR_RADIUS, half_length=inner_x, material=material(BAR_COLOR))
    b.add_box_visual(pose=sapien.Pose(p=[0, 0, leg_top - 0.004]), half_size=[inner_x, inner_y, 0.004],
                     material=material(COAL_COLOR))
    b.initial_pose = sapien.Pose(p=[0.0, 0.0, 0.0])
    return b.build_kinematic(name=name)


def build_chicken(scene, name: str = "chicken"):
    """A light dynamic capsule (along local x) over a hidden flat keel; the origin is the capsule's centre."""
    b = scene.create_actor_builder()
    b.add_capsule_collision(radius=CHICKEN_RADIUS, half_length=CHICKEN_HALF_LENGTH, density=MEAT_DENSITY)
    b.add_capsule_visual(radius=CHICKEN_RADIUS, half_length=CHICKEN_HALF_LENGTH, material=material(CHICKEN_COLOR))
    keel_z = -CHICKEN_BOTTOM + CHICKEN_KEEL_HALF[2]
    b.add_box_collision(pose=sapien.Pose(p=[0, 0, keel_z]), half_size=list(CHICKEN_KEEL_HALF), density=MEAT_DENSITY)
    b.initial_pose = sapien.Pose(p=[0.0, 0.4, CHICKEN_BOTTOM])
    return b.build(name=name)


def build_steak(scene, name: str = "steak"):
    """A light dynamic flat box (long along local x)."""
    b = scene.create_actor_builder()
    add_box(b, list(STEAK_HALF), STEAK_COLOR, density=MEAT_DENSITY)
    b.initial_pose = sapien.Pose(p=[0.2, 0.4, STEAK_HALF[2]])
    return b.build(name=name)


def grill_local(point: np.ndarray, grill_pos: np.ndarray, grill_yaw: float) -> np.ndarray:
    """xy of a world point in the grill's frame."""
    d = np.asarray(point[:2], float) - grill_pos[:2]
    c, s = np.cos(grill_yaw), np.sin(grill_yaw)
    return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])


def grill_world(local_xy: np.ndarray, grill_pos: np.ndarray, grill_yaw: float) -> np.ndarray:
    """World xy of a point given in the grill's frame."""
    c, s = np.cos(grill_yaw), np.sin(grill_yaw)
    return grill_pos[:2] + np.array([c * local_xy[0] - s * local_xy[1], s * local_xy[0] + c * local_xy[1]])


def reachable(xy: np.ndarray) -> bool:
    """Whether a top-down gripper can place something at this table position."""
    base = np.array(ROBOT_BASE[:2])
    return bool(np.all(xy >= REACH_LOW) and np.all(xy <= REACH_HIGH) and np.linalg.norm(xy - base) <= MAX_REACH)


def _yaw_of(quat: np.ndarray) -> float:
    m = quat_to_matrix(quat)
    return float(np.arctan2(m[1, 0], m[0, 0]))


@register_task("RLB-MeatOffGrill-v1")
class MeatOffGrillEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A grill (legs, a rim and parallel bars about 9 cm above the table) stands on the table with a chicken and a
    steak lying on its bars. The robot must take the named piece of meat off the grill and put it down on the
    table beside the grill.

    **Randomizations:**
    - the variation (which meat, chicken or steak) and the instruction paraphrase, from the episode seed
    - the grill's position, x in [-0.03, 0.03] m and y in [-0.08, 0.08] m, and its yaw in [-0.3, 0.3] rad
    - which of the two slots on the grate each meat takes, and each meat's position in its slot (+-1 cm along
      both grill axes) and yaw (+-0.2 rad about lying across the bars)

    **Success Conditions:**
    - the target meat's centre lies at least 2 cm outside the grill's footprint, the meat rests on the table
      (its centre within 2 cm of its resting height) and the robot is not grasping it
    """

    num_variations = len(MEAT_NAMES)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        m = MEAT_NAMES[variation]
        return [
            f"take the {m} off the grill",
            f"pick up the {m} and place it next to the grill",
            f"remove the {m} from the grill and set it down on the side",
            f"lift the {m} off the grill and put it on the table",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return MEAT_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.grill = build_grill(self.scene)
        self.meats = [build_chicken(self.scene), build_steak(self.scene)]
        self.grill_pos = np.zeros(3)
        self.grill_yaw = 0.0

    @property
    def target_meat(self):
        """The meat the instruction names."""
        return self.meats[self.variation]

    @property
    def other_meat(self):
        """The meat that stays on the grill."""
        return self.meats[1 - self.variation]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        self.grill_pos = np.array([rng.uniform(*GRILL_X), rng.uniform(*GRILL_Y), 0.0])
        self.grill_yaw = float(rng.uniform(*GRILL_YAW))
        self.grill.set_pose(sapien.Pose(p=list(self.grill_pos), q=yaw_quat(self.grill_yaw)))
        slots = rng.permutation(2)  # slots[k]: the slot (0: local -x, 1: local +x) of meat k
        for k in range(len(self.meats)):
            local = np.array([(2 * slots[k] - 1) * SLOT_X, 0.0]) + rng.uniform(-SLOT_JITTER, SLOT_JITTER, 2)
            yaw = self.grill_yaw + np.pi / 2 + rng.uniform(-MEAT_YAW_JITTER, MEAT_YAW_JITTER)
            xy = grill_world(local, self.grill_pos, self.grill_yaw)
            self._place_meat(k, np.array([xy[0], xy[1], BAR_TOP + MEAT_BOTTOM[k] + 0.0005]), yaw)

    def _place_meat(self, k: int, position: np.ndarray, yaw: float) -> None:
        meat = self.meats[k]
        meat.set_pose(sapien.Pose(p=list(position), q=yaw_quat(yaw)))
        meat.set_linear_velocity(torch.zeros((1, 3)))
        meat.set_angular_velocity(torch.zeros((1, 3)))

    def _off_grill(self, k: int) -> bool:
        """Whether meat k rests on the table outside the grill's footprint."""
        pos, _ = self.pose_of(self.meats[k])
        local = np.abs(grill_local(pos, self.grill_pos, self.grill_yaw))
        outside = local[0] >= GRILL_HALF_X + OFF_GRILL_MARGIN or local[1] >= GRILL_HALF_Y + OFF_GRILL_MARGIN
        on_table = pos[2] <= MEAT_BOTTOM[k] + ON_TABLE_TOL
        return bool(outside and on_table)

    def _success(self) -> bool:
        return self._off_grill(self.variation) and not bool(self.agent.is_grasping(self.target_meat)[0])

    def declare_objects(self) -> dict[str, NamedObject]:
        """The chicken and the steak (their centres), the named one the referent, each grasped; the grill (the
        centre of its grate), which the meat is taken off."""
        meats = {name: self.pose_of(meat)[0] for name, meat in zip(MEAT_NAMES, self.meats, strict=True)}
        objects = choices(meats, MEAT_NAMES[self.variation], grasp=dict(zip(MEAT_NAMES, self.meats, strict=True)))
        objects["grill"] = NamedObject([*self.grill_pos[:2], BAR_TOP])
        return objects

    def drop_point(self, k: int) -> np.ndarray:
        """A reachable table position (xy) beside a long side of the grill for meat k, nearest to where it lies."""
        pos, _ = self.pose_of(self.meats[k])
        lx = grill_local(pos, self.grill_pos, self.grill_yaw)[0]
        candidates = [grill_world(np.array([x, side * DROP_OFFSET]), self.grill_pos, self.grill_yaw)
                      for side in (-1, 1) for x in (lx, 0.5 * lx, 0.0)]
        ok = [c for c in candidates if reachable(c)] or candidates
        return min(ok, key=lambda c: float(np.linalg.norm(c - pos[:2])))

    def expert_keyposes(self) -> Iterator[Keypose]:
        k = self.variation
        pos, quat = self.pose_of(self.target_meat)
        # Fingers close across the meat; of the two such wrist yaws take the one nearer the current one.
        yaw = _yaw_of(quat)
        current = self.pose_of(self.agent.tcp)[1]
        q = min((quat_multiply(yaw_quat(yaw + j * np.pi), REST_DOWN) for j in (0, 1)),
                key=lambda c: float(quat_angle(c, current)))
        grasp = pos + [0.0, 0.0, GRASP_ABOVE_ORIGIN[k]]
        # above the meat
        yield from straight_hops(self.tcp_position(), grasp + [0, 0, PREGRASP_HEIGHT], q, gripper_open=True)
        yield Keypose(grasp, q, True)
        yield Keypose(grasp, q, False)  # close on the meat
        yield Keypose([grasp[0], grasp[1], CARRY_Z], q, False)  # lift off the bars
        # Place by where the meat actually sits in the hand, not where it was grasped.
        offset = self.pose_of(self.target_meat)[0] - self.tcp_position()
        drop = self.drop_point(k)
        release = np.array([drop[0], drop[1], MEAT_BOTTOM[k] + RELEASE_GAP]) - offset
        yield from straight_hops(self.tcp_position(), np.array([release[0], release[1], CARRY_Z]), q,
                                  gripper_open=False)
        yield Keypose(release, q, False)  # lower onto the table beside the grill
        yield Keypose(release, q, True)  # let go
        yield Keypose(release + [0, 0, RETREAT_HEIGHT], q, True)  # retreat


def wrong_outcome(env) -> None:
    """Put the other meat, at rest, on the table beside the grill; the target stays on the grill."""
    base = env.unwrapped
    k = 1 - base.variation
    drop = base.drop_point(k)
    _, quat = base.pose_of(base.meats[k])
    base._place_meat(k, np.array([drop[0], drop[1], MEAT_BOTTOM[k] + 0.0005]), _yaw_of(quat))
    hold = base.agent.robot.get_qpos()[0, :7].cpu().numpy()
    for _ in range(5):
        env.step(np.concatenate([hold, [1.0]]).astype(np.float32))
