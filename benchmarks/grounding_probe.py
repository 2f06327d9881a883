"""Can a policy learn to follow a colour word? Referent accuracy on the grounding probe per configuration.

Trains a policy from scratch on fresh two-block probe scenes
(:mod:`maniskill_dda.evaluation.grounding_probe`) and prints, per variant, the referent accuracy
on held-out layouts (chance 0.5), the median distance to the named block, and seconds of
training. The variants change one thing at a time from a small 3DDA: the text encoder
(a per-string random stand-in, or the real MiniLM), the image trunk (from scratch, or the
frozen EfficientNet-Lite0), and the grounding options of the config.

    python benchmarks/grounding_probe.py --steps 600
    python benchmarks/grounding_probe.py --variant minilm-lite0 minilm-lite0-colour --steps 1500
"""

from __future__ import annotations

import hashlib
import time
from typing import Literal

import numpy as np
import torch
import tyro

from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.evaluation.grounding_probe import make_scenes, referent_accuracy, train_on_scenes
from maniskill_dda.nn.text import TextTokens
from maniskill_dda.policies.base import make_config
from maniskill_dda.policies.diffuser_actor import DiffuserActor

Colour = Literal["red", "blue", "green", "yellow"]  # the keys of PALETTE

STATS = DatasetStats(workspace_min=[-0.4, -0.5, 0.0], workspace_max=[0.4, 0.3, 0.6], cameras=["front"],
                     image_size=32)


class HashText:
    """A stand-in text encoder: each distinct string gets its own fixed random token features."""

    feature_dim = 16

    def encode_batch(self, texts: list[str]) -> TextTokens:
        feats, mask = torch.zeros(len(texts), 6, 16), torch.zeros(len(texts), 6, dtype=torch.bool)
        for i, t in enumerate(texts):
            seed = int(hashlib.sha256(t.encode()).hexdigest()[:8], 16)
            feats[i] = torch.randn(6, 16, generator=torch.Generator().manual_seed(seed))
            mask[i] = True
        return TextTokens(feats, mask)


SMALL = dict(cameras=("front",), image_size=32, nhist=2, embedding_dim=48, num_heads=2, num_lang_layers=1,
             num_proprio_layers=1, num_cross_layers=1, num_self_layers=1, num_branch_layers=1, fps_ratio=0.25,
             diffusion_steps=100, sampler="ddim", ddim_steps=10, text_max_length=16, target_loss_weight=0.0)

#: variant -> (text encoder: "hash" or "minilm", config overrides on SMALL)
VARIANTS: dict[str, tuple[str, dict]] = {
    "hash-scratch": ("hash", dict(backbone="resnet", backbone_width=8)),
    "minilm-scratch": ("minilm", dict(backbone="resnet", backbone_width=8)),
    "minilm-lite0": ("minilm", dict(backbone="efficientnet_lite0")),
    "minilm-lite0-colour": ("minilm", dict(backbone="efficientnet_lite0", token_colour=True)),
    "minilm-lite0-target": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0)),
    "minilm-lite0-grounded": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0,
                                             target_head="grounded")),
    "hash-scratch-referent": ("hash", dict(backbone="resnet", backbone_width=8, target_loss_weight=1.0,
                                           target_point="referent")),
    "minilm-scratch-referent": ("minilm", dict(backbone="resnet", backbone_width=8, target_loss_weight=1.0,
                                               target_point="referent")),
    "minilm-lite0-referent": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0,
                                             target_point="referent")),
    "minilm-lite0-colour-referent": ("minilm", dict(backbone="efficientnet_lite0", token_colour=True,
                                                    target_loss_weight=1.0, target_point="referent")),
    "minilm-scratch-referent-grounded": ("minilm", dict(backbone="resnet", backbone_width=8, target_loss_weight=1.0,
                                                        target_point="referent", target_head="grounded")),
    "minilm-lite0-referent-grounded": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0,
                                                      target_point="referent", target_head="grounded")),
    "minilm-lite0-referent-grounded-bias": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0,
                                                           target_point="referent", target_head="grounded",
                                                           target_attention_bias=True)),
    "minilm-lite0-colour-referent-grounded": ("minilm", dict(backbone="efficientnet_lite0", token_colour=True,
                                                             target_loss_weight=1.0, target_point="referent",
                                                             target_head="grounded")),
    "minilm-lite0-norm-referent-grounded": ("minilm", dict(backbone="efficientnet_lite0", scene_token_norm=True,
                                                           target_loss_weight=1.0, target_point="referent",
                                                           target_head="grounded")),
    "minilm-lite0-norm-referent": ("minilm", dict(backbone="efficientnet_lite0", scene_token_norm=True,
                                                  target_loss_weight=1.0, target_point="referent")),
    "minilm-lite0-referent-bias": ("minilm", dict(backbone="efficientnet_lite0", target_loss_weight=1.0,
                                                  target_point="referent", target_attention_bias=True)),
}


