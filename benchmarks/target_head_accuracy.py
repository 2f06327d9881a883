"""Does a 3DDA checkpoint's auxiliary target head point at the object the instruction names?

    OMP_NUM_THREADS=1 python benchmarks/target_head_accuracy.py --checkpoint RUN [--seeds 4]

For a policy trained with the auxiliary target loss (``target_loss_weight > 0``), each held-out
scene (seeds from 777 400) is encoded once per choice object's instruction (the instructions of
other variations that name the scene's referent or a distractor first, same template, as in
:mod:`maniskill_dda.evaluation.referent_protocol`), and the scene token with the highest target
score is mapped to its nearest choice object. A head that ignores the instruction points at the
same object under every instruction. Comparing this with `benchmarks/referent_accuracy.py`
separates "the scene tokens know the referent" from "the denoiser uses it".
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch
import tyro

from maniskill_dda.evaluation.episode import TaskRunner, render_observation
from maniskill_dda.evaluation.policies import load_checkpoint_policy
from maniskill_dda.evaluation.referent_protocol import choice_instructions
from maniskill_dda.observation import observation_to_batch

HELD_OUT_SEED = 777_400


def main(checkpoint: Path, task: tuple[str, ...] = ("RLB-SlideBlock-v1", "RLB-PushButtons-v1", "RLB-CloseJar-v1"),
         seeds: int = 4) -> None:
    """Print, per task, how often the target head's best token lies nearest the named object.

    Args:
        checkpoint: a 3DDA run or checkpoint folder trained with the auxiliary target loss.
        task: the tasks to measure.
        seeds: held-out scenes per task.
    """
    torch.set_num_threads(1)
    policy = load_checkpoint_policy(checkpoint)
    if getattr(policy.config, "target_loss_weight", 0) <= 0:
        raise SystemExit("target_head_accuracy.py: error: the checkpoint has no target head (target_loss_weight 0)")
    print(f"{'task':<24} {'head on the named object':>24} {'chance':>6}")
    for name in task:
        runner = TaskRunner(name, policy, depth_noise=0.0, video_dir=None, reconfigure=True)
        hits, asked_total, chance = 0, 0, []
        try:
            for seed in range(HELD_OUT_SEED, HELD_OUT_SEED + seeds):
                history, _ = runner.begin_episode(seed)
                obs = render_observation(runner.base, history.array(), True)
                choices, asked = choice_instructions(runner.base)
                for named, (_, text) in asked.items():
                    batch = observation_to_batch(dataclasses.replace(obs, instruction=text), policy.config)
                    rgb, xyz, proprio = (torch.as_tensor(batch[k]).float() for k in ("rgb", "xyz", "proprio"))
                    with torch.no_grad():
                        context = policy.encode(rgb, xyz, proprio, batch["instruction"])
                    best = int(context.target_logits[0].argmax())
                    point = policy.normalizer.denormalize(context.positions[0, best]).numpy()
                    nearest = min(choices, key=lambda k: np.linalg.norm(choices[k] - point))
                    hits += nearest == named
                    asked_total += 1
                    chance.append(1 / len(asked))
        finally:
            runner.close()
        share = f"{hits}/{asked_total}" if asked_total else "-"
        print(f"{name:<24} {share:>24} {np.mean(chance) if chance else float('nan'):>6.2f}", flush=True)


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
