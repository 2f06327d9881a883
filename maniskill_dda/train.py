"""One training loop for every policy: `mdda train --policy NAME --preset P --data DIR... --out RUN`.

Exact resume: the batch of step k is drawn from an RNG seeded by (seed, k), and torch's
global RNG (diffusion noise, timesteps, augmentation) is reseeded from (seed, k) before each
step, so the losses of a run interrupted at step k and resumed equal those of an
uninterrupted run. The model, the optimiser and the step are restored from `RUN/last`.
"""

from __future__ import annotations

import contextlib
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tqdm import tqdm

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.geometry import quat_angle
from maniskill_dda.io import write_json_atomic
from maniskill_dda.policies.base import POLICIES, Policy, PolicyConfig, PolicyEntry, get_policy_entry, make_configs
from maniskill_dda.policies.checkpoint import (
    CONFIG_FILE,
    inherit_workspace,
    load_train_state,
    load_trained_state,
    read_configs,
    rng_state,
    save_checkpoint,
    set_rng_state,
    warm_start,
)
from maniskill_dda.train_config import TrainConfig, split_values

if TYPE_CHECKING:
    from torch.utils.data import ConcatDataset


@dataclass
class TrainResult:
    """What a training run ended with: its step, losses, best validation error, folder and model
    (this process's copy; every data-parallel rank holds the same parameters)."""

    step: int
    losses: list[float]
    best_val_position_cm: float | None
    run_dir: Path
    model: Any = None


def _step_seed(seed: int, step: int) -> int:
    return (seed * 1_000_003 + step * 7_919) % (2**31 - 1)


def learning_rate(base_lr: float, schedule: str, step: int, total_steps: int) -> float:
    """The learning rate at `step`: constant, or a half-cosine from `base_lr` to 0 over `total_steps`.

    A pure function of the step (no scheduler state), so a resumed run uses exactly the
    rates of an uninterrupted one.
    """
    if schedule == "constant":
        return base_lr
    if schedule == "cosine":
        return 0.5 * base_lr * (1.0 + math.cos(math.pi * min(step, total_steps) / max(total_steps, 1)))
    raise ValueError(f"lr_schedule must be 'constant' or 'cosine', got {schedule!r}")


def merge_stats(stats: list[DatasetStats]) -> DatasetStats:
    """Union of several datasets' statistics: bounds enclose all of them; the cameras are those every
    dataset holds (in the first one's order). Different image sizes are a ValueError."""
    first = stats[0]
    sizes = sorted({s.image_size for s in stats})
    if len(sizes) > 1:
        raise ValueError(f"the datasets have different image sizes {sizes}; build them at one size "
                         "(`mdda build-dataset --image-size`)")
    cameras = [c for c in first.cameras if all(c in s.cameras for s in stats)]
    if not cameras:
        raise ValueError(f"the datasets share no camera ({[s.cameras for s in stats]}); build them with "
                         "common cameras")
    return DatasetStats(
        workspace_min=np.min([s.workspace_min for s in stats], axis=0).tolist(),
        workspace_max=np.max([s.workspace_max for s in stats], axis=0).tolist(),
        cameras=cameras,
        image_size=first.image_size,
        tasks=sorted({t for s in stats for t in s.tasks}),
        instructions=sorted({i for s in stats for i in s.instructions}),
        num_samples=sum(s.num_samples for s in stats),
    )


def load_datasets(paths: list[Path], split: str, config: Any, augment: bool, augment_space: str = "image",
                  max_yaw: float = 0.1, max_shift: float = 0.03, merge_actuation: bool = False
                  ) -> tuple[ConcatDataset, DatasetStats, Callable[[list[dict]], dict]]:
    """A concatenated KeyposeDataset over `paths` for `split`, the merged statistics and the batch collate
    (`augment_space`, `max_yaw`, `max_shift` and `merge_actuation`: see
    :class:`~maniskill_dda.data.keypose_dataset.KeyposeDataset`)."""
    from torch.utils.data import ConcatDataset

    from maniskill_dda.data.keypose_dataset import KeyposeDataset, collate

    if not paths:
        raise ValueError("no training data given: pass --data DIR (a dataset built from demos)")
    parts = [KeyposeDataset(p, split, cameras=tuple(config.cameras), augment=augment,
                            traj_mode=config.mode == "trajectory", nhist=config.nhist,
                            traj_len=config.traj_len, augment_space=augment_space, max_yaw=max_yaw,
                            max_shift=max_shift, merge_actuation=merge_actuation) for p in paths]
    stats = merge_stats([p.stats for p in parts])
    missing = [c for c in config.cameras if c not in stats.cameras]
    if missing:
        raise ValueError(f"the data has no camera(s) {missing} (it has {stats.cameras}); "
                         "rebuild it or change --cameras")
    dataset = ConcatDataset(parts)
    if len(dataset) == 0:
        raise ValueError(f"the {split} split of {[str(p) for p in paths]} is empty; collect more demos")
    return dataset, stats, collate