def run(variant: str, steps: int, batch_size: int, lr: float, held_out: int, seed: int, image_size: int,
        colours: tuple[str, ...], layout: str) -> dict:
    """Train one variant and measure it; returns its row."""
    text, overrides = VARIANTS[variant]
    config = make_config("3dda", None, **{**SMALL, "image_size": image_size, **overrides})
    torch.manual_seed(seed)
    policy = DiffuserActor(config, STATS, text_encoder=HashText() if text == "hash" else None)
    start = time.perf_counter()
    losses = train_on_scenes(policy, steps, batch_size, lr, torch.Generator().manual_seed(seed), colours=colours,
                             layout=layout)
    seconds = time.perf_counter() - start
    held = torch.Generator().manual_seed(10_000 + seed)
    scenes = make_scenes(held_out, STATS.workspace_min, STATS.workspace_max, held, size=image_size, colours=colours,
                         layout=layout)
    accuracy, to_target = referent_accuracy(policy, scenes, layout=layout)
    return {"variant": variant, "accuracy": accuracy, "median_cm": 100 * float(np.median(to_target)),
            "loss_first": float(np.mean(losses[:20])), "loss_last": float(np.mean(losses[-20:])), "seconds": seconds}


def main(variant: tuple[str, ...] = (), steps: int = 600, batch_size: int = 32, lr: float = 1e-3, held_out: int = 64,
         seed: int = 0, image_size: int = 32, colours: tuple[Colour, ...] = ("red", "blue"),
         layout: Literal["reach", "push"] = "reach") -> None:
    """Train each variant from scratch on fresh probe scenes and print its referent accuracy on held-out layouts.

    Args:
        variant: the variants to run (default: all); see VARIANTS.
        steps: training steps per variant.
        batch_size: scenes per training step.
        lr: AdamW learning rate.
        held_out: held-out scenes measured.
        seed: seeds the weights, the training scenes and (offset) the held-out scenes.
        image_size: pixels; blocks are one 8 px token cell.
        colours: the colours blocks take (two per scene).
        layout: reach the named block, or push a grey block towards it (SlideBlock).
    """
    unknown = sorted(set(variant) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"grounding_probe.py: error: unknown variant(s) {unknown}; choose from {sorted(VARIANTS)}")
    torch.set_num_threads(1)
    print(f"layout {layout}, colours {list(colours)}, {image_size} px, {steps} steps of {batch_size}, chance 0.50")
    print(f"{'variant':<24} {'referent acc.':>13} {'median cm':>9} {'loss first/last':>16} {'train s':>8}")
    for name in variant or tuple(VARIANTS):
        r = run(name, steps, batch_size, lr, held_out, seed, image_size, tuple(colours), layout)
        print(f"{r['variant']:<24} {r['accuracy']:>13.2f} {r['median_cm']:>9.1f} "
              f"{r['loss_first']:>7.3f}/{r['loss_last']:<8.3f} {r['seconds']:>8.0f}", flush=True)


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
