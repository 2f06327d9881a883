"""The language path can ground a colour word: a small 3DDA with the real MiniLM encoder learns to go
to the block its instruction names, on layouts it never saw (`maniskill_dda.evaluation.grounding_probe`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_diffuser_actor import STATS, HashText

from maniskill_dda.evaluation.grounding_probe import make_scenes, referent_accuracy, swapped, train_on_scenes
from maniskill_dda.policies.base import make_config
from maniskill_dda.policies.diffuser_actor import DiffuserActor

SMALL = dict(cameras=("front",), image_size=32, nhist=2, backbone="resnet", backbone_width=8, embedding_dim=48,
             num_heads=2, num_lang_layers=1, num_proprio_layers=1, num_cross_layers=1, num_self_layers=1,
             num_branch_layers=1, fps_ratio=0.25, diffusion_steps=100, sampler="ddim", ddim_steps=10,
             text_max_length=16, target_loss_weight=0.0)
#: training rounds (one-cycle schedules of STEPS steps of BATCH scenes) while the rule is not yet learnt.
#: Measured on both kernel sets: 0.50 after one 600-step cycle, 1.00 after one of 1500; in cycles of 500, two
#: initialisations reached 1.00 after 2-3 cycles on AVX2 and 3 to more than 3 on AVX-512.
STEPS, BATCH, ROUNDS = 500, 32, 6


class SameText(HashText):
    """An encoder that gives every instruction the same features: a policy that cannot hear the colour."""

    def encode_batch(self, texts: list[str]):
        return super().encode_batch(["reach the block"] * len(texts))


def _held_out(n: int = 32):
    return make_scenes(n, STATS.workspace_min, STATS.workspace_max, torch.Generator().manual_seed(10_000))


def test_scenes_differ_only_in_the_named_colour():
    scenes = _held_out(8)
    other = swapped(scenes)
    assert torch.equal(scenes.batch["rgb"], other.batch["rgb"]) and torch.equal(scenes.batch["xyz"], other.batch["xyz"])
    assert all(a != b for a, b in scenes.colours)
    assert [i.split()[2] for i in scenes.batch["instruction"]] == [a for a, _ in scenes.colours]
    assert torch.equal(other.target, scenes.distractor) and bool(((scenes.target - scenes.distractor).norm(dim=1)
                                                                  >= 0.15).all())
    torch.testing.assert_close(scenes.batch["action"][:, 0, :3], scenes.target)


def test_a_policy_deaf_to_the_instruction_scores_exactly_chance():
    torch.manual_seed(0)
    policy = DiffuserActor(make_config("3dda", None, **SMALL), STATS, text_encoder=SameText())
    accuracy, _ = referent_accuracy(policy, _held_out())
    assert accuracy == 0.5


def test_minilm_and_a_trained_trunk_learn_to_follow_the_colour_word(cpu_kernel: str):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        torch.manual_seed(0)
        policy = DiffuserActor(make_config("3dda", None, **SMALL), STATS)  # the real MiniLM text encoder
        gen, held_out, losses = torch.Generator().manual_seed(0), _held_out(), []
        for _ in range(ROUNDS):
            losses += train_on_scenes(policy, STEPS, BATCH, 1e-3, gen)
            accuracy, to_target = referent_accuracy(policy, held_out)
            if accuracy >= 0.9 and np.median(to_target) < 0.03:
                break
        assert np.mean(losses[-20:]) < 0.2 * np.mean(losses[:20])
        assert accuracy >= 0.9, (accuracy, np.round(100 * to_target, 1))
        assert np.median(to_target) < 0.03, np.round(100 * to_target, 1)
    finally:
        torch.set_num_threads(threads)


@pytest.mark.parametrize("bad", [dict(colours=("red",)), dict(colours=("red", "mauve")), dict(layout="stack"),
                                 dict(size=30)])
def test_bad_probe_arguments_are_clear_errors(bad):
    with pytest.raises(ValueError, match="must be"):
        make_scenes(2, STATS.workspace_min, STATS.workspace_max, torch.Generator(), **bad)


def test_referent_target_point_reads_the_named_objects_position_and_says_when_it_is_missing():
    with pytest.raises(ValueError, match="target_point='referent' trains the auxiliary scores"):
        make_config("3dda", None, **{**SMALL, "target_point": "referent"})
    config = make_config("3dda", None, **{**SMALL, "target_loss_weight": 1.0, "target_point": "referent"})
    torch.manual_seed(0)
    policy = DiffuserActor(config, STATS, text_encoder=HashText())
    scenes = make_scenes(4, STATS.workspace_min, STATS.workspace_max, torch.Generator().manual_seed(1),
                         layout="push")
    torch.manual_seed(2)
    at_referent = policy.compute_loss(scenes.batch)[1]["loss_target"]
    torch.manual_seed(2)
    elsewhere = policy.compute_loss({**scenes.batch, "referent_position": scenes.target})[1]["loss_target"]
    assert at_referent != elsewhere  # the scores are trained towards the referent, not the keypose
    batch = dict(scenes.batch)
    del batch["referent_position"]
    with pytest.raises(ValueError, match=r"needs batch\['referent_position'\]"):
        policy.compute_loss(batch)


def test_the_benchmark_offers_every_palette_colour():
    import importlib.util
    import typing
    from pathlib import Path

    from maniskill_dda.evaluation.grounding_probe import PALETTE

    path = Path(__file__).parents[1] / "benchmarks" / "grounding_probe.py"
    spec = importlib.util.spec_from_file_location("grounding_probe_script", path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    assert set(typing.get_args(script.Colour)) == set(PALETTE)