def bf16_supported(device: torch.device) -> bool:
    """Whether `device` runs bfloat16 natively: a CUDA GPU that reports it, or a CPU whose oneDNN has
    native bf16 kernels (AVX512-BF16 or AMX); elsewhere bf16 is emulated and slower than float32."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        try:
            return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        except (AttributeError, RuntimeError):
            return False
    return False


def forward_precision(autocast_kind: str, device: torch.device) -> str:
    """The precision the training forward pass runs in: `autocast_kind` (``"none"`` or ``"bf16"``), or
    ``"none"`` where `device` lacks native bf16 (:func:`bf16_supported`)."""
    if autocast_kind == "bf16" and not bf16_supported(device):
        return "none"
    return autocast_kind


def autocast(precision: str, device: torch.device) -> Any:
    """The context the forward pass runs in: bfloat16 autocast for ``"bf16"``, a no-op for ``"none"``."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def predict_sample(policy: Policy, sample: dict[str, Any]) -> Keypose | Trajectory:
    """``policy.predict`` on one dataset sample (its rgb, xyz, proprio and instruction) as a batch of one."""
    batch = {k: torch.as_tensor(sample[k])[None] for k in ("rgb", "xyz", "proprio")}
    return policy.predict({**batch, "instruction": [sample["instruction"]]})[0]


def final_position(action: Keypose | Trajectory) -> np.ndarray:
    """Where an action ends: a keypose's position or a trajectory's last position (3,)."""
    return np.asarray(action.position if isinstance(action, Keypose) else action.positions[-1], dtype=np.float64)


def keypose_indices(dataset) -> np.ndarray:
    """Per-sample keypose index (0 = an episode's first prediction; -1 = unknown) of a dataset or a ConcatDataset."""
    from maniskill_dda.data.keypose_dataset import sample_column

    return sample_column(dataset, "keypose_index", -1)


@torch.no_grad()
def validate(policy: Policy, dataset, max_samples: int = 64, max_first: int = 64) -> dict[str, float]:
    """Full sampling on the val split: position, rotation and gripper errors, the first keypose apart.

    The first keypose of an episode is where the policy has to find the object in the images;
    later ones are mostly moves near the current gripper and are easy. The two are reported
    separately (``val/first_position_error_cm``, ``val/later_position_error_cm``), on up to
    `max_first` first-keypose samples and up to `max_samples` later ones, evenly spaced;
    ``val/position_error_cm`` is the median over both sets. Each sample's noise is seeded by
    its index, so a validation is reproducible.
    """
    policy.eval()
    index = keypose_indices(dataset)
    first, later = np.flatnonzero(index == 0), np.flatnonzero(index != 0)

    def spaced(ids: np.ndarray, n: int) -> np.ndarray:
        if len(ids) <= n:
            return ids
        return ids[np.unique(np.linspace(0, len(ids) - 1, n).round().astype(int))]

    errors: dict[str, list[float]] = {"first": [], "later": []}
    rot_err, grip_ok = [], []
    for kind, ids in (("first", spaced(first, max_first)), ("later", spaced(later, max_samples))):
        for i in ids:
            sample = dataset[int(i)]
            torch.manual_seed(int(i))
            pred = predict_sample(policy, sample)
            target = sample["action"][-1].numpy()
            if isinstance(pred, Keypose):
                p, q, g = pred.position, pred.quat, pred.gripper_open
            else:
                p, q, g = pred.positions[-1], pred.quats[-1], bool(pred.gripper_open[-1])
            errors[kind].append(float(np.linalg.norm(p - target[:3])))
            rot_err.append(float(np.degrees(quat_angle(q, target[3:7]))))
            grip_ok.append(float(g == (target[7] > 0.5)))
    policy.train()
    every = errors["first"] + errors["later"]
    out = {"val/position_error_cm": float(np.median(every) * 100),
           "val/rotation_error_deg": float(np.median(rot_err)),
           "val/gripper_accuracy": float(np.mean(grip_ok))}
    for kind, errs in errors.items():
        if errs:
            out[f"val/{kind}_position_error_cm"] = float(np.median(errs) * 100)
    return out


