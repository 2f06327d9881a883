"""Generic tests that every registered task must pass; no per-task code here.

The checks themselves live in :mod:`maniskill_dda.check_task` (what `mdda check-task` runs on any
task, out-of-tree ones too); each test runs one of them on every registered task.
"""

from __future__ import annotations

import gymnasium as gym
import pytest
from conftest import ALL_TASK_IDS as TASK_IDS
from maniskill_dda.tasks import get_task

from maniskill_dda.check_task import (
    check_cameras,
    check_docstring,
    check_expert,
    check_randomised,
    check_reset,
    check_unsolved_at_reset,
    check_variations,
    check_wrong_outcome,
)

EXPERT_SEEDS = range(100, 110)
XDIST_GROUP_BY = "task"  # every fixture here is per task (conftest)


@pytest.mark.parametrize("task", TASK_IDS)
def test_reset_is_deterministic_per_seed(task, env_cache):
    env, _ = env_cache(task)
    result = check_reset(env, seed=7, other_seed=8)
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_object_poses_are_randomised(task, env_cache):
    env, _ = env_cache(task)
    result = check_randomised(env, range(3))
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_success_is_false_at_reset(task, env_cache):
    env, _ = env_cache(task)
    result = check_unsolved_at_reset(env, range(5))
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_variations_have_paraphrases_and_reset_options_pin_them(task, env_cache):
    """Distinct paraphrases per variation; `variation`/`template` options pin them and leave the rest of the scene
    alone; a variation out of range is a clear error."""
    env, _ = env_cache(task)
    result = check_variations(env, seed=5)
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_unknown_camera_is_a_clear_error(task):
    with pytest.raises(ValueError, match="unknown camera.*choose from"):
        gym.make(task, cameras=("front", "ceiling"))


@pytest.mark.parametrize("task", TASK_IDS)
def test_expert_succeeds_on_fixed_seeds(task, env_cache):
    env, executor = env_cache(task)
    result = check_expert(env, executor, EXPERT_SEEDS, min_rate=get_task(task).expert_success_floor)
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_a_wrong_outcome_is_not_success(task, env_cache):
    env, _ = env_cache(task)
    result = check_wrong_outcome(env, range(3))
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_every_camera_gives_a_consistent_posed_observation(task, env_cache):
    env, _ = env_cache(task, cameras=tuple(get_task(task).available_cameras), image_size=64)
    result = check_cameras(env, seed=0)
    assert result.passed, result.line()


@pytest.mark.parametrize("task", TASK_IDS)
def test_task_class_documents_itself(task):
    result = check_docstring(get_task(task))
    assert result.passed, result.line()
