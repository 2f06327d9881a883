"""RLB-OpenDrawer-v1: open the top, middle or bottom drawer of a cabinet."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from maniskill_dda.tasks.common.cabinet import (
    DRAWER_NAMES,
    build_cabinet,
    choose_handle_pitch,
    drawer_objects,
    drawer_qpos,
    handle_grasp_frame,
    handle_grasp_quat,
    place_cabinet,
)
from maniskill_dda.tasks.common.named_objects import NamedObject
from maniskill_dda.tasks.common.registry import register_task
from maniskill_dda.tasks.rlbench.base import RLBenchMirrorEnv

from maniskill_dda.actions import Keypose

OPEN_THRESHOLD = 0.15  # metres of travel (of 0.25)


@register_task("RLB-OpenDrawer-v1")
class OpenDrawerEnv(RLBenchMirrorEnv):
    """
    **Task Description:**
    A cabinet with three drawers (top, middle, bottom) stands on the table. The robot must
    grasp the handle of the named drawer and pull it open.

    **Randomizations:**
    - the variation (target drawer) and the instruction paraphrase, from the episode seed
    - the cabinet's position, x in [0.22, 0.28] m (front face) and y in [-0.12, 0.12] m, and its yaw in
      [-0.3, 0.3] rad

    **Success Conditions:**
    - the target drawer is open by at least 0.15 m (of 0.25 m travel)
    """

    num_variations = 3

    @classmethod
    def instructions(cls, variation: int) -> list[str]:
        d = DRAWER_NAMES[variation]
        return [
            f"open the {d} drawer",
            f"grip the {d} handle and pull the {d} drawer open",
            f"slide the {d} drawer open",
        ]

    @classmethod
    def variation_name(cls, variation: int) -> str:
        return DRAWER_NAMES[variation]

    def _load_objects(self, options: dict) -> None:
        self.cabinet = build_cabinet(self.scene)

    def _initialize_task(self, rng: np.random.RandomState, options: dict) -> None:
        x = rng.uniform(0.22, 0.28)
        y = rng.uniform(-0.12, 0.12)
        yaw = rng.uniform(-0.3, 0.3)
        # x is the cabinet front; the articulation origin is the footprint centre.
        centre = np.array([x, y]) + 0.15 * np.array([np.cos(yaw), np.sin(yaw)])
        place_cabinet(self.cabinet, centre[0], centre[1], yaw)

    def _success(self) -> bool:
        return drawer_qpos(self.cabinet, self.variation) >= OPEN_THRESHOLD

    def declare_objects(self) -> dict[str, NamedObject]:
        """The three drawers (each its handle and its tray), the named one the referent (`drawer_objects`)."""
        return drawer_objects(self.cabinet, self.variation)

    def expert_keyposes(self) -> Iterator[Keypose]:
        handle, inward = handle_grasp_frame(self.cabinet, self.variation)
        pitch = choose_handle_pitch(handle, inward, 0.10, 0.21, self.kinematics, self.joint_state)
        q = handle_grasp_quat(handle, inward, pitch)
        yield Keypose(handle - 0.10 * inward, q, True)  # pre-grasp, in front of the handle
        yield Keypose(handle, q, False)  # grasp
        yield Keypose(handle - 0.21 * inward, q, False)  # pull along the rail
        yield Keypose(handle - 0.21 * inward, q, True)  # release
        yield Keypose(handle - 0.27 * inward + np.array([0.0, 0.0, 0.03]), q, True)  # retreat


def wrong_outcome(env) -> None:
    """Open a drawer other than the target one (for tests of the success condition)."""
    base = env.unwrapped
    qpos = np.zeros(3, dtype=np.float32)
    qpos[(base.variation + 1) % 3] = 0.2
    base.cabinet.set_qpos(qpos[None])