def sample_tasks(dataset) -> np.ndarray:
    """Per-sample task name (None: unknown) of a dataset or a ConcatDataset."""
    from maniskill_dda.data.keypose_dataset import sample_column

    return sample_column(dataset, "task_names", None)


def sample_weights(dataset, first_keypose_weight: float, task_weights: dict[str, float] | None = None
                   ) -> np.ndarray | None:
    """Batch-drawing probabilities: first keyposes of episodes `first_keypose_weight` times as likely as
    others, and the samples of each task in `task_weights` that many times as likely as the rest.

    None (uniform draws, as ``randint``) when every weight is 1. The first keypose is the one that
    has to find the object, and each episode has only one of them among 4-10 keyposes. A task of
    `task_weights` that the data does not hold is a ValueError naming the tasks it holds.
    """
    task_weights = dict(task_weights or {})
    if first_keypose_weight == 1.0 and all(v == 1.0 for v in task_weights.values()):
        return None
    w = np.where(keypose_indices(dataset) == 0, first_keypose_weight, 1.0)
    if task_weights:
        tasks = sample_tasks(dataset)
        held = sorted({t for t in tasks if t is not None})
        missing = sorted(set(task_weights) - set(held))
        if missing:
            raise ValueError(f"task_weights names task(s) {missing} that the training data does not hold; "
                             f"it holds {held}")
        w = w * np.array([task_weights.get(t, 1.0) for t in tasks])
    return w / w.sum()


def selection_error(val: dict[str, float]) -> float:
    """What picks the best checkpoint: the worse of the first- and later-keypose median errors (cm)."""
    parts = [val[k] for k in ("val/first_position_error_cm", "val/later_position_error_cm") if k in val]
    return max(parts) if parts else val["val/position_error_cm"]


def best_validation(history: list[dict[str, float]]) -> dict[str, float] | None:
    """The validation row whose weights are in ``best``: the first with the lowest `selection_error`."""
    return min(history, key=selection_error) if history else None


def check_trainable(policy: str) -> PolicyEntry:
    """The registry entry of `policy`; ValueError when it is unknown or has no training loss (the oracle)."""
    entry = get_policy_entry(policy)
    if not entry.policy_cls.trainable:
        raise ValueError(f"policy '{policy}' is not trainable; trainable policies: "
                         f"{sorted(n for n, e in POLICIES.items() if e.policy_cls.trainable)}")
    return entry


def resolve_training_data(paths: list[Path], run_dir: Path) -> list[Path]:
    """Training-set files for `paths`: .h5 files as given; demo folders built once into RUN/dataset.h5."""
    files = [Path(p) for p in paths if Path(p).is_file()]
    folders = [Path(p) for p in paths if Path(p).is_dir()]
    missing = [str(p) for p in paths if not Path(p).exists()]
    if missing:
        raise ValueError(f"--data path(s) not found: {missing}")
    if folders:
        from maniskill_dda.data.training_set import build_training_set

        built = Path(run_dir) / "dataset.h5"
        if not built.is_file():
            created = not Path(run_dir).exists()
            try:
                build_training_set(folders, built, progress=True)
            except BaseException:
                if created:  # a failed build leaves no empty run folder behind
                    shutil.rmtree(run_dir, ignore_errors=True)
                raise
        files.append(built)
    return files


