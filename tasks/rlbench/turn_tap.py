"""RLB-TurnTap-v1: turn the left or the right handle of a tap by a quarter turn."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
from maniskill_dda.tasks.common.builders import X_TO_Z, add_box, add_vertical_cylinder, material, yaw_quat
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE, TOP_DOWN
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import axis_angle_to_quat, quat_multiply, quat_to_matrix

HANDLE_NAMES = ("left", "right")
TURNED = np.pi / 2 - 0.1  # success threshold on the handle's joint angle (radians)
BASE_COLOR = [0.75, 0.75, 0.78, 1.0]
PIPE_COLOR = [0.6, 0.62, 0.66, 1.0]
HANDLE_COLOR = [0.25, 0.25, 0.28, 1.0]
# Rotates the local x axis onto world -z (a joint about -z turns clockwise seen from above).
X_TO_MINUS_Z = axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), np.pi / 2)


@dataclass(frozen=True)
class TapGeometry:
    """Dimensions of the tap (metres). Tap frame: origin on the table at the plinth centre, +x away
    from the robot, +y to the robot's left."""

    plinth_half: tuple[float, float, float] = (0.04, 0.09, 0.025)
    pivot_y: float = 0.06  # |y| of the two handle axes
    lever_z: float = 0.10  # height of the lever bars
    lever_length: float = 0.09  # from the axis to the tip
    lever_half_thickness: float = 0.009
    grasp_radius: float = 0.07  # where the expert pinches the lever, from the axis
    travel: float = np.pi / 2 + 0.15  # joint upper limit

    @property
    def plinth_top(self) -> float:
        return 2 * self.plinth_half[2]

    def pivot(self, handle: int) -> np.ndarray:
        """The axis of handle `handle` (0 = left, +y) at lever height, in the tap frame."""
        return np.array([0.0, self.pivot_y if handle == 0 else -self.pivot_y, self.lever_z])

    @staticmethod
    def turn_sign(handle: int) -> float:
        """Sign of the world yaw of a handle's lever as its joint angle grows (both swing outward)."""
        return -1.0 if handle == 0 else 1.0


GEOM = TapGeometry()


def build_tap(scene, name: str = "tap", g: TapGeometry = GEOM):
    """Build the tap articulation: a fixed plinth with a spout and two lever handles on vertical revolute joints.

    At joint angle 0 both levers point towards the robot (-x of the tap); turning swings
    them outward, the left one to +y and the right one to -y.
    """
    ab = scene.create_articulation_builder()
    ab.initial_pose = sapien.Pose(p=[0.3, 0, 0])
    body = ab.create_link_builder()
    body.set_name(f"{name}_base")
    px, py, pz = g.plinth_half
    add_box(body, [px, py, pz], BASE_COLOR, sapien.Pose(p=[0, 0, pz]))
    post_top = g.lever_z - 0.017
    post_half = (post_top - g.plinth_top) / 2
    for s in (-1, 1):
        add_vertical_cylinder(body, 0.013, post_half, PIPE_COLOR,
                              sapien.Pose(p=[0, s * g.pivot_y, g.plinth_top + post_half]))
    # The spout stands behind the handle axes and reaches forward above them only a little,
    # so that a hand pinching a lever never meets it.
    spout_x, spout_top = 0.035, 0.18
    spout_half = (spout_top - g.plinth_top) / 2
    add_vertical_cylinder(body, 0.014, spout_half, PIPE_COLOR, sapien.Pose(p=[spout_x, 0, g.plinth_top + spout_half]))
    outlet_half = 0.018
    body.add_cylinder_collision(pose=sapien.Pose(p=[spout_x - outlet_half, 0, spout_top - 0.012]),
                                radius=0.012, half_length=outlet_half)
    body.add_cylinder_visual(pose=sapien.Pose(p=[spout_x - outlet_half, 0, spout_top - 0.012]),
                             radius=0.012, half_length=outlet_half, material=material(PIPE_COLOR))
    add_vertical_cylinder(body, 0.011, 0.012, PIPE_COLOR,
                          sapien.Pose(p=[spout_x - 2 * outlet_half + 0.005, 0, spout_top - 0.024]))

    for i, hname in enumerate(HANDLE_NAMES):
        link = ab.create_link_builder(body)
        link.set_name(f"{name}_handle_{hname}")
        # Handle frame: on the axis at lever height, parallel to the tap frame at angle 0.
        add_vertical_cylinder(link, 0.016, 0.014, HANDLE_COLOR, density=300)
        t = g.lever_half_thickness
        half_len = (g.lever_length - 0.01) / 2
        add_box(link, [half_len, t, t], HANDLE_COLOR, sapien.Pose(p=[-0.01 - half_len, 0, 0]), density=300)
        axis_q = X_TO_MINUS_Z if g.turn_sign(i) < 0 else X_TO_Z
        link.set_joint_name(f"{name}_joint_{hname}")
        link.set_joint_properties(
            "revolute",
            limits=[[0.0, g.travel]],
            pose_in_parent=sapien.Pose(p=g.pivot(i), q=axis_q),
            pose_in_child=sapien.Pose(q=axis_q),
            friction=0.0,
            damping=0.3,  # with no stiffness, a released handle stays where it was left
        )
    tap = ab.build(name=name, fix_root_link=True)
    for joint in tap.active_joints:
        joint.set_friction(0.05)
    return tap


