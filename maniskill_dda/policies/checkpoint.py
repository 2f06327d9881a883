"""Checkpoint folders: `model.safetensors`, `config.json`, `stats.json`, `train_config.json`, and the train state.

`config.json` is the policy config (what rebuilds the model), `train_config.json` the
:class:`~maniskill_dda.train_config.TrainConfig` of the run that wrote it. Checkpoints from
before that split have no `train_config.json` and keep the training keys in `config.json`;
:func:`read_configs` splits them, so they load as they are.

Layout of a run folder `RUN/`:
    RUN/last/   the latest checkpoint (with `train_state.safetensors` + `train_state.json`)
    RUN/best/   the checkpoint with the best validation position error
    RUN/tb/     TensorBoard scalars
    RUN/steps/<step>/  an inference checkpoint per validation (``keep_checkpoints``)
Nothing is pickled: tensors go to safetensors, everything else to JSON. Every folder is
written under a temporary name and renamed into place, so a crash never leaves a
half-written checkpoint.
"""

from __future__ import annotations

import dataclasses
import json
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.io import read_json, replace_dir, write_json_atomic
from maniskill_dda.policies.base import Policy, PolicyConfig, get_policy_entry
from maniskill_dda.train_config import TrainConfig, split_values

MODEL_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
STATS_FILE = "stats.json"
TRAIN_CONFIG_FILE = "train_config.json"
STATE_TENSORS = "train_state.safetensors"
STATE_JSON = "train_state.json"


def _split_state(obj: Any, prefix: str, tensors: dict[str, torch.Tensor]) -> Any:
    """Replace every tensor in a nested structure by a reference into `tensors`."""
    if isinstance(obj, torch.Tensor):
        tensors[prefix] = obj.detach().cpu().contiguous()
        return {"__tensor__": prefix}
    if isinstance(obj, dict):
        return {"__dict__": [[_split_state(k, f"{prefix}.k{i}", tensors), _split_state(v, f"{prefix}.{i}", tensors)]
                             for i, (k, v) in enumerate(obj.items())]}
    if isinstance(obj, (list, tuple)):
        items = [_split_state(v, f"{prefix}.{i}", tensors) for i, v in enumerate(obj)]
        return {"__tuple__": items} if isinstance(obj, tuple) else items
    if isinstance(obj, np.ndarray):
        return {"__ndarray__": obj.tolist(), "dtype": str(obj.dtype)}
    return obj


def _join_state(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Inverse of `_split_state`."""
    if isinstance(obj, dict):
        if "__tensor__" in obj:
            return tensors[obj["__tensor__"]]
        if "__dict__" in obj:
            return {_join_state(k, tensors): _join_state(v, tensors) for k, v in obj["__dict__"]}
        if "__tuple__" in obj:
            return tuple(_join_state(v, tensors) for v in obj["__tuple__"])
        if "__ndarray__" in obj:
            return np.asarray(obj["__ndarray__"], dtype=obj["dtype"])
        return {k: _join_state(v, tensors) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join_state(v, tensors) for v in obj]
    return obj


def rng_state() -> dict[str, Any]:
    """The torch, numpy and python RNG states."""
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what `rng_state` returned."""
    torch.set_rng_state(state["torch"])
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), int(pos), int(has_gauss), float(cached)))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))


def save_checkpoint(folder: str | Path, policy: Policy, stats: DatasetStats,
                    train_state: dict[str, Any] | None = None, train_config: TrainConfig | None = None) -> Path:
    """Write a checkpoint folder atomically (replacing an existing one); `train_config` is recorded beside it."""
    folder = Path(folder)
    tmp = folder.with_name(f".{folder.name}.tmp")
    if tmp.exists():
        import shutil

        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    save_file(trained_state(policy), str(tmp / MODEL_FILE))
    write_json_atomic(tmp / CONFIG_FILE, policy.config.to_dict())
    write_json_atomic(tmp / STATS_FILE, stats.to_dict())
    if train_config is not None:
        write_json_atomic(tmp / TRAIN_CONFIG_FILE, train_config.to_dict())
    if train_state is not None:
        tensors: dict[str, torch.Tensor] = {}
        structure = _split_state(train_state, "s", tensors)
        save_file(tensors, str(tmp / STATE_TENSORS))
        write_json_atomic(tmp / STATE_JSON, structure)
    replace_dir(tmp, folder)
    return folder