def resolve_configs(
    policy: str,
    out: Path,
    preset: str | None = "cpu",
    steps: int | None = None,
    resume: bool = False,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    device: str | None = None,
) -> tuple[PolicyEntry, PolicyConfig, TrainConfig]:
    """The registry entry, policy config and train config a :func:`train` call with these arguments runs.

    Cheap (it reads at most `out/last`'s configs) and writes nothing, so a command checks its
    arguments with it before building a dataset: an unknown policy, preset or key, a bad value
    (``--steps -1``), nothing to resume or a run already in `out` is a ValueError naming it.
    """
    out = Path(out)
    entry = check_trainable(policy)
    overrides = dict(overrides or {})
    # The step count is part of the train config, so a resume (and a cosine LR horizon) needs no flag.
    for key, value in (("train_steps", steps), ("seed", seed), ("device", device)):
        if value is not None:
            overrides[key] = value
    if resume:
        if not (out / "last" / CONFIG_FILE).is_file():
            raise ValueError(f"nothing to resume in {out} (no last/ checkpoint); drop --resume to start")
        saved_config, saved_train = read_configs(out / "last")
        if saved_config.name != policy:
            raise ValueError(f"{out} holds a '{saved_config.name}' run, not '{policy}'")
        policy_over, train_over = split_values(overrides)
        config = entry.config_cls.from_dict({**saved_config.to_dict(), **policy_over})
        base_train = saved_train.to_dict() if saved_train is not None else dict(entry.config_cls.train_defaults)
        tcfg = TrainConfig.from_dict({**base_train, **train_over})
    else:
        if (out / "last").exists():
            raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
        config, tcfg = make_configs(policy, preset, **overrides)
    return entry, config, tcfg


