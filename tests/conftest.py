"""Shared fixtures: one env per task and module, reused across tests (creating one costs ~1 s)."""

from __future__ import annotations

from collections import Counter

import gymnasium as gym
import pytest
from maniskill_dda.tasks import TASKS, get_task
from maniskill_dda.tasks.common.registry import FAMILIES

import maniskill_dda  # noqa: F401  (registers the tasks)
from maniskill_dda.control import KeyposeExecutor
from maniskill_dda.heap import freeze_heap

#: the single-instruction (RLBench-mirror) tasks
TASK_IDS = sorted(TASKS)
#: every registered task of every family (CALVIN's play table too): what the generic task tests cover
ALL_TASK_IDS = sorted(t for tasks in FAMILIES.values() for t in tasks)


@pytest.fixture(scope="module")
def env_cache():
    freeze_heap()  # before this module's envs exist: their resets then skip the imports in ManiSkill's gc.collect
    envs: dict = {}

    def get(task: str, **kwargs):
        key = (task, tuple(sorted(kwargs.items())))
        if key not in envs:
            kwargs.setdefault("obs_mode", "rgb+depth+segmentation")
            kwargs.setdefault("render_every_step", False)
            # as the evaluator makes them: success is tested when asked (the expert asks once, at its end)
            kwargs.setdefault("success_every_step", False)
            kwargs.setdefault("reward_mode", "none")
            kwargs.setdefault("cameras", tuple(get_task(task).available_cameras[:1]))
            env = gym.make(task, **kwargs)
            envs[key] = (env, KeyposeExecutor(env))
        return envs[key]

    yield get
    for env, _ in envs.values():
        env.close()


def pytest_collection_modifyitems(config, items):
    """Group the tests for ``pytest -n N --dist loadgroup``: one worker runs a whole module, so its
    module-scoped fixtures are built once. A module whose tests are parametrised by task and whose
    fixtures are per task sets ``XDIST_GROUP_BY = "task"``: each task is then a unit of its own,
    so the long per-task tests spread over the workers instead of ending the run on one."""
    groups: dict[str, str] = {}
    fine: set[str] = set()
    for item in items:
        group = item.module.__name__
        by = getattr(item.module, "XDIST_GROUP_BY", None)
        params = getattr(getattr(item, "callspec", None), "params", {})
        if by in params:
            group += f":{params[by]}"
            fine.add(group)
        groups[item.nodeid] = group
        item.add_marker(pytest.mark.xdist_group(group))
    # With --no-loadscope-reorder the workers take groups in this order: whole modules first (a module
    # of one long test too; xdist's own order, by test count, would leave those for last), then the
    # per-task groups, larger ones first, so the run ends on short units on both workers.
    size = Counter(groups.values())

    def order(item) -> tuple[bool, int]:
        group = groups[item.nodeid]
        return (True, -size[group]) if group in fine else (False, 0)
    items.sort(key=order)
