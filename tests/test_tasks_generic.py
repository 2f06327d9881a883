"""Generic tests that every registered task must pass; no per-task code here."""

from __future__ import annotations

import importlib

import gymnasium as gym
import numpy as np
import pytest
from conftest import ALL_TASK_IDS as TASK_IDS
from maniskill_dda.tasks import get_task

from maniskill_dda.data.expert import run_expert

EXPERT_SEEDS = range(100, 110)
XDIST_GROUP_BY = "task"  # every fixture here is per task (conftest)


def _scene_state(env) -> np.ndarray:
    return env.unwrapped.get_state().cpu().numpy()


@pytest.mark.parametrize("task", TASK_IDS)
def test_reset_is_deterministic_per_seed(task, env_cache):
    env, _ = env_cache(task)
    env.reset(seed=7)
    a, instr_a, var_a = _scene_state(env), env.unwrapped.instruction, env.unwrapped.variation
    env.reset(seed=8)
    b = _scene_state(env)
    env.reset(seed=7)
    assert np.allclose(_scene_state(env), a)
    assert env.unwrapped.instruction == instr_a and env.unwrapped.variation == var_a
    assert not np.allclose(a, b), "different seeds should give different scenes"


@pytest.mark.parametrize("task", TASK_IDS)
def test_object_poses_are_randomised(task, env_cache):
    env, _ = env_cache(task)
    states = []
    for seed in range(3):
        env.reset(seed=seed, options={"variation": 0, "template": 0})
        states.append(_scene_state(env))
    assert not np.allclose(states[0], states[1]) and not np.allclose(states[1], states[2])


@pytest.mark.parametrize("task", TASK_IDS)
def test_success_is_false_at_reset(task, env_cache):
    env, _ = env_cache(task)
    for seed in range(5):
        env.reset(seed=seed)
        assert not bool(env.unwrapped.evaluate()["success"][0])


@pytest.mark.parametrize("task", TASK_IDS)
def test_reset_options_pin_variation_and_template(task, env_cache):
    env, _ = env_cache(task)
    cls = get_task(task)
    last = cls.num_variations - 1
    templates = cls.instructions(last)
    assert len(templates) >= 2 and len(set(templates)) == len(templates)
    env.reset(seed=0, options={"variation": last, "template": 1})
    assert env.unwrapped.variation == last and env.unwrapped.instruction == templates[1]
    # pinning the variation leaves the rest of the episode's randomness untouched
    env.reset(seed=5)
    drawn = env.unwrapped.variation
    free = _scene_state(env)
    env.reset(seed=5, options={"variation": drawn})
    assert np.allclose(_scene_state(env), free)


@pytest.mark.parametrize("task", TASK_IDS)
def test_variation_out_of_range_is_a_clear_error(task, env_cache):
    env, _ = env_cache(task)
    n = get_task(task).num_variations
    with pytest.raises(ValueError, match=r"variation .* out of range .*\[0, "):
        env.reset(seed=0, options={"variation": n})
    with pytest.raises(ValueError, match="out of range"):
        env.reset(seed=0, options={"variation": -1})


@pytest.mark.parametrize("task", TASK_IDS)
def test_unknown_camera_is_a_clear_error(task):
    with pytest.raises(ValueError, match="unknown camera.*choose from"):
        gym.make(task, cameras=("front", "ceiling"))


@pytest.mark.parametrize("task", TASK_IDS)
def test_expert_succeeds_on_fixed_seeds(task, env_cache):
    env, executor = env_cache(task)
    results = []
    for seed in EXPERT_SEEDS:
        env.reset(seed=seed)
        run = run_expert(env, executor)
        results.append((seed, run.success, run.failure))
        if run.success:
            assert 1 <= len(run.keyposes) <= env.unwrapped.max_keyposes
            assert run.keypose_steps == sorted(run.keypose_steps)
    succeeded = sum(ok for _, ok, _ in results)
    assert succeeded >= 9, f"expert solved {succeeded}/10: {[r for r in results if not r[1]]}"


@pytest.mark.parametrize("task", TASK_IDS)
def test_a_wrong_outcome_is_not_success(task, env_cache):
    module = importlib.import_module(get_task(task).__module__)
    wrong_outcome = getattr(module, "wrong_outcome", None)
    if wrong_outcome is None:
        pytest.fail(f"{module.__name__} defines no wrong_outcome(env) for this test")
    env, _ = env_cache(task)
    for seed in range(3):
        env.reset(seed=seed)
        wrong_outcome(env)
        assert not env.unwrapped.evaluate()["success"][0], f"seed {seed}: a wrong outcome counted as success"


@pytest.mark.parametrize("task", TASK_IDS)
def test_task_class_documents_itself(task):
    doc = get_task(task).__doc__ or ""
    for section in ("**Task Description:**", "**Randomizations:**", "**Success Conditions:**"):
        assert section in doc, f"{task} docstring lacks {section}"