def train(
    policy: str,
    data: list[Path],
    out: Path,
    preset: str | None = "cpu",
    steps: int | None = None,
    resume: bool = False,
    seed: int | None = None,
    overrides: dict[str, Any] | None = None,
    progress: bool = True,
    device: str | None = None,
) -> TrainResult:
    """Train (or resume) a policy; checkpoints go to `out/last` and `out/best`.

    The policy config and the :class:`~maniskill_dda.train_config.TrainConfig` come from the
    preset and the flat `overrides` (each key to the config that has it); `steps`, `seed` and
    `device`, when given, set those training keys. A resumed run starts from the configs saved
    in `out/last` and applies the overrides on top. Started by torchrun, every process trains
    on its shard of each global batch and the gradients are averaged (see
    :mod:`maniskill_dda.distributed`); rank 0 alone validates and writes the run folder.
    """
    from maniskill_dda.distributed import average_gradients, broadcast_parameters, init_distributed, shard_indices

    out = Path(out)
    entry, config, tcfg = resolve_configs(policy, out, preset, steps, resume, seed, overrides, device)
    ctx = init_distributed(tcfg.device)
    if tcfg.processes not in (1, ctx.world_size):
        raise ValueError(f"train config asks for processes={tcfg.processes} but {ctx.world_size} process(es) run; "
                         f"start with `torchrun --nproc-per-node {tcfg.processes} ...`")
    tcfg.processes = ctx.world_size
    tcfg.validate()
    total_steps, base_lr, lr_schedule = tcfg.train_steps, config.lr, config.lr_schedule
    train_set, stats, collate = load_datasets(list(data), "train", config, augment=tcfg.augment,
                                              augment_space=tcfg.augment_space, max_yaw=tcfg.augment_max_yaw,
                                              max_shift=tcfg.augment_max_shift, merge_actuation=tcfg.merge_actuation)
    val_set, _, _ = load_datasets(list(data), "val", config, augment=False, merge_actuation=tcfg.merge_actuation)

    if resume:  # positions stay normalised as in the run's first part
        stats = inherit_workspace(stats, out / "last")
    elif tcfg.init_from:
        stats = inherit_workspace(stats, tcfg.init_from)
    seed = tcfg.seed
    torch.manual_seed(seed)
    model = entry.policy_cls(config, stats).to(ctx.device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=config.lr,
                                  weight_decay=config.weight_decay)
    start, losses, best, seconds_before = 0, [], None, 0.0
    history: list[dict[str, float]] = []
    if resume:
        from safetensors.torch import load_file

        load_trained_state(model, load_file(str(out / "last" / "model.safetensors")), out / "last")
        state = load_train_state(out / "last")
        optimizer.load_state_dict(state["optimizer"])
        start, losses, best = int(state["step"]), list(state["losses"]), state.get("best")
        seconds_before = float(state.get("seconds", 0.0))
        history = list(state.get("validation", []))
        set_rng_state(state["rng"])
    elif tcfg.init_from:
        fresh = warm_start(model, tcfg.init_from, stats)
        if ctx.is_main:
            print(f"started from {tcfg.init_from}; {len(fresh)} fresh tensor(s): {fresh[:6]}")
    broadcast_parameters(model, ctx.world_size)
    if start >= total_steps:
        return TrainResult(start, losses, best, out, model)
    if tcfg.cache_image_features:
        from maniskill_dda.data.feature_cache import CachedImageFeatures

        train_set = CachedImageFeatures(train_set, model.image_features, progress=progress and ctx.is_main)
        if ctx.is_main and progress:
            print(f"cached the image features of {len(train_set)} samples ({train_set.nbytes / 2**20:.0f} MiB)")
    precision = forward_precision(tcfg.autocast, ctx.device)
    if ctx.is_main and precision != tcfg.autocast:
        print(f"autocast={tcfg.autocast!r} is not supported on {ctx.device} here; training in float32")

    from tensorboardX import SummaryWriter

    batch_size, val_every = tcfg.batch_size, tcfg.val_every
    writer = SummaryWriter(str(out / "tb")) if ctx.is_main else _NullWriter()
    draw_p = sample_weights(train_set, tcfg.first_keypose_weight, tcfg.task_weights)
    run_record = {"policy": policy, "preset": config.preset, "data": [str(d) for d in data], "seed": seed,
                  "steps": total_steps, "processes": ctx.world_size, "device": str(ctx.device),
                  "steps_done": start, "train_seconds": seconds_before, "config": config.to_dict(),
                  "train": tcfg.to_dict(), "forward_precision": precision}
    if ctx.is_main:
        write_json_atomic(out / "run.json", run_record)
    model.train()
    bar = tqdm(range(start, total_steps), initial=start, total=total_steps, desc=f"train {policy}",
               disable=not progress or not ctx.is_main)
    t0 = time.perf_counter()
    for step in bar:
        rng = np.random.RandomState(_step_seed(seed, step))
        idx = rng.randint(0, len(train_set), size=batch_size) if draw_p is None else \
            rng.choice(len(train_set), size=batch_size, p=draw_p)
        idx = shard_indices(idx, ctx.rank, ctx.world_size)
        torch.manual_seed(_step_seed(seed, step) + ctx.rank)  # + 0 in one process: the same draws as ever
        batch = _to_device(collate([train_set[int(i)] for i in idx]), ctx.device)
        with autocast(precision, ctx.device):
            loss, metrics = model.compute_loss(batch)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"non-finite loss {loss.item()} at step {step}; lower lr or check the data")
        lr = learning_rate(base_lr, lr_schedule, step, total_steps)
        for group in optimizer.param_groups:
            group["lr"] = lr
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        average_gradients(model, ctx.world_size)
        optimizer.step()
        losses.append(float(loss.item()))
        bar.set_postfix(loss=f"{losses[-1]:.4f}")
        writer.add_scalar("train/loss", losses[-1], step)
        writer.add_scalar("train/lr", lr, step)
        for k, v in metrics.items():
            writer.add_scalar(f"train/{k}", float(v), step)
        done = step + 1
        if ctx.is_main and (done % val_every == 0 or done == total_steps):
            val = validate(model, val_set)
            val["time/train_seconds"] = seconds_before + time.perf_counter() - t0
            for k, v in val.items():
                writer.add_scalar(k, v, done)
            history.append({"step": done, **val})
            write_json_atomic(out / "validation.json", history)
            improved = best is None or selection_error(val) < best
            if improved:
                best = selection_error(val)
                save_checkpoint(out / "best", model, stats, train_config=tcfg)
            if tcfg.keep_checkpoints:
                save_checkpoint(out / "steps" / str(done), model, stats, train_config=tcfg)
            save_checkpoint(out / "last", model, stats, {
                "optimizer": optimizer.state_dict(), "step": done, "losses": losses, "best": best,
                "rng": rng_state(), "seconds": val["time/train_seconds"], "validation": history},
                train_config=tcfg)
            # The budget actually spent (steps and wall time) is part of the run record.
            write_json_atomic(out / "run.json", {**run_record, "steps_done": done,
                                                 "train_seconds": val["time/train_seconds"]})
            writer.flush()
    writer.close()
    if ctx.world_size > 1:
        import torch.distributed as dist

        dist.barrier()  # the other ranks wait for rank 0's last checkpoint
    return TrainResult(total_steps, losses, best, out, model)


class _NullWriter:
    """The TensorBoard writer of a process that writes no logs (ranks other than 0)."""

    def add_scalar(self, *args: Any) -> None:
        """Discard a scalar."""

    def flush(self) -> None:
        """Nothing to flush."""

    def close(self) -> None:
        """Nothing to close."""


def _to_device(batch: dict[str, Any], device: torch.device) -> dict[str, Any]:
    if device.type == "cpu":
        return batch
    return {k: v.to(device, non_blocking=True) if torch.is_tensor(v) else v for k, v in batch.items()}
