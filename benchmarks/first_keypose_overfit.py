"""Can a 3DDA config fit the first keyposes at all? Overfit a handful of them and print the error.

The first keypose of an episode is where the policy must find the object in the images; a
config that cannot fit ~20 of them on their own will not localise on held-out scenes either.
This trains a fresh model of the given preset (plus ``--set`` overrides) on the first-keypose
samples of the first ``--episodes`` training episodes only (no augmentation), and prints the
median position error of ``act()`` on those same samples, and on first keyposes of
validation episodes, every ``--eval-every`` steps. One torch thread.

Usage:
    python benchmarks/first_keypose_overfit.py --data data/foundation50.h5 [--episodes 24] [--steps 600]
        [--set KEY=VALUE ...]
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated

import numpy as np
import torch
import tyro

from maniskill_dda.data.keypose_dataset import collate
from maniskill_dda.policies.base import get_policy_entry, make_configs
from maniskill_dda.train import final_position, keypose_indices, load_datasets, predict_sample


def first_keypose_samples(dataset, limit: int) -> list[dict]:
    """Up to `limit` first-keypose samples of `dataset`, spread over its tasks (round robin by task id)."""
    # Select by the stored per-sample arrays; only the chosen samples' images are read.
    idx = np.flatnonzero(keypose_indices(dataset) == 0) if limit else np.array([], dtype=int)
    task_ids = np.concatenate([np.asarray(p._task_id) for p in getattr(dataset, "datasets", [dataset])])
    by_task: dict[int, list[int]] = {}
    for i in idx:
        by_task.setdefault(int(task_ids[i]), []).append(int(i))
    order = [i for group in zip(*by_task.values(), strict=False) for i in group]
    return [dataset[i] for i in order[:limit]]


@torch.no_grad()
def median_error_cm(policy, samples: list[dict]) -> float:
    """Median position error (cm) of `act` on `samples`, seeded per sample."""
    policy.eval()
    errs = []
    for j, s in enumerate(samples):
        torch.manual_seed(j)
        position = final_position(predict_sample(policy, s))
        errs.append(float(np.linalg.norm(position - s["action"][-1, :3].numpy())) * 100)
    policy.train()
    return float(np.median(errs))


def main(
    data: Path,
    preset: str = "cpu",
    episodes: int = 24,
    val_episodes: int = 15,
    steps: int = 600,
    eval_every: int = 200,
    lr: float = 3e-4,
    seed: int = 0,
    set: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = (),  # noqa: A002  (the flag is --set)
) -> None:
    """Overfit a fresh 3DDA of --preset on first keyposes and print their median error every --eval-every steps.

    Args:
        data: a training set built by `mdda build-dataset` (.h5).
        preset: the 3dda preset of the config.
        episodes: first-keypose training samples to fit (one per episode, spread over the tasks).
        val_episodes: first-keypose validation samples to measure.
        steps: training steps.
        eval_every: steps between two error reports (and one at the last step).
        lr: AdamW learning rate.
        seed: seed of the model's initialisation and of the batch draws.
        set: KEY=VALUE config override, JSON value (repeat the flag for several).
    """
    torch.set_num_threads(1)
    overrides = {k.strip(): json.loads(v) for k, _, v in (s.partition("=") for s in set)}
    config, train_config = make_configs("3dda", preset, augment=False, **overrides)
    train_set, stats, _ = load_datasets([data], "train", config, augment=False)
    val_set, _, _ = load_datasets([data], "val", config, augment=False)
    train = first_keypose_samples(train_set, episodes)
    val = first_keypose_samples(val_set, val_episodes)
    torch.manual_seed(seed)
    policy = get_policy_entry("3dda").policy_cls(config, stats)
    opt = torch.optim.AdamW([p for p in policy.parameters() if p.requires_grad], lr=lr,
                            weight_decay=config.weight_decay)
    rng = np.random.RandomState(seed)
    print(f"# {len(train)} first-keypose train samples, {len(val)} val; overrides {overrides}", flush=True)
    t0 = time.perf_counter()
    for step in range(1, steps + 1):
        batch = collate([train[i] for i in rng.randint(0, len(train), train_config.batch_size)])
        loss, metrics = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % eval_every == 0 or step == steps:
            print(json.dumps({"step": step, "s": round(time.perf_counter() - t0, 1),
                              **{k: round(v, 4) for k, v in metrics.items()},
                              "train_first_cm": round(median_error_cm(policy, train), 2),
                              "val_first_cm": round(median_error_cm(policy, val), 2)}), flush=True)


if __name__ == "__main__":
    tyro.cli(main, description=__doc__)
