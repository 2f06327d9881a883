"""RLB-SlideBlock-v1: slide a block into the zone of the named colour (RLBench's slide_block_to_color_target)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import sapien
import torch
from maniskill_dda.tasks.common.builders import build_box_actor, build_zone, yaw_quat
from maniskill_dda.tasks.common.named_objects import NamedObject, choices
from maniskill_dda.tasks.common.palette import COLOR_NAMES, rgba
from maniskill_dda.tasks.common.panda_env import TOP_DOWN
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose
from maniskill_dda.geometry import quat_angle, quat_multiply

BLOCK_HALF = 0.025
ZONE_HALF = 0.05
ZONE_DISTANCE = 0.15  # block centre to each zone centre
ZONE_COLORS = ("green", "blue", "rose", "yellow")
ZONE_LABELS = ("green", "blue", "pink", "yellow")  # the words the instructions use
BLOCK_COLOR = [0.75, 0.75, 0.75, 1.0]
# Gap between the block face and the TCP when the closed fingers touch it (half the finger pad depth).
FINGER_HALF_DEPTH = 0.012
PUSH_HEIGHT = 0.02  # TCP height while pushing: about the block's mid-height, fingertips clear of the table
HOVER_HEIGHT = 0.12


def push_quat(direction: np.ndarray, current: np.ndarray) -> np.ndarray:
    """TCP pointing down with the finger line perpendicular to the xy push `direction`.

    The closed fingers are symmetric, so of the two such orientations (half a turn apart about z) the one nearer
    the `current` TCP orientation is taken: a short wrist turn keeps joint 7 inside its limits.
    """
    yaw = float(np.arctan2(direction[1], direction[0]))
    candidates = [quat_multiply(yaw_quat(yaw + k * np.pi), TOP_DOWN) for k in (0, 1)]
    return min(candidates, key=lambda q: float(quat_angle(q, current)))


def zone_layout(centre: np.ndarray, rotation: float) -> np.ndarray:
    """The 4 zone centres (4, 2): around `centre` at ZONE_DISTANCE, on the sides of a square rotated by `rotation`."""
    angles = rotation + np.arange(4) * np.pi / 2
    return centre[None] + ZONE_DISTANCE * np.stack([np.cos(angles), np.sin(angles)], -1)


@register_task("RLB-SlideBlock-v1")
class SlideBlockEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A block lies on the table among four flat coloured target squares (green, blue, pink and yellow), one on
    each side of it. The robot must push the block, without grasping it, into the square of the named colour.

    **Randomizations:**
    - the variation (target colour) and the instruction paraphrase, from the episode seed
    - the block's position, x in [-0.05, 0.08] m and y in [-0.1, 0.1] m, and its yaw in [-pi/4, pi/4] rad
    - the layout of the squares: centred on the block at 0.15 m, rotated as a whole by a yaw in [-pi/4, pi/4] rad,
      with a random assignment of the four colours to the four sides

    **Success Conditions:**
    - the block's centre (xy) lies inside the target square and the block rests on the table
    """

    num_variations = 4

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        c = ZONE_LABELS[variation]
        return [
            f"slide the block to {c} target",
            f"push the block until it is sitting on top of the {c} target",
            f"slide the block towards the {c} plane",
            f"cover the {c} target with the block by pushing the block in its direction",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return ZONE_LABELS[variation]

    def _load_objects(self, options: dict) -> None:
        self.block = build_box_actor(self.scene, "block", [BLOCK_HALF] * 3, BLOCK_COLOR,
                                     initial_pose=sapien.Pose(p=[0.0, 0.0, BLOCK_HALF]))
        self.zones = [build_zone(self.scene, f"zone_{name}", ZONE_HALF, rgba(COLOR_NAMES.index(name)))
                      for name in ZONE_COLORS]

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        centre = np.array([rng.uniform(-0.05, 0.08), rng.uniform(-0.1, 0.1)])
        block_yaw = rng.uniform(-np.pi / 4, np.pi / 4)
        rotation = rng.uniform(-np.pi / 4, np.pi / 4)
        sides = rng.permutation(4)  # sides[k]: the side of the square that zone k (colour k) takes
        self.zone_centres = zone_layout(centre, rotation)[sides]
        self.zone_yaw = rotation
        for zone, (x, y) in zip(self.zones, self.zone_centres, strict=True):
            zone.set_pose(sapien.Pose(p=[x, y, 0.002], q=yaw_quat(rotation)))
        self._place_block(np.array([*centre, BLOCK_HALF]), block_yaw)

    def _place_block(self, position: np.ndarray, yaw: float) -> None:
        self.block.set_pose(sapien.Pose(p=list(position), q=yaw_quat(yaw)))
        self.block.set_linear_velocity(torch.zeros((1, 3)))
        self.block.set_angular_velocity(torch.zeros((1, 3)))

    def target_zone_centre(self) -> np.ndarray:
        """xy centre of the zone of the current variation's colour."""
        return self.zone_centres[self.variation]

    def _in_zone(self, zone: int) -> bool:
        pos, _ = self.pose_of(self.block)
        offset = pos[:2] - self.zone_centres[zone]
        c, s = np.cos(self.zone_yaw), np.sin(self.zone_yaw)
        local = np.array([c * offset[0] + s * offset[1], -s * offset[0] + c * offset[1]])
        return bool(np.all(np.abs(local) <= ZONE_HALF))

    def _success(self) -> bool:
        pos, _ = self.pose_of(self.block)
        on_table = abs(pos[2] - BLOCK_HALF) < 0.01
        return on_table and self._in_zone(self.variation)

    def declare_objects(self) -> dict[str, NamedObject]:
        """The four zones by the instructions' colour words (their centres), the named one the referent; the
        block, which is pushed, not grasped."""
        zones = {f"{label} target": [x, y, 0.002] for label, (x, y) in zip(ZONE_LABELS, self.zone_centres, strict=True)}
        objects = choices(zones, f"{ZONE_LABELS[self.variation]} target")
        objects["block"] = NamedObject(self.pose_of(self.block)[0])
        return objects

    def expert_keyposes(self) -> Iterator[Keypose]:
        block, _ = self.pose_of(self.block)
        goal = self.target_zone_centre()
        direction = goal - block[:2]
        direction /= np.linalg.norm(direction)
        q = push_quat(direction, self.pose_of(self.agent.tcp)[1])
        contact = BLOCK_HALF + FINGER_HALF_DEPTH
        start = block[:2] - (contact + 0.03) * direction
        # Above the side opposite the target; the fingers close once there (closing in place would be a
        # zero-length move, which the executor cannot plan).
        yield Keypose([*start, HOVER_HEIGHT], q, False)
        yield Keypose([*start, PUSH_HEIGHT], q, False)  # lower to the block's mid-height
        yield Keypose([*(goal - contact * direction), PUSH_HEIGHT], q, False)  # push
        # If the block fell short (slip, rotation), push on along the same line by what it still lacks.
        block, _ = self.pose_of(self.block)
        shortfall = float(np.dot(goal - block[:2], direction))
        tcp = self.tcp_position()
        if shortfall > 0.01:  # a near-zero move cannot be planned
            tcp[:2] += shortfall * direction
            yield Keypose([*tcp[:2], PUSH_HEIGHT], q, False)
        tcp = self.tcp_position()
        yield Keypose([tcp[0], tcp[1], HOVER_HEIGHT], q, False)  # lift clear


def wrong_outcome(env) -> None:
    """Put the block, at rest, at the centre of a zone of another colour than the target."""
    base = env.unwrapped
    wrong = (base.variation + 1) % base.num_variations
    x, y = base.zone_centres[wrong]
    base._place_block(np.array([x, y, BLOCK_HALF]), 0.0)
    hold = base.agent.robot.get_qpos()[0, :7].cpu().numpy()
    for _ in range(5):
        env.step(np.concatenate([hold, [1.0]]).astype(np.float32))
