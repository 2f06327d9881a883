"""RLB-StackBlocks-v1: stack N blocks of the named colour on the green platform (RLBench's stack_blocks)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import build_box_actor, set_color
from maniskill_dda.tasks.common.motion import straight_hops
from maniskill_dda.tasks.common.named_objects import NamedObject, choices
from maniskill_dda.tasks.common.palette import COLOR_NAMES, PALETTE, rgba
from maniskill_dda.tasks.common.panda_env import ROBOT_BASE
from maniskill_dda.tasks.common.poses import down_quat, nearest_symmetric_yaw, place_block, yaw_of
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

BLOCK_SIZE = 0.04
BLOCK_HALF = BLOCK_SIZE / 2
BLOCKS_PER_COLOR = 4
STACK_SIZES = (2, 3, 4)
PLATFORM_HALF = 0.05
PLATFORM_HALF_THICKNESS = 0.003
PLATFORM_TOP = 2 * PLATFORM_HALF_THICKNESS
PLATFORM_COLOR = rgba(COLOR_NAMES.index("green"))

XY_LOW, XY_HIGH = (-0.15, -0.25), (0.14, 0.25)
PLATFORM_LOW, PLATFORM_HIGH = (-0.06, -0.08), (0.04, 0.08)
BLOCK_SEPARATION = 0.085  # block centres: the open fingers reach ~5 cm either side of the grasped block
PLATFORM_SEPARATION = 0.11  # block centre to platform centre: room for the fingers around the stack
# Blocks lie within this distance of the platform (horizontally), so that each carry and each
# transit back is one straight line the executor can follow (<= 0.25 m).
MAX_FROM_PLATFORM = 0.22
MAX_REACH = 0.76  # top-down poses stay within this horizontal distance of the robot base

STACK_XY_TOL = 0.025  # each stacked block's centre to the stack's column (xy)
STACK_Z_TOL = 0.01
MAX_RESTING_SPEED = 0.2  # m/s: a resting stack reports a few cm/s of solver velocity

GRASP_DEPTH = 0.018  # TCP below the block top when grasping
ABOVE_Z = 0.12  # TCP height above a block before descending onto it
CARRY_CLEARANCE = 0.03  # held block bottom above the stack top (and the other blocks) while carrying
RELEASE_GAP = 0.004  # held block bottom above its level when the gripper opens
RETREAT = 0.08
STACK_HOP = 0.245  # just under the executor's 0.25 m straight-line limit


def decode_variation(variation: int) -> tuple[int, int]:
    """(palette colour index, number of blocks to stack) of a variation: colour = v // 3, N = 2 + v % 3."""
    return variation // len(STACK_SIZES), STACK_SIZES[variation % len(STACK_SIZES)]


def sample_layout(rng: np.random.RandomState, n_blocks: int, max_tries: int = 500) -> tuple[np.ndarray, np.ndarray]:
    """(platform xy (2,), block xys (n, 2)): blocks around the platform, separated and reachable.

    Blocks are placed one by one (rejection sampling); the whole layout restarts if one finds no place.
    """
    low, high = np.array(XY_LOW), np.array(XY_HIGH)
    base = np.array(ROBOT_BASE[:2])
    for _ in range(100):
        platform = rng.uniform(PLATFORM_LOW, PLATFORM_HIGH)
        box_low = np.maximum(low, platform - MAX_FROM_PLATFORM)
        box_high = np.minimum(high, platform + MAX_FROM_PLATFORM)
        blocks: list[np.ndarray] = []
        for _ in range(n_blocks):
            for _ in range(max_tries):
                c = rng.uniform(box_low, box_high)
                d = np.linalg.norm(c - platform)
                if not PLATFORM_SEPARATION <= d <= MAX_FROM_PLATFORM or np.linalg.norm(c - base) > MAX_REACH:
                    continue
                if blocks and np.min(np.linalg.norm(np.array(blocks) - c, axis=1)) < BLOCK_SEPARATION:
                    continue
                blocks.append(c)
                break
            else:
                break
        if len(blocks) == n_blocks:
            return platform, np.array(blocks)
    raise RuntimeError(f"could not place {n_blocks} blocks around the platform")