def trained_state(policy: Policy) -> dict[str, torch.Tensor]:
    """The policy's state dict without its frozen pretrained weights (``Policy.pretrained_prefixes``)."""
    skip = policy.pretrained_prefixes()
    return {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()
            if not any(k.startswith(p) for p in skip)}


def load_trained_state(policy: Policy, state: dict[str, torch.Tensor], source: str | Path) -> None:
    """Load a checkpoint's tensors: every key must match, except the pretrained ones the policy already holds.

    Raises ValueError naming `source` and the offending keys.
    """
    skip = policy.pretrained_prefixes()
    try:
        result = policy.load_state_dict(state, strict=False)
    except RuntimeError as e:
        raise ValueError(f"checkpoint {source} does not match the model built from its config: {e}") from e
    missing = [k for k in result.missing_keys if not any(k.startswith(p) for p in skip)]
    if missing or result.unexpected_keys:
        raise ValueError(f"checkpoint {source} does not match the model built from its config: "
                         f"{len(missing)} missing key(s) {missing[:5]}, {len(result.unexpected_keys)} unexpected "
                         f"key(s) {result.unexpected_keys[:5]}")


#: how far (metres, per axis) new training data may reach beyond a checkpoint's workspace bounds when
#: a run continues from it; the bounds already hold the data's extent plus a 5 cm margin
#: (`mdda build-dataset`), so positions this far out still normalise to about [-1.1, 1.1]
WORKSPACE_TOLERANCE = 0.02


def inherit_workspace(stats: DatasetStats, path: str | Path, tolerance: float = WORKSPACE_TOLERANCE) -> DatasetStats:
    """``stats`` with the workspace bounds of the checkpoint at ``path``: a run that continues from a
    checkpoint (``init_from``, or ``--resume``) normalises positions as the checkpoint did.

    More demos of the same tasks give bounds a few millimetres apart, so the data may reach up to
    ``tolerance`` metres beyond the checkpoint's bounds; further is a ValueError that names the axis.
    """
    folder = resolve_checkpoint(path)
    theirs = DatasetStats.from_dict(read_json(folder / STATS_FILE, "checkpoint dataset statistics"))
    lo, hi = np.asarray(theirs.workspace_min), np.asarray(theirs.workspace_max)
    below = lo - np.asarray(stats.workspace_min)
    above = np.asarray(stats.workspace_max) - hi
    worst = int(np.argmax(np.maximum(below, above)))
    if max(below[worst], above[worst]) > tolerance:
        raise ValueError(f"{folder}: the data's workspace {stats.workspace_min}..{stats.workspace_max} reaches "
                         f"{max(below[worst], above[worst]) * 100:.1f} cm beyond the checkpoint's "
                         f"{theirs.workspace_min}..{theirs.workspace_max} on axis {'xyz'[worst]} (at most "
                         f"{tolerance * 100:.0f} cm is allowed); train on data from the same tasks and scenes, "
                         "or start from scratch")
    return dataclasses.replace(stats, workspace_min=list(theirs.workspace_min),
                               workspace_max=list(theirs.workspace_max))


