"""Shared fixtures: one env per task and module, reused across tests (creating one costs ~1 s)."""

from __future__ import annotations

import gymnasium as gym
import pytest
from maniskill_dda.tasks import TASKS

import maniskill_dda  # noqa: F401  (registers the tasks)
from maniskill_dda.control import KeyposeExecutor

TASK_IDS = sorted(TASKS)


@pytest.fixture(scope="module")
def env_cache():
    envs: dict = {}

    def get(task: str, **kwargs):
        key = (task, tuple(sorted(kwargs.items())))
        if key not in envs:
            kwargs.setdefault("obs_mode", "rgb+depth+segmentation")
            kwargs.setdefault("render_every_step", False)
            kwargs.setdefault("cameras", ("front",))
            env = gym.make(task, **kwargs)
            envs[key] = (env, KeyposeExecutor(env))
        return envs[key]

    yield get
    for env, _ in envs.values():
        env.close()
