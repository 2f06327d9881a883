"""Milliseconds per predicted keypose of a 3DDA checkpoint, with the denoiser's context keys reused or not.

Usage:
    python benchmarks/sampling_speed.py [--checkpoint leaderboard/checkpoints/3dda_cpu_foundation]
                                        [--task RLB-OpenDrawer-v1] [--repeats 3]

Renders one real observation of the task (seed 1 000 000), then times `policy.act` under DDIM-10
and DDPM-100, each two ways in this one process: the cross-attention keys and values of the
scene and the instruction projected once per prediction (`nn.attention.reusing_context_keys`,
what sampling does), and projected again at every denoising step. The actions must be
bit-identical; the ratio is what reusing saves. The two ways alternate, so that load on
the machine falls on both alike. One torch thread.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import torch
import tyro

import maniskill_dda.policies.diffuser_actor.model as model_module
from maniskill_dda.data.collect import make_env
from maniskill_dda.evaluation import load_checkpoint_policy
from maniskill_dda.seeds import EVAL_SEED_START


def main(checkpoint: Path = Path("leaderboard/checkpoints/3dda_cpu_foundation"), task: str = "RLB-OpenDrawer-v1",
         repeats: int = 3) -> None:
    """Time the checkpoint's `act` on one observation of --task, context keys reused and recomputed.

    Args:
        checkpoint: a 3dda run folder.
        task: the task to render the observation of.
        repeats: timed predictions per sampler and way (after one warm-up round).
    """
    torch.set_num_threads(1)
    policy = load_checkpoint_policy(checkpoint)
    policy.eval()
    env = make_env(task, tuple(policy.config.cameras), policy.config.image_size)
    env.reset(seed=EVAL_SEED_START)
    obs = env.unwrapped.posed_observation()
    env.close()
    reuse = model_module.reusing_context_keys
    print(f"{checkpoint} on {task}: ms per keypose (median of {repeats})")
    print(f"{'sampler':<9} {'recomputed':>10} {'reused':>8} {'ratio':>6}  same action")
    for sampler, steps in (("ddim", 10), ("ddpm", 100)):
        policy.set_sampler(sampler, steps)
        variants = {"recomputed": lambda module: contextlib.nullcontext(), "reused": reuse}
        times: dict[str, list[float]] = {name: [] for name in variants}
        actions = {}
        for r in range(repeats + 1):  # the first round warms up; the two ways alternate against drift
            for name, ctx in variants.items():
                model_module.reusing_context_keys = ctx
                torch.manual_seed(0)
                t0 = time.perf_counter()
                actions[name] = policy.act(obs).to_array()
                if r:
                    times[name].append(time.perf_counter() - t0)
        ms = {name: 1000 * float(np.median(t)) for name, t in times.items()}
        model_module.reusing_context_keys = reuse
        same = bool(np.array_equal(actions["recomputed"], actions["reused"]))
        print(f"{sampler}-{steps:<4} {ms['recomputed']:>10.1f} {ms['reused']:>8.1f} "
              f"{ms['recomputed'] / ms['reused']:>5.2f}x  {same}")


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