def warm_start(policy: Policy, path: str | Path, stats: DatasetStats) -> list[str]:
    """Load a checkpoint's weights into a new ``policy`` (``TrainConfig.init_from``); returns the fresh keys.

    Every tensor of the checkpoint must exist in ``policy`` with the same shape, and its
    workspace bounds must equal ``stats``' (positions are normalised with them; the training loop
    gives the new run the checkpoint's bounds with :func:`inherit_workspace`). Keys of the
    policy that the checkpoint lacks (modules the new config adds) keep their initialisation.
    """
    folder = resolve_checkpoint(path)
    theirs = DatasetStats.from_dict(read_json(folder / STATS_FILE, "checkpoint dataset statistics"))
    if not (np.allclose(theirs.workspace_min, stats.workspace_min) and
            np.allclose(theirs.workspace_max, stats.workspace_max)):
        raise ValueError(f"init_from {folder}: its workspace bounds {theirs.workspace_min}..{theirs.workspace_max} "
                         f"differ from the data's {stats.workspace_min}..{stats.workspace_max}; train on the "
                         f"same data (or data with the same bounds), or start from scratch")
    state = _load_tensors(folder / MODEL_FILE)
    own = policy.state_dict()
    bad = [f"{k} {tuple(v.shape)} vs {tuple(own[k].shape) if k in own else 'absent'}"
           for k, v in state.items() if k not in own or own[k].shape != v.shape]
    if bad:
        raise ValueError(f"init_from {folder}: {len(bad)} weight(s) do not fit the new model, e.g. {bad[:3]}; "
                         f"the new config may change a size (embedding_dim, cameras, ...) but only add modules")
    policy.load_state_dict(state, strict=False)
    skip = policy.pretrained_prefixes()
    return sorted(k for k in own if k not in state and not any(k.startswith(p) for p in skip))


def resolve_checkpoint(path: str | Path, which: str = "best") -> Path:
    """A checkpoint folder from a run folder (`RUN/best`, falling back to `RUN/last`) or a checkpoint path."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"checkpoint not found: {path} (give a run folder from `mdda train` or its last/ or best/)")
    if (path / CONFIG_FILE).is_file():
        return path
    for name in (which, "last", "best"):
        if (path / name / CONFIG_FILE).is_file():
            return path / name
    raise ValueError(f"{path} holds no checkpoint ({CONFIG_FILE} missing); was the run trained?")


def _load_tensors(path: Path) -> dict[str, torch.Tensor]:
    if not path.is_file():
        raise ValueError(f"checkpoint file missing: {path}")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError) as e:
        raise ValueError(f"checkpoint file {path} is corrupt ({e}); retrain or restore it") from e


def read_configs(folder: str | Path) -> tuple[PolicyConfig, TrainConfig | None]:
    """The (policy config, train config) saved in a checkpoint folder.

    The train config is None for a checkpoint that records none (written outside the training
    loop). A checkpoint from before the split keeps its training keys in ``config.json``; they
    are split off here into the train config, on top of the policy's ``train_defaults``.
    """
    folder = Path(folder)
    config_data = read_json(folder / CONFIG_FILE, "checkpoint config")
    if "policy" not in config_data:
        raise ValueError(f"{folder / CONFIG_FILE} does not name its policy")
    entry = get_policy_entry(config_data["policy"])
    policy_values, legacy_train = split_values(config_data)
    config = entry.config_cls.from_dict(policy_values)
    if (folder / TRAIN_CONFIG_FILE).is_file():
        train_values = read_json(folder / TRAIN_CONFIG_FILE, "checkpoint train config")
    elif legacy_train:
        train_values = {**entry.config_cls.train_defaults, **legacy_train}
    else:
        return config, None
    try:
        return config, TrainConfig.from_dict(train_values)
    except ValueError as e:
        raise ValueError(f"{folder}: its train config is invalid ({e})") from e


def load_policy(path: str | Path, which: str = "best", device: str = "cpu") -> Policy:
    """Restore a policy for inference from a checkpoint folder alone (eval mode)."""
    folder = resolve_checkpoint(path, which)
    config, _ = read_configs(folder)
    entry = get_policy_entry(config.name)
    stats = DatasetStats.from_dict(read_json(folder / STATS_FILE, "checkpoint dataset statistics"))
    policy = entry.policy_cls(config, stats)
    load_trained_state(policy, _load_tensors(folder / MODEL_FILE), folder)
    policy.to(device).eval()
    policy.stats = stats
    return policy


def load_train_state(folder: str | Path) -> dict[str, Any]:
    """The train state saved next to a checkpoint (optimizer, step, RNG states)."""
    folder = Path(folder)
    structure_path = folder / STATE_JSON
    if not structure_path.is_file():
        raise ValueError(f"no train state in {folder}; cannot resume (start without --resume)")
    try:
        structure = json.loads(structure_path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"train state {structure_path} is corrupt ({e})") from e
    return _join_state(structure, _load_tensors(folder / STATE_TENSORS))
