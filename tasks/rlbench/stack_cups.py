"""RLB-StackCups-v1: stack the other two cups on top of the cup of the named colour (RLBench's stack_cups)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import torch
from maniskill_dda.tasks.common.builders import sample_separated_xy, set_color, yaw_quat
from maniskill_dda.tasks.common.cups import (
    GRASP_DEPTH,
    CupSpec,
    build_cup,
    pick_cup,
)
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import DISTRACTOR, OTHER, REFERENT, NamedObject, along, world_points
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import nearest_symmetric_yaw, place_actor, tilt_of, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

CUP = CupSpec()  # tapered: 4.2 cm across at the bottom, 6.2 cm at the rim, 7 cm tall
NEST = CUP.nest_offset  # ~2.8 cm: a nested cup's bottom above the bottom of the cup it sits in

XY_LOW, XY_HIGH = (-0.15, -0.25), (0.14, 0.25)
MIN_SEPARATION = 0.15
MAX_REACH = 0.76  # top-down poses stay within this horizontal distance of the robot base

STACK_XY_TOL = 0.02  # a stacked cup's centre to the target cup's axis (xy)
STACK_Z_MIN = 0.5 * NEST  # a stacked cup's bottom above the target cup's bottom: at least ...
STACK_Z_MAX = 2 * NEST + 0.03  # ... and at most (the second cup nests in the first)
TILT_TOL = np.deg2rad(15.0)
MAX_RESTING_SPEED = 0.2

CARRY_CLEARANCE = 0.025  # held cup's bottom above every rim while carrying
RELEASE_GAP = 0.006  # held cup's bottom above its nested rest height when the gripper opens
RETREAT = 0.08


@register_task("RLB-StackCups-v1")
class StackCupsEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Three open-top tapered cups of different colours stand upright on the table. The robot must stack
    the other two cups on top of the cup of the named colour, nesting each inside the one below.

    **Randomizations:**
    - the variation (the base cup's colour, one of the 20 palette colours) and the instruction paraphrase,
      from the episode seed
    - the other two cups' colours, two further distinct palette colours
    - the cups' positions, x in [-0.15, 0.14] m and y in [-0.25, 0.25] m, at most 0.76 m from the robot base
      and pairwise at least 0.15 m apart, and their yaws
    - the order in which the expert stacks the other two cups

    **Success Conditions:**
    - both other cups rest on the target cup: each one's axis lies within 2 cm (xy) of the target cup's
      axis, its bottom is 1.4 to 8.7 cm above the target cup's bottom (nested in it, or in the cup nested
      in it), it is tilted by less than 15 degrees and moves slower than 0.2 m/s, and it is not grasped;
      the target cup stands upright (tilt under 15 degrees). RLBench asks for both cups inside a proximity
      sensor at the target cup, a region of similar size.
    """

    num_variations = len(PALETTE)

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = COLOR_NAMES[variation]
        return [
            f"stack the other cups on top of the {c} cup",
            f"place two of the cups onto the odd cup out, the {c} one",
            f"put the remaining two cups on top of the {c} cup",
            f"pick up and set the other cups down into the {c} cup",
            f"create a stack of cups with the {c} cup as its base",
            f"keeping the {c} cup on the table, stack the other two onto it",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return COLOR_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.cups = [build_cup(self.scene, f"cup_{i}", CUP, rgba(i)) for i in range(3)]
        self.other_colors = (1, 2)
        self.stack_order = [1, 2]

    @property
    def target_cup(self):
        """The cup of the instructed colour (the base of the stack)."""
        return self.cups[0]

    @property
    def other_cups(self) -> list:
        """The two cups to stack on the target."""
        return self.cups[1:]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        others = [i for i in range(len(PALETTE)) if i != self.variation]
        picks = rng.choice(len(others), size=2, replace=False)
        self.other_colors = (int(others[picks[0]]), int(others[picks[1]]))
        set_color(self.target_cup, rgba(self.variation))
        for cup, color in zip(self.other_cups, self.other_colors, strict=True):
            set_color(cup, rgba(color))
        base = np.array(ROBOT_BASE[:2])
        for _ in range(1000):
            xy = sample_separated_xy(rng, 3, XY_LOW, XY_HIGH, MIN_SEPARATION)
            if np.all(np.linalg.norm(xy - base, axis=1) <= MAX_REACH):
                break
        else:
            raise RuntimeError("could not place the cups within reach")
        yaws = rng.uniform(-np.pi, np.pi, size=3)
        self.stack_order = [int(i) for i in 1 + rng.permutation(2)]
        for cup, (x, y), yaw in zip(self.cups, xy, yaws, strict=True):
            place_actor(cup, [x, y, 0.0], yaw_quat(yaw))

    # ------------------------------------------------------------- success
    def stacked_on(self, base_cup, cups: list) -> bool:
        """Whether every cup in `cups` rests on (nested in) `base_cup`, which stands upright."""
        base_pos, base_quat = self.pose_of(base_cup)
        if tilt_of(base_quat) > TILT_TOL:
            return False
        for cup in cups:
            pos, quat = self.pose_of(cup)
            if np.linalg.norm(pos[:2] - base_pos[:2]) > STACK_XY_TOL:
                return False
            if not STACK_Z_MIN <= pos[2] - base_pos[2] <= STACK_Z_MAX or tilt_of(quat) > TILT_TOL:
                return False
            if bool(self.agent.is_grasping(cup)[0]):
                return False
            if float(torch.linalg.norm(cup.linear_velocity[0])) > MAX_RESTING_SPEED:
                return False
        return True

    def _success(self) -> bool:
        return self.stacked_on(self.target_cup, self.other_cups)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three cups by colour (their axes, bottom to rim), each grasped by its rim; the named cup, the base
        of the stack, is the referent. The other two are to be picked up, so going to one is no mistake; only
        while a cup is held is an other cup not yet stacked on the named one a distractor (the wrong base)."""
        axis = along((0, 0, 0), (0, 0, CUP.height), 3)
        holding = any(bool(self.agent.is_grasping(cup)[0]) for cup in self.cups)
        objects = {f"{COLOR_NAMES[self.variation]} cup": NamedObject(world_points(self.target_cup, axis), REFERENT,
                                                                      self.target_cup)}
        for cup, color in zip(self.other_cups, self.other_colors, strict=True):
            role = DISTRACTOR if holding and not self.stacked_on(self.target_cup, [cup]) else OTHER
            objects[f"{COLOR_NAMES[color]} cup"] = NamedObject(world_points(cup, axis), role, cup)
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        quat = self.pose_of(self.agent.tcp)[1]
        top = self.target_cup  # the cup the next one nests in
        for index in self.stack_order:
            cup = self.cups[index]
            pos, cup_quat = self.pose_of(cup)
            # Fingers across a pair of opposite wall segments, turned as little as possible from the rest pose.
            yaw = nearest_symmetric_yaw(yaw_of(cup_quat), 2 * np.pi / CUP.segments)
            rims = [self.pose_of(c)[0][2] + CUP.height for c in self.cups if c is not cup]
            carry_bottom = max(rims) + CARRY_CLEARANCE
            lift_z = carry_bottom + CUP.height - GRASP_DEPTH
            yield from pick_cup(self, cup, CUP, yaw, lift_z, quat)
            quat = self.pose_of(self.agent.tcp)[1]
            # Place by where the cup actually sits in the hand, not where it was grasped.
            offset = self.pose_of(cup)[0] - self.tcp_position()
            top_pos = self.pose_of(top)[0]
            seat = np.array([top_pos[0], top_pos[1], top_pos[2] + NEST + RELEASE_GAP])
            release = seat - offset
            yield from straight_hops(self.tcp_position(), [release[0], release[1], lift_z], quat, gripper_open=False)
            yield Keypose(release, quat, True)  # lower into the cup below and let go
            top = cup
            # Straight up until the open fingers clear the stack before moving anywhere else.
            yield Keypose(release + [0, 0, RETREAT], quat, True)


def wrong_outcome(env) -> None:
    """Nest the target cup and the other remaining cup in one of the other cups (the wrong base)."""
    base = env.unwrapped
    bottom = base.other_cups[0]
    pos, _ = base.pose_of(bottom)
    for level, cup in enumerate([base.target_cup, base.other_cups[1]], start=1):
        place_actor(cup, [pos[0], pos[1], pos[2] + level * NEST + 0.002])
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
