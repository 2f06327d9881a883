"""PushButtons' two variation sets: RLBench's 50 (v2, in the suites) and every colour sequence (v1)."""

from __future__ import annotations

import itertools

import maniskill_dda.tasks  # noqa: F401  (registers the tasks)
import pytest
from maniskill_dda.tasks import get_task
from maniskill_dda.tasks.common.palette import COLOR_NAMES
from maniskill_dda.tasks.rlbench.push_buttons import rlbench_sequence, sequence_of
from maniskill_dda.tasks.suites import get_suite

# RLBench's push_buttons colour list, in its order (rlbench/tasks/push_buttons.py).
RLBENCH_NAMES = ["maroon", "green", "blue", "navy", "yellow", "cyan", "magenta", "silver", "gray", "orange",
                 "olive", "purple", "teal", "azure", "violet", "rose", "black", "white"]


def test_v2_enumerates_rlbenchs_50_variations_in_its_order():
    perms = list(itertools.permutations(RLBENCH_NAMES, 3))
    for i in range(50):
        expected = perms[i // 3][:1 + i % 3]
        assert tuple(COLOR_NAMES[c] for c in rlbench_sequence(i)) == expected
    cls = get_task("RLB-PushButtons-v2")
    assert cls.num_variations == 50
    assert cls.instructions(47)[0] == "push the maroon button, then push the green button, then push the white button"
    assert cls.instructions(49)[2] == "push down the button with the maroon base, then the blue one"
    with pytest.raises(ValueError, match=r"out of range \[0, 49\]"):
        rlbench_sequence(50)


def test_the_suites_evaluate_v2_and_v1_keeps_every_sequence():
    for suite in ("foundation5", "gnfactor10", "peract18"):
        tasks = get_suite(suite).tasks
        assert "RLB-PushButtons-v2" in tasks and "RLB-PushButtons-v1" not in tasks
    v1 = get_task("RLB-PushButtons-v1")
    seqs = {sequence_of(v) for v in range(v1.num_variations)}
    assert len(seqs) == v1.num_variations == 20 + 20 * 19 + 20 * 19 * 18


@pytest.mark.parametrize("variation", [0, 1, 2, 49])
def test_v2_scenes_colour_the_named_buttons_and_draw_the_others_from_rlbenchs_colours(variation, env_cache):
    env, _ = env_cache("RLB-PushButtons-v2")
    base = env.unwrapped
    for seed in range(4):
        env.reset(seed=seed, options={"variation": variation})
        seq = rlbench_sequence(variation)
        names = [COLOR_NAMES[c] for c in base.button_colors]
        assert [base.button_colors[b] for b in base.target_buttons] == list(seq)
        assert len(set(names)) == 3 and not {"red", "lime"} & set(names)
        assert all(name in base.instruction for name in (COLOR_NAMES[c] for c in seq))


def test_a_policy_trained_on_one_variant_of_the_scene_may_be_evaluated_on_the_other():
    from types import SimpleNamespace

    from maniskill_dda.evaluation.policies import check_policy_fits

    def policy(trained):
        return SimpleNamespace(config=SimpleNamespace(cameras=("front",)), needs_cameras=True,
                               stats=SimpleNamespace(tasks=trained, cameras=["front"]))

    check_policy_fits(policy(["RLB-PushButtons-v1"]), ["RLB-PushButtons-v2"], "ckpt")
    check_policy_fits(policy(["RLB-PushButtons-v2"]), ["RLB-PushButtons-v1"], "ckpt")
    with pytest.raises(ValueError, match=r"ckpt was not trained on \['RLB-OpenDrawer-v1'\]"):
        check_policy_fits(policy(["RLB-PushButtons-v1"]), ["RLB-PushButtons-v2", "RLB-OpenDrawer-v1"], "ckpt")


def test_making_v1_gives_no_out_of_date_warning_since_it_is_a_variant_not_an_old_version():
    """In a fresh process (pytest resets warning filters per test) with every DeprecationWarning shown: no "out of
    date" for v1, which gymnasium does print once the task module's filter is taken away."""
    import subprocess
    import sys

    code = """
import sys, warnings, gymnasium as gym
import maniskill_dda.tasks
make = lambda: gym.make("RLB-PushButtons-v1", obs_mode="state_dict", render_every_step=False).close()
make()
print("--- without the filter", file=sys.stderr, flush=True)
warnings.filters[:] = [f for f in warnings.filters if not (f[1] is not None and "RLB-PushButtons-v1" in f[1].pattern)]
make()
"""
    proc = subprocess.run([sys.executable, "-W", "always::DeprecationWarning", "-c", code], capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    with_filter, marker, without = proc.stderr.partition("--- without the filter")
    assert marker, proc.stderr[-2000:]
    assert "RLB-PushButtons-v1 is out of date" not in with_filter
    assert "RLB-PushButtons-v1 is out of date" in without
