"""Shared fixtures: one env per task and module, reused across tests (creating one costs ~1 s)."""

from __future__ import annotations

import gymnasium as gym
import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.common.registry import FAMILIES

import maniskill_dda  # noqa: F401  (registers the tasks)
from maniskill_dda.control import KeyposeExecutor

#: the single-instruction (RLBench-mirror) tasks
TASK_IDS = sorted(TASKS)
#: every registered task of every family (CALVIN's play table too): what the generic task tests cover
ALL_TASK_IDS = sorted(t for tasks in FAMILIES.values() for t in tasks)


@pytest.fixture(scope="module")
def env_cache():
    envs: dict = {}

    def get(task: str, **kwargs):
        key = (task, tuple(sorted(kwargs.items())))
        if key not in envs:
            kwargs.setdefault("obs_mode", "rgb+depth+segmentation")
            kwargs.setdefault("render_every_step", False)
            kwargs.setdefault("cameras", tuple(get_task(task).available_cameras[:1]))
            env = gym.make(task, **kwargs)
            envs[key] = (env, KeyposeExecutor(env))
        return envs[key]

    yield get
    for env, _ in envs.values():
        env.close()
