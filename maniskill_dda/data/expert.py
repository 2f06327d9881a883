"""Run a task's scripted expert through the keypose executor."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import gymnasium as gym

from maniskill_dda.actions import Keypose
from maniskill_dda.control import ExecutionOutcome, KeyposeExecutor


@dataclass
class ExpertRun:
    """The result of one expert attempt."""

    success: bool
    keyposes: list[Keypose] = field(default_factory=list)
    keypose_steps: list[int] = field(default_factory=list)  # env step index at which each keypose ended
    outcomes: list[ExecutionOutcome] = field(default_factory=list)
    failure: str | None = None
    seconds: float = 0.0


def run_expert(
    env: gym.Env,
    executor: KeyposeExecutor,
    on_keypose: Callable[[int], None] | None = None,
    mid_episode: bool = False,
) -> ExpertRun:
    """Execute the expert of the (already reset) `env` keypose by keypose.

    `on_keypose(k)` is called after keypose k is executed (e.g. to render an observation).
    The attempt stops at the first planning failure or after the task's `max_keyposes`.
    `mid_episode=True` continues an episode (the next subtask of a chain): the executor keeps its
    gripper command instead of starting a new episode (a held block's width reads as half open).
    """
    base = env.unwrapped
    if not mid_episode:
        executor.reset()
    base.kinematics, base.joint_state = executor.ik, executor.qpos
    start = time.perf_counter()
    run = ExpertRun(success=False)
    steps = 0
    for k, keypose in enumerate(base.expert_keyposes()):
        if k >= base.max_keyposes:
            run.failure = f"expert exceeded max_keyposes={base.max_keyposes}"
            break
        outcome = executor.execute(keypose)
        run.outcomes.append(outcome)
        if outcome.failure in ("ik_failed", "planning_failed", "collision"):
            run.failure = f"keypose {k}: {outcome.failure} ({outcome.detail})"
            break
        steps += outcome.steps
        run.keyposes.append(keypose)
        run.keypose_steps.append(steps)
        if on_keypose is not None:
            on_keypose(k)
    run.success = run.failure is None and bool(base.evaluate()["success"][0])
    if run.failure is None and not run.success:
        run.failure = "task not solved after the last keypose"
    run.seconds = time.perf_counter() - start
    return run
