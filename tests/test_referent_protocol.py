"""The same-layout referent-accuracy protocol on real tasks (`maniskill_dda.evaluation.referent_protocol`)."""

from __future__ import annotations

import numpy as np

from maniskill_dda.evaluation.policies import make_policy
from maniskill_dda.evaluation.referent_protocol import DIFFER, referent_trials, scored_keypose, summarize_trials

SEED = 777_400


def test_scored_keypose_is_the_first_that_the_variation_moves():
    same = np.zeros((3, 3))
    moved = same.copy()
    moved[2] += [0, 0, 2 * DIFFER]
    assert scored_keypose({0: same, 1: moved}) == 2
    assert scored_keypose({0: same, 1: same + DIFFER / 4}) is None


def test_where_the_referent_moves_with_the_variation_the_expert_scores_every_variation():
    rows = referent_trials(make_policy("oracle"), "RLB-SlideBlock-v1", [SEED])
    assert {r["protocol"] for r in rows} == {"reset"}
    assert len({r["variation"] for r in rows}) == 4 and rows[0]["groups"] == 4
    s = summarize_trials(rows)
    assert s["accuracy"] == 1.0 and s["median_error"] < 1e-6 and s["chance"] == 0.25


def test_a_policy_deaf_to_the_instruction_is_right_for_one_target_of_a_scene_only():
    # The oracle reads the env, not the instruction: under the swapped instruction it still goes to the referent.
    rows = referent_trials(make_policy("oracle"), "RLB-CloseJar-v1", [SEED])
    assert rows and {r["protocol"] for r in rows} == {"swap"}
    assert sum(r["correct"] for r in rows) == 1
    assert summarize_trials(rows)["accuracy"] == summarize_trials(rows)["chance"] == 1 / rows[0]["groups"]
    # the scored keypose carries the lid over the jar, after the grasp: not the first keypose
    assert rows[0]["keypose"] > 2