def place_tap(tap, x: float, y: float, yaw: float) -> None:
    """Put the tap at (x, y) on the table, rotated by `yaw`, with both handles at angle 0."""
    tap.set_pose(sapien.Pose(p=[x, y, 0.0], q=yaw_quat(yaw)))
    tap.set_qpos(np.zeros(2, dtype=np.float32)[None])
    tap.set_qvel(np.zeros(2, dtype=np.float32)[None])


def handle_angle(tap, handle: int) -> float:
    """Joint angle of handle `handle` (0 = left), radians; positive = turned outward."""
    return float(tap.get_qpos()[0, handle].item())


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


@register_task("RLB-TurnTap-v1")
class TurnTapEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A tap with two lever handles (left and right of its spout) stands on the table. The robot
    must turn the named handle by about a quarter turn, swinging its lever outward about
    its vertical axis.

    **Randomizations:**
    - the variation (left or right handle) and the instruction paraphrase, from the episode seed
    - the tap's position, x in [0.04, 0.12] m and y in [-0.12, 0.12] m, and its yaw in [-0.3, 0.3] rad

    **Success Conditions:**
    - the target handle's joint angle is at least pi/2 - 0.1 rad (the other handle is ignored)
    """

    num_variations = 2

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        h = HANDLE_NAMES[variation]
        return [
            f"turn {h} tap",
            f"rotate the {h} tap",
            f"turn the {h} handle of the tap",
            f"twist the {h} lever of the tap a quarter turn",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return HANDLE_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.tap = build_tap(self.scene)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        x = rng.uniform(0.04, 0.12)
        y = rng.uniform(-0.12, 0.12)
        yaw = rng.uniform(-0.3, 0.3)
        place_tap(self.tap, x, y, yaw)

    def _success(self) -> bool:
        return handle_angle(self.tap, self.variation) >= TURNED

    def declare_objects(self) -> dict[str, NamedObject]:
        """The two handles by side (each its axis and the point of its lever a hand pinches), the named one the
        referent; a grasp of a lever holds its link."""
        links = {f"{name} handle": self.tap.links_map[f"{self.tap.name}_handle_{name}"] for name in HANDLE_NAMES}
        lever = [(0, 0, 0), (-GEOM.grasp_radius, 0, 0)]
        return choices({name: world_points(link, lever) for name, link in links.items()},
                       f"{HANDLE_NAMES[self.variation]} handle", grasp=links)

    def _tap_frame(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(origin, rotation matrix, yaw) of the tap in the world."""
        pos, q = self.pose_of(self.tap.root)
        rot = quat_to_matrix(q)
        return pos, rot, float(np.arctan2(rot[1, 0], rot[0, 0]))

    def expert_keyposes(self) -> Iterator[Keypose]:
        h = self.variation
        g = GEOM
        origin, rot, yaw = self._tap_frame()
        pivot = origin + rot @ g.pivot(h)
        sign = g.turn_sign(h)
        turn = sign * (g.travel - 0.05)
        lever_dir = rot @ np.array([-1.0, 0.0, 0.0])
        # Fingers close across the lever. The hand is symmetric under a half turn, so of the two
        # grasp yaws take the one that keeps the wrist joint nearest the middle of its range over
        # the turn: the wrist sits at 0 for a top-down hand yawed by 5pi/4 plus the shoulder's yaw.
        shoulder = np.arctan2(pivot[1] - ROBOT_BASE[1], pivot[0] - ROBOT_BASE[0])
        wrist_centre = shoulder + 5 * np.pi / 4
        grasp_yaw = yaw
        if abs(_wrap(grasp_yaw + turn / 2 - wrist_centre)) > np.pi / 2:
            grasp_yaw += np.pi
        grasp = pivot + g.grasp_radius * lever_dir
        q0 = quat_multiply(yaw_quat(grasp_yaw), TOP_DOWN)
        yield Keypose(grasp + [0, 0, 0.08], q0, True)  # above the lever
        yield Keypose(grasp, q0, True)  # fingers either side of the lever
        yield Keypose(grasp, q0, False)  # pinch
        # The planner's screw motion turns the hand about the handle axis exactly.
        rz = quat_to_matrix(yaw_quat(turn))
        turned = pivot + rz @ (grasp - pivot)
        q1 = quat_multiply(yaw_quat(grasp_yaw + turn), TOP_DOWN)
        yield Keypose(turned, q1, False)
        yield Keypose(turned, q1, True)  # release
        yield Keypose(turned + [0, 0, 0.08], q1, True)  # lift clear


def wrong_outcome(env) -> None:
    """Turn the other handle a quarter turn and leave the target handle at 0 (looks done, is wrong)."""
    base = env.unwrapped
    q = np.zeros(2, dtype=np.float32)
    q[1 - base.variation] = np.pi / 2
    base.tap.set_qpos(q[None])
    base.tap.set_qvel(np.zeros(2, dtype=np.float32)[None])
