"""`oracle`: the task's scripted expert, replayed as a policy through the evaluation loop.

It measures what the evaluation loop and the executors lose on their own: with a perfect
policy, every failure is the loop's or the executor's. The oracle declares
`needs_env = True`; the evaluator then calls `attach_env(env, executor)` after every reset,
before the first `act`. The oracle gives the env the kinematics hooks its expert reads
(`kinematics`, `joint_state`, exactly as `data.expert.run_expert` does) and starts the
task's `expert_keyposes()` generator lazily at the first `act` of the episode, so each
keypose is computed from the state the previous one left. Tasks know nothing of policies.
`needs_cameras = False`: the evaluator skips the camera renders and passes only
proprioception and the instruction.

`action_mode="trajectory"` turns each expert keypose into a `Trajectory` (a straight TCP line
from the current pose, one waypoint every `trajectory_step` metres / 0.1 rad, the gripper
change at the last waypoint), which exercises the trajectory executor in the same loop.

`act` returns None once the expert has no more keyposes; the evaluator ends the episode.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.geometry import quat_angle, quat_slerp
from maniskill_dda.observation import PosedObservation
from maniskill_dda.policies.base import Policy, PolicyConfig, register_policy

ACTION_MODES = ("keypose", "trajectory")


@dataclass
class OracleConfig(PolicyConfig):
    """The oracle needs no cameras; the ones named here only size the env the evaluator builds."""

    name: ClassVar[str] = "oracle"
    cameras: tuple[str, ...] = ("front",)
    image_size: int = 64
    nhist: int = 1
    action_mode: str = "keypose"  # "keypose": each expert keypose as is; "trajectory": a straight TCP line to it
    trajectory_step: float = 0.02  # metres between trajectory waypoints (action_mode="trajectory")

    def validate(self) -> None:
        """ValueError on an unknown action mode or a non-positive trajectory step."""
        super().validate()
        if self.action_mode not in ACTION_MODES:
            raise ValueError(f"config.action_mode must be one of {ACTION_MODES}, got '{self.action_mode}'")
        if not self.trajectory_step > 0:
            raise ValueError(f"config.trajectory_step must be > 0, got {self.trajectory_step}")


def keypose_to_trajectory(position: np.ndarray, quat: np.ndarray, gripper_open: bool, target: Keypose,
                          step: float = 0.02) -> Trajectory:
    """A straight TCP line from the current pose to `target`, gripper change at the last waypoint."""
    dist = float(np.linalg.norm(target.position - position))
    angle = float(quat_angle(quat, target.quat))
    n = max(1, int(np.ceil(max(dist / step, angle / 0.1))))
    ts = np.linspace(0.0, 1.0, n + 1)[1:]
    positions = position + ts[:, None] * (target.position - position)
    quats = quat_slerp(quat, target.quat, ts)
    gripper = np.full(n, bool(gripper_open))
    gripper[-1] = target.gripper_open
    return Trajectory(positions, quats, gripper)


@register_policy(OracleConfig, presets={"keypose": {"action_mode": "keypose"},
                                        "trajectory": {"action_mode": "trajectory"}})
class OraclePolicy(Policy):
    """Replays the env's scripted expert; see the module docstring for the protocol."""

    needs_env: ClassVar[bool] = True
    needs_cameras: ClassVar[bool] = False
    trainable: ClassVar[bool] = False

    def __init__(self, config: OracleConfig | None = None, stats: Any = None) -> None:
        super().__init__(config if config is not None else OracleConfig(), stats)
        self._env = None
        self._keyposes: Iterator[Keypose] | None = None
        self._gripper_open: bool | None = None

    def attach_env(self, env, executor) -> None:
        """Bind the (already reset) env and its keypose executor for the coming episode."""
        base = env.unwrapped
        base.kinematics, base.joint_state = executor.ik, executor.qpos
        self._env = base
        self.reset()

    def reset(self) -> None:
        """Forget the expert's plan; the next act() asks the env for a fresh one."""
        self._keyposes = None
        self._gripper_open: bool | None = None  # the last commanded state (a held object keeps fingers apart)

    def act(self, obs: PosedObservation) -> Keypose | Trajectory | None:
        """The expert's next keypose (or a straight trajectory to it); None once the expert is done."""
        if self._env is None:
            raise RuntimeError("the oracle needs the env: call attach_env(env, executor) after reset")
        if self._keyposes is None:
            self._keyposes = iter(self._env.expert_keyposes())
        try:
            keypose = next(self._keyposes)
        except StopIteration:
            return None
        current_open = obs.gripper_open > 0.5 if self._gripper_open is None else self._gripper_open
        self._gripper_open = keypose.gripper_open
        if self.config.action_mode == "keypose":
            return keypose
        return keypose_to_trajectory(obs.ee_position.astype(np.float64), obs.ee_quat.astype(np.float64),
                                     current_open, keypose, self.config.trajectory_step)
