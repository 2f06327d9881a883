"""Layout samplers of the task files: every seed gets a layout that meets the task's constraints."""

from __future__ import annotations

import gymnasium as gym
import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import numpy as np
import pytest
from maniskill_dda.tasks.common.builders import sample_separated_xy_one_by_one
from maniskill_dda.tasks.common.poses import yaw_of
from maniskill_dda.tasks.rlbench import place_cups, place_shape_in_shape_sorter


def test_one_by_one_layouts_meet_every_constraint_and_repeat_per_seed():
    low, high = np.array([-0.3, -0.3]), np.array([0.0, 0.3])

    def accept(p):
        return p[0] + p[1] <= 0.0

    for seed in range(50):
        xy = sample_separated_xy_one_by_one(np.random.RandomState(seed), 6, low, high, 0.1, accept=accept)
        assert xy.shape == (6, 2) and np.all(xy >= low) and np.all(xy <= high)
        assert all(accept(p) for p in xy)
        d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(6)
        assert d.min() >= 0.1
        again = sample_separated_xy_one_by_one(np.random.RandomState(seed), 6, low, high, 0.1, accept=accept)
        assert np.array_equal(xy, again)


def test_an_impossible_layout_is_a_clear_error():
    with pytest.raises(RuntimeError, match=r"could not place 3 objects 1.0 m apart .* one at a time"):
        sample_separated_xy_one_by_one(np.random.RandomState(0), 3, (0, 0), (0.5, 0.5), 1.0, restarts=5)


def _xy(env, actor) -> np.ndarray:
    return env.unwrapped.pose_of(actor)[0][:2]


# Seeds on which 1000 joint draws of the layout fail: the task falls back to placing objects one by one.
@pytest.mark.parametrize("seed", [52, 191])
def test_shape_sorter_seeds_with_a_crowded_sorter_still_reset_to_a_valid_layout(seed):
    m = place_shape_in_shape_sorter
    env = gym.make("RLB-PlaceShapeInShapeSorter-v1", obs_mode="state_dict", render_every_step=False)
    env.reset(seed=seed)
    base = env.unwrapped
    xy = np.stack([_xy(env, s) for s in base.shapes])
    centre, quat = base.pose_of(base.sorter)
    yaw = yaw_of(quat)
    forward = np.array([np.cos(yaw), np.sin(yaw)])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert d.min() >= m.SHAPE_SEPARATION - 1e-6
    assert np.all((xy - centre[:2]) @ forward <= -m.SORTER_CLEARANCE + 1e-6)
    env.close()


@pytest.mark.parametrize("seed", [51, 126])
def test_place_cups_seeds_with_a_crowded_holder_still_reset_to_a_valid_layout(seed):
    m = place_cups
    env = gym.make("RLB-PlaceCups-v1", obs_mode="state_dict", render_every_step=False)
    env.reset(seed=seed)
    base = env.unwrapped
    xy = np.stack([_xy(env, mug) for mug in base.mugs])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert d.min() >= m.MUG_SEPARATION - 1e-6
    assert np.all(np.linalg.norm(xy - _xy(env, base.holder), axis=1) >= m.MUG_FROM_HOLDER - 1e-6)
    env.close()


def test_calvin_seed_with_little_room_in_environment_d_still_resets_blocks_clear_of_the_fixtures():
    """Environment D, unstack_block, seed 29: 500 joint draws miss, the blocks are placed one by one."""
    from maniskill_dda.tasks.calvin import play_table
    from maniskill_dda.tasks.calvin.constants import BLOCK_SEPARATION

    env = gym.make("CALVIN-PlayTable-v1", env_variant="D", obs_mode="state_dict", render_every_step=False)
    env.reset(seed=29, options={"subtask": "unstack_block"})
    base = env.unwrapped
    xy = np.stack([_xy(env, b) for b in base.blocks.values()])
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(xy))
    assert d.min() >= BLOCK_SEPARATION - 1e-6
    m = play_table.FOOTPRINT_MARGIN + 0.035
    for x0, x1, y0, y1 in base.footprints():
        assert not np.any((xy[:, 0] > x0 - m) & (xy[:, 0] < x1 + m) & (xy[:, 1] > y0 - m) & (xy[:, 1] < y1 + m))
    env.close()


@pytest.mark.parametrize(("subtask", "seed"), [("push_blue_block_left", 27), ("push_pink_block_left", 40)])
def test_a_pinned_calvin_push_gets_a_valid_start_where_30_layout_redraws_left_no_room(subtask, seed):
    env = gym.make("CALVIN-PlayTable-v1", env_variant="A", obs_mode="state_dict", render_every_step=False)
    env.reset(seed=seed, options={"subtask": subtask})
    assert env.unwrapped.subtask == subtask and env.unwrapped.subtask_valid()
    env.close()
