"""RLB-SweepToDustpan-v1: sweep the dirt into the short or the tall dustpan (RLBench's sweep_to_dustpan_of_size)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import add_box, material, sample_separated_xy, yaw_quat
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices, world_points
from maniskill_dda.tasks.common.panda_env import REST_DOWN
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_multiply, quat_to_matrix

DUSTPAN_NAMES = ("short", "tall")
N_DIRT = 5
DIRT_HALF = 0.0075
DIRT_COLOR = (0.30, 0.22, 0.14, 1.0)
PILE_HALF = 0.03  # dirt centres lie in a square of this half size around the pile centre
HANDLE_COLOR = (0.72, 0.55, 0.35, 1.0)
BRISTLE_COLOR = (0.85, 0.75, 0.30, 1.0)
DUSTPAN_COLOR = (0.25, 0.45, 0.75, 1.0)
DUSTPAN_FLOOR_COLOR = (0.55, 0.65, 0.85, 1.0)

HOVER_CLEARANCE = 0.04  # broom head bottom above the table while carrying it
SWEEP_CLEARANCE = 0.004  # broom head bottom above the table while sweeping: no drag on the table
BEHIND_PILE = 0.02  # gap between the head and the nearest dirt before a sweep
INSIDE_DEPTH = 0.06  # how far past the dustpan mouth the head's front face goes
GRASP_BELOW_TOP = 0.015  # TCP depth below the top of the broom handle
MAX_PASSES = 2


@dataclass(frozen=True)
class BroomGeometry:
    """Dimensions of the broom (metres). Broom frame: origin under the head centre on the table, the head
    along x, the handle standing up along z."""

    head_half: tuple[float, float, float] = (0.07, 0.0175, 0.0125)
    handle_half: tuple[float, float, float] = (0.01, 0.01, 0.0675)

    @property
    def handle_top(self) -> float:
        return 2 * self.head_half[2] + 2 * self.handle_half[2]


@dataclass(frozen=True)
class DustpanGeometry:
    """Dimensions of a dustpan (metres). Dustpan frame: origin on the table at the middle of the mouth, +x
    pointing inward (towards the back wall), y across the mouth. The floor is the table itself, so dirt
    slides in without a lip."""

    inner_width: float = 0.18
    depth: float = 0.13
    wall_half_thickness: float = 0.005
    side_height: float = 0.025
    back_height: float = 0.04


SHORT_DUSTPAN = DustpanGeometry(side_height=0.025, back_height=0.04)
TALL_DUSTPAN = DustpanGeometry(side_height=0.06, back_height=0.11)
BROOM = BroomGeometry()


def build_broom(scene, name: str = "broom", g: BroomGeometry = BROOM):
    """A dynamic broom: a flat head (bristles below, a wooden back above) and a square handle standing on it."""
    b = scene.create_actor_builder()
    hx, hy, hz = g.head_half
    b.add_box_collision(pose=sapien.Pose(p=[0, 0, hz]), half_size=[hx, hy, hz], density=500)
    b.add_box_visual(pose=sapien.Pose(p=[0, 0, hz * 0.5]), half_size=[hx, hy * 0.8, hz * 0.5],
                     material=material(BRISTLE_COLOR))
    b.add_box_visual(pose=sapien.Pose(p=[0, 0, hz * 1.5]), half_size=[hx, hy, hz * 0.5],
                     material=material(HANDLE_COLOR))
    add_box(b, list(g.handle_half), HANDLE_COLOR, pose=sapien.Pose(p=[0, 0, 2 * hz + g.handle_half[2]]), density=300)
    b.initial_pose = sapien.Pose(p=[-0.14, 0.0, 0.0])
    return b.build(name=name)


def build_dustpan(scene, name: str, g: DustpanGeometry):
    """A kinematic dustpan: a flat visual floor on the table, two side walls and a back wall."""
    b = scene.create_actor_builder()
    t, w, d = g.wall_half_thickness, g.inner_width / 2, g.depth
    b.add_box_visual(pose=sapien.Pose(p=[d / 2, 0, 0.0005]), half_size=[d / 2, w, 0.0005],
                     material=material(DUSTPAN_FLOOR_COLOR))
    for s in (-1, 1):
        add_box(b, [d / 2, t, g.side_height / 2], DUSTPAN_COLOR,
                pose=sapien.Pose(p=[d / 2, s * (w + t), g.side_height / 2]))
    add_box(b, [t, w + 2 * t, g.back_height / 2], DUSTPAN_COLOR, pose=sapien.Pose(p=[d + t, 0, g.back_height / 2]))
    b.initial_pose = sapien.Pose(p=[0.0, 0.3, 0.0])
    return b.build_kinematic(name=name)


def build_dirt(scene, name: str):
    """A small light cube of dirt with low friction, so that a pile slides without jamming."""
    b = scene.create_actor_builder()
    mat = sapien.physx.PhysxMaterial(static_friction=0.1, dynamic_friction=0.1, restitution=0.0)
    b.add_box_collision(half_size=[DIRT_HALF] * 3, material=mat, density=300)
    b.add_box_visual(half_size=[DIRT_HALF] * 3, material=material(DIRT_COLOR))
    b.initial_pose = sapien.Pose(p=[0.0, 0.0, DIRT_HALF])
    return b.build(name=name)


def in_dustpan(points: np.ndarray, origin: np.ndarray, yaw: float, g: DustpanGeometry) -> np.ndarray:
    """Which of the world `points` (n, 3) lie over the floor of a dustpan at `origin` (its mouth) turned by `yaw`."""
    offset = points[:, :2] - origin[None, :2]
    c, s = np.cos(yaw), np.sin(yaw)
    depth = c * offset[:, 0] + s * offset[:, 1]
    lateral = -s * offset[:, 0] + c * offset[:, 1]
    return (depth > 0.0) & (depth < g.depth) & (np.abs(lateral) < g.inner_width / 2) & (points[:, 2] < 0.03)


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2 * np.pi) - np.pi)


def _yaw_of(quat: np.ndarray) -> float:
    m = quat_to_matrix(quat)
    return float(np.arctan2(m[1, 0], m[0, 0]))


@register_task("RLB-SweepToDustpan-v1")
class SweepToDustpanEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A broom stands on the table next to a small pile of five pieces of dirt, between a short and a tall
    dustpan that face each other with their mouths towards the pile. The robot must grasp the broom by its
    handle and sweep all the dirt into the dustpan of the named size.

    **Randomizations:**
    - the variation (short or tall target dustpan) and the instruction paraphrase, from the episode seed
    - the pile centre, x in [0.0, 0.06] m and y in [-0.05, 0.05] m, the dirt pieces in a 6 cm square around
      it (at least 2.2 cm apart) with random yaws
    - which dustpan stands on the left (+y) and which on the right; each dustpan's mouth at |y| in
      [0.15, 0.17] m, its x within 2 cm of the pile centre and its yaw within 0.1 rad of facing the pile
    - the broom's position, x in [-0.16, -0.12] m and y in [-0.06, 0.06] m, with its head within 0.5 rad
      of lying along x

    **Success Conditions:**
    - every dirt piece lies on the table over the floor of the target dustpan (between its mouth, its side
      walls and its back wall)
    """

    num_variations = 2

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        n = DUSTPAN_NAMES[variation]
        return [
            f"sweep dirt to the {n} dustpan",
            f"sweep the dirt up into the {n} dustpan",
            f"use the broom to brush the dirt into the {n} dustpan",
            f"clean up the dirt with the {n} pan",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return DUSTPAN_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.broom = build_broom(self.scene)
        self.dustpans = [build_dustpan(self.scene, "dustpan_short", SHORT_DUSTPAN),
                         build_dustpan(self.scene, "dustpan_tall", TALL_DUSTPAN)]
        self.dustpan_geometry = (SHORT_DUSTPAN, TALL_DUSTPAN)
        self.dirt = [build_dirt(self.scene, f"dirt_{i}") for i in range(N_DIRT)]
        self.dustpan_mouths = np.zeros((2, 2))
        self.dustpan_yaws = np.zeros(2)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        centre = np.array([rng.uniform(0.0, 0.06), rng.uniform(-0.05, 0.05)])
        offsets = sample_separated_xy(rng, N_DIRT, [-PILE_HALF] * 2, [PILE_HALF] * 2, 0.022)
        for piece, off in zip(self.dirt, offsets, strict=True):
            self._place(piece, [*(centre + off), DIRT_HALF], rng.uniform(-np.pi, np.pi))
        short_side = 1.0 if rng.rand() < 0.5 else -1.0  # +1: the short dustpan on the left (+y)
        for k, side in enumerate((short_side, -short_side)):
            mouth = np.array([centre[0] + rng.uniform(-0.02, 0.02), side * rng.uniform(0.15, 0.17)])
            yaw = side * np.pi / 2 + rng.uniform(-0.1, 0.1)
            self.dustpan_mouths[k], self.dustpan_yaws[k] = mouth, yaw
            self.dustpans[k].set_pose(sapien.Pose(p=[mouth[0], mouth[1], 0.0], q=yaw_quat(yaw)))
        broom_xy = [rng.uniform(-0.16, -0.12), rng.uniform(-0.06, 0.06)]
        self._place(self.broom, [*broom_xy, 0.0], rng.uniform(-0.5, 0.5))

    @staticmethod
    def _place(actor, position, yaw: float) -> None:
        actor.set_pose(sapien.Pose(p=list(position), q=yaw_quat(yaw)))
        actor.set_linear_velocity(torch.zeros((1, 3)))
        actor.set_angular_velocity(torch.zeros((1, 3)))

    def dirt_positions(self) -> np.ndarray:
        """Centres of the dirt pieces (n, 3)."""
        return np.stack([self.pose_of(p)[0] for p in self.dirt])

    def _dirt_in(self, k: int) -> np.ndarray:
        return in_dustpan(self.dirt_positions(), self.dustpan_mouths[k], self.dustpan_yaws[k],
                          self.dustpan_geometry[k])

    def _success(self) -> bool:
        return bool(np.all(self._dirt_in(self.variation)))

    def declare_objects(self) -> dict[str, NamedObject]:
        """The two dustpans by size (the middle of each one's floor), the named one the referent; the broom (its
        head and the top of its handle), which is grasped by the handle; the dirt (each piece)."""
        pans = {f"{name} dustpan": world_points(pan, [(g.depth / 2, 0, 0)])
                for name, pan, g in zip(DUSTPAN_NAMES, self.dustpans, self.dustpan_geometry, strict=True)}
        objects = choices(pans, f"{DUSTPAN_NAMES[self.variation]} dustpan")
        objects["broom"] = NamedObject(world_points(self.broom, [(0, 0, BROOM.head_half[2]), (0, 0, BROOM.handle_top)]),
                                       grasp=self.broom)
        objects["dirt"] = NamedObject(self.dirt_positions())
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        g = BROOM
        broom_pos, broom_quat = self.pose_of(self.broom)
        broom_yaw = _yaw_of(broom_quat)
        tcp_quat = self.pose_of(self.agent.tcp)[1]
        # The square handle can be pinched across either pair of faces; take the hand yaw nearest the
        # rest pose's so the wrist keeps room to turn the broom later.
        candidates = [quat_multiply(yaw_quat(broom_yaw + k * np.pi / 2), REST_DOWN) for k in range(4)]
        grasp_q = min(candidates, key=lambda q: float(quat_angle(q, REST_DOWN)))
        grasp = np.array([broom_pos[0], broom_pos[1], g.handle_top - GRASP_BELOW_TOP])
        yield from straight_hops(self.tcp_position(), grasp + [0, 0, 0.08], tcp_quat, grasp_q, True)
        yield Keypose(grasp, grasp_q, True)
        yield Keypose(grasp, grasp_q, False)  # pinch the handle
        yield Keypose(grasp + [0, 0, HOVER_CLEARANCE], grasp_q, False)  # lift the broom

        k = self.variation
        inward = np.array([np.cos(self.dustpan_yaws[k]), np.sin(self.dustpan_yaws[k])])
        goal_face = self.dustpan_mouths[k] + INSIDE_DEPTH * inward  # where the head's front face ends up
        for sweep in range(MAX_PASSES):
            dirt = self.dirt_positions()
            outside = ~self._dirt_in(k)
            if not outside.any():
                break
            pile = dirt[outside, :2]
            centre = pile.mean(axis=0)
            direction = goal_face - centre
            direction /= np.linalg.norm(direction)
            # Start behind the dirt piece farthest from the dustpan, along the sweep line.
            back = float(np.min((pile - centre) @ direction))
            start_face = centre + (back - DIRT_HALF * 1.5 - BEHIND_PILE) * direction
            head_yaw = float(np.arctan2(direction[1], direction[0])) + np.pi / 2
            hand_q, offset = self._hand_for_head(head_yaw)
            head_half_depth = g.head_half[1]
            start_head = start_face - head_half_depth * direction
            goal_head = goal_face - head_half_depth * direction
            tcp = self.tcp_position()
            if sweep > 0:  # lift out of the dustpan first
                yield Keypose([tcp[0], tcp[1], HOVER_CLEARANCE - offset[2]], self.pose_of(self.agent.tcp)[1], False)
                tcp = self.tcp_position()
            above = np.array([*(start_head - offset[:2]), HOVER_CLEARANCE - offset[2]])
            yield from straight_hops(tcp, above, self.pose_of(self.agent.tcp)[1], hand_q, False)
            low = np.array([above[0], above[1], SWEEP_CLEARANCE - offset[2]])
            yield Keypose(low, hand_q, False)  # head down behind the pile
            end = np.array([*(goal_head - offset[:2]), low[2]])
            yield from straight_hops(low, end, hand_q, hand_q, False)  # sweep into the dustpan
        tcp = self.tcp_position()
        yield Keypose([tcp[0], tcp[1], tcp[2] + 0.06], self.pose_of(self.agent.tcp)[1], False)  # lift out

    def _hand_for_head(self, head_yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The top-down hand orientation that turns the held broom's head to `head_yaw` (either way round),
        and the broom origin's offset from the TCP after that turn."""
        broom_pos, broom_quat = self.pose_of(self.broom)
        tcp_pos, tcp_quat = self.pose_of(self.agent.tcp)
        turn = _wrap(head_yaw - _yaw_of(broom_quat))
        if abs(turn) > np.pi / 2:
            turn = _wrap(turn + np.pi)
        hand_q = quat_multiply(yaw_quat(turn), tcp_quat)
        offset = quat_to_matrix(yaw_quat(turn)) @ (broom_pos - tcp_pos)
        return hand_q, offset



def wrong_outcome(env) -> None:
    """Put every piece of dirt, at rest, over the floor of the other dustpan."""
    base = env.unwrapped
    k = 1 - base.variation
    mouth, yaw = base.dustpan_mouths[k], base.dustpan_yaws[k]
    inward = np.array([np.cos(yaw), np.sin(yaw)])
    across = np.array([-inward[1], inward[0]])
    for i, piece in enumerate(base.dirt):
        xy = mouth + 0.06 * inward + (i - (N_DIRT - 1) / 2) * 0.03 * across
        base._place(piece, [xy[0], xy[1], DIRT_HALF], 0.0)
    hold = base.agent.robot.get_qpos()[0, :7].cpu().numpy()
    for _ in range(5):
        env.step(np.concatenate([hold, [1.0]]).astype(np.float32))