@register_task("RLB-StackBlocks-v1")
class StackBlocksEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    Eight 4 cm cubes lie on the table, four of the named colour and four of another colour, around a thin
    green square platform. The robot must stack N (2, 3 or 4) blocks of the named colour on the platform,
    one on top of another.

    **Randomizations:**
    - the variation (target colour, one of the 20 palette colours, times N in {2, 3, 4}; colour = v // 3 and
      N = 2 + v % 3) and the instruction paraphrase, from the episode seed
    - the distractor colour, another palette colour
    - the platform's position, x in [-0.06, 0.04] m and y in [-0.08, 0.08] m
    - the blocks' positions, x in [-0.15, 0.14] m and y in [-0.25, 0.25] m, at most 0.76 m from the robot base,
      0.11 to 0.22 m from the platform centre and pairwise at least 0.085 m apart, and their yaws
    - the order in which the expert picks the target blocks

    **Success Conditions:**
    - N blocks of the named colour stand on the platform in one column: their centres lie over the platform,
      within 2.5 cm (xy) of the lowest one, at the heights of stack levels 0..N-1 (within 1 cm); none of them
      is grasped and none moves faster than 0.2 m/s
    """

    num_variations = len(PALETTE) * len(STACK_SIZES)
    # Five keyposes a block and a final retreat, plus a hop or so for the first move (N = 4: ~22);
    # RLBench allows 25 predictions per episode.

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        color, n = decode_variation(variation)
        c = COLOR_NAMES[color]
        return [
            f"stack {n} {c} blocks",
            f"place {n} of the {c} cubes on top of each other",
            f"pick up and set down {n} {c} blocks on top of each other",
            f"build a tall tower out of {n} {c} cubes",
            f"arrange {n} {c} blocks in a vertical stack on the table top",
            f"set {n} {c} cubes on top of each other",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        color, n = decode_variation(variation)
        return f"{n} {COLOR_NAMES[color]}"

    @property
    def target_color(self) -> int:
        """Palette index of the colour to stack."""
        return decode_variation(self.variation)[0]

    @property
    def stack_size(self) -> int:
        """How many target blocks must be stacked (N)."""
        return decode_variation(self.variation)[1]

    def _load_objects(self, options: dict) -> None:
        half = [BLOCK_HALF] * 3
        self.blocks = [
            build_box_actor(self.scene, f"block_{i}", half, rgba(0),
                            initial_pose=sapien.Pose(p=[0.3, -0.3 + 0.06 * i, BLOCK_HALF]))
            for i in range(2 * BLOCKS_PER_COLOR)
        ]
        self.platform = build_box_actor(self.scene, "platform", [PLATFORM_HALF, PLATFORM_HALF,
                                        PLATFORM_HALF_THICKNESS], PLATFORM_COLOR, kind="kinematic",
                                        initial_pose=sapien.Pose(p=[0.0, 0.0, PLATFORM_HALF_THICKNESS]))
        self.distractor_color = 1
        self.platform_xy = np.zeros(2)
        self.pick_order = list(range(BLOCKS_PER_COLOR))

    @property
    def target_blocks(self) -> list:
        """The blocks of the instructed colour."""
        return self.blocks[:BLOCKS_PER_COLOR]

    @property
    def distractor_blocks(self) -> list:
        """The blocks of the other colour."""
        return self.blocks[BLOCKS_PER_COLOR:]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        others = [i for i in range(len(PALETTE)) if i != self.target_color]
        self.distractor_color = int(others[rng.randint(len(others))])
        for block in self.target_blocks:
            set_color(block, rgba(self.target_color))
        for block in self.distractor_blocks:
            set_color(block, rgba(self.distractor_color))
        platform, xy = sample_layout(rng, len(self.blocks))
        yaws = rng.uniform(-np.pi, np.pi, size=len(self.blocks))
        # Which target block the expert takes first, second, ... (drawn here so demos vary by seed).
        self.pick_order = [int(i) for i in rng.permutation(BLOCKS_PER_COLOR)]
        self.platform_xy = platform
        self.platform.set_pose(sapien.Pose(p=[platform[0], platform[1], PLATFORM_HALF_THICKNESS]))
        for block, (x, y), yaw in zip(self.blocks, xy, yaws, strict=True):
            place_block(block, np.array([x, y, BLOCK_HALF]), yaw)

    # ------------------------------------------------------------- success
    def stacked_on_platform(self, blocks: list) -> int:
        """How many of `blocks` form a resting column on the platform from level 0 up (gaps end it)."""
        on = []
        for block in blocks:
            pos, _ = self.pose_of(block)
            if np.all(np.abs(pos[:2] - self.platform_xy) <= PLATFORM_HALF):
                on.append((pos, block))
        on.sort(key=lambda e: e[0][2])
        count = 0
        for level, (pos, block) in enumerate(on):
            if abs(pos[2] - (PLATFORM_TOP + (level + 0.5) * BLOCK_SIZE)) > STACK_Z_TOL:
                break
            if np.linalg.norm(pos[:2] - on[0][0][:2]) > STACK_XY_TOL:
                break
            if bool(self.agent.is_grasping(block)[0]):
                break
            if float(torch.linalg.norm(block.linear_velocity[0])) > MAX_RESTING_SPEED:
                break
            count += 1
        return count

    def _success(self) -> bool:
        return self.stacked_on_platform(self.target_blocks) >= self.stack_size

    def declare_objects(self) -> dict[str, NamedObject]:
        """The blocks of the named colour as one group (the referent: any of them will do) and those of the
        other colour as another (the distractor), one point per block (its centre) and each block grasped;
        the platform (its top centre), which the stack stands on."""
        def group(blocks: list) -> tuple[np.ndarray, tuple]:
            return np.stack([self.pose_of(b)[0] for b in blocks]), tuple(blocks)

        named, other = f"{COLOR_NAMES[self.target_color]} blocks", f"{COLOR_NAMES[self.distractor_color]} blocks"
        points = {named: group(self.target_blocks), other: group(self.distractor_blocks)}
        objects = choices({k: v[0] for k, v in points.items()}, named, grasp={k: v[1] for k, v in points.items()})
        objects["platform"] = NamedObject([*self.platform_xy, PLATFORM_TOP])
        return objects

    # ------------------------------------------------------------- expert
    def expert_keyposes(self) -> Iterator[Keypose]:
        n = self.stack_size
        order = [self.target_blocks[i] for i in self.pick_order[:n]]
        quat = self.pose_of(self.agent.tcp)[1]
        stack_xy = np.array(self.platform_xy, float)
        for k, block in enumerate(order):
            pos, block_quat = self.pose_of(block)
            # Fingers across a pair of faces: of the 4 such yaws the one nearest the rest pose's.
            grasp_q = down_quat(nearest_symmetric_yaw(yaw_of(block_quat), np.pi / 2))
            grasp = np.array([pos[0], pos[1], pos[2] + BLOCK_HALF - GRASP_DEPTH])
            tcp = self.tcp_position()
            # Pure translation (no turn): the open fingers leave the block just stacked along the hand's
            # x axis, which the previous carry pointed at this block.
            yield from straight_hops(tcp, [pos[0], pos[1], max(ABOVE_Z, tcp[2] + 0.02)], quat, gripper_open=True,
                                     max_hop=STACK_HOP)
            yield Keypose(grasp, grasp_q, False)  # descend (turning about the vertical) and close
            # Turn the hand while lifting so that its x axis points from the stack to the next block: the
            # move there after release then slides the open fingers past the block's faces.
            if k + 1 < n:
                nxt = self.pose_of(order[k + 1])[0][:2] - stack_xy
                quat = down_quat(nearest_symmetric_yaw(float(np.arctan2(nxt[1], nxt[0])), np.pi))
            else:
                quat = grasp_q
            stack_top = PLATFORM_TOP + k * BLOCK_SIZE
            highest = max(stack_top, BLOCK_SIZE)  # the stack's top or the other blocks' tops
            lift_z = highest + CARRY_CLEARANCE + BLOCK_HALF + (grasp[2] - pos[2])
            yield Keypose([grasp[0], grasp[1], lift_z], quat, False)
            # Place by where the block actually sits in the hand, not where it was grasped.
            offset = self.pose_of(block)[0] - self.tcp_position()
            level = np.array([stack_xy[0], stack_xy[1], stack_top + BLOCK_HALF + RELEASE_GAP])
            release = level - offset
            yield from straight_hops(self.tcp_position(), [release[0], release[1], lift_z], quat, gripper_open=False,
                                     max_hop=STACK_HOP)
            yield Keypose(release, quat, True)  # lower onto the stack and let go
            # The next block goes on the one just placed (the column may sit a little off the centre).
            stack_xy = self.pose_of(block)[0][:2]
        yield Keypose(self.tcp_position() + [0, 0, RETREAT], quat, True)


def wrong_outcome(env) -> None:
    """Stack N blocks of the distractor colour on the platform (the right tower, the wrong colour)."""
    base = env.unwrapped
    x, y = base.platform_xy
    for level, block in enumerate(base.distractor_blocks[: base.stack_size]):
        place_block(block, np.array([x, y, PLATFORM_TOP + (level + 0.5) * BLOCK_SIZE + 0.001]), 0.0)
    hold = np.concatenate([base.agent.robot.get_qpos()[0, :7].cpu().numpy(), [1.0]]).astype(np.float32)
    for _ in range(5):
        env.step(hold)
