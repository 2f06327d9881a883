"""The shared training loop: exact resume, checkpoints, loading, and bad input.

Uses a tiny registered toy policy and a synthetic dataset so the loop is tested apart
from any particular model.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass

import numpy as np
import pytest
import torch
from torch import nn

from maniskill_dda import train as train_mod
from maniskill_dda.actions import Keypose
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.policies.base import Policy, PolicyConfig, register_policy
from maniskill_dda.policies.checkpoint import load_policy


@dataclass
class ToyConfig(PolicyConfig):
    name = "_toy"
    hidden: int = 16
    lr: float = 1e-2
    lr_schedule: str = "constant"
    weight_decay: float = 0.0
    train_defaults = {"batch_size": 4, "val_every": 3, "train_steps": 6}

    def validate(self) -> None:
        super().validate()
        if self.hidden < 1:
            raise ValueError("hidden must be >= 1")


@register_policy(ToyConfig, presets={"cpu": {"hidden": 8}})
class ToyPolicy(Policy):
    """Predicts the target position from the proprio and a noisy image summary."""

    def __init__(self, config: ToyConfig, stats: DatasetStats) -> None:
        super().__init__(config, stats)
        self.net = nn.Sequential(nn.Linear(9, config.hidden), nn.ReLU(), nn.Linear(config.hidden, 3))

    def _features(self, proprio: torch.Tensor, xyz: torch.Tensor) -> torch.Tensor:
        return torch.cat([proprio[:, -1, :3], xyz.mean(dim=(1, 3, 4)), proprio[:, -1, 3:6]], -1)

    def compute_loss(self, batch):
        noise = 0.01 * torch.randn_like(batch["proprio"])  # exercises the reseeded global RNG
        pred = self.net(self._features(batch["proprio"] + noise, batch["xyz"]))
        loss = (pred - batch["action"][:, -1, :3]).abs().mean()
        return loss, {"l1": float(loss)}

    @torch.no_grad()
    def predict(self, batch):
        pos = self.net(self._features(torch.as_tensor(batch["proprio"]), torch.as_tensor(batch["xyz"]))).numpy()
        return [Keypose(p, [1, 0, 0, 0], True) for p in pos]


class SyntheticDataset(torch.utils.data.Dataset):
    def __init__(self, n: int, seed: int) -> None:
        rng = np.random.RandomState(seed)
        self.proprio = rng.uniform(-0.3, 0.3, size=(n, 3, 8)).astype(np.float32)
        self.proprio[..., 3:7] = [1, 0, 0, 0]
        self.xyz = rng.uniform(-0.5, 0.5, size=(n, 1, 3, 8, 8)).astype(np.float32)
        self.action = np.concatenate([self.proprio[:, -1:, :3] + 0.1, np.tile([[1, 0, 0, 0, 1]], (n, 1, 1))],
                                     -1).astype(np.float32)

    def __len__(self):
        return len(self.proprio)

    def __getitem__(self, i):
        return {"rgb": torch.zeros(1, 3, 8, 8), "xyz": torch.as_tensor(self.xyz[i]),
                "proprio": torch.as_tensor(self.proprio[i]), "action": torch.as_tensor(self.action[i]),
                "instruction": "reach", "task_id": torch.tensor(0), "variation": torch.tensor(0)}

    @staticmethod
    def collate(samples):
        out = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if k != "instruction"}
        out["instruction"] = [s["instruction"] for s in samples]
        return out


STATS = DatasetStats(workspace_min=[-1, -1, -1], workspace_max=[1, 1, 1], cameras=["front"], image_size=8,
                     tasks=["RLB-OpenDrawer-v1"], num_samples=40)


@pytest.fixture
def synthetic(monkeypatch):
    def fake(paths, split, config, augment, **augment_settings):
        if not paths:
            raise ValueError("no training data given")
        return SyntheticDataset(32 if split == "train" else 8, 0 if split == "train" else 1), STATS, \
            SyntheticDataset.collate

    monkeypatch.setattr(train_mod, "load_datasets", fake)


def _train(out, **kw):
    kw.setdefault("overrides", {"cameras": ("front",), "image_size": 16})
    return train_mod.train("_toy", [out / "data"], out / "run", preset="cpu", progress=False, **kw)


def test_resume_gives_the_same_losses_as_an_uninterrupted_run(tmp_path, synthetic):
    full = _train(tmp_path / "a", steps=6)
    first = _train(tmp_path / "b", steps=3)
    resumed = _train(tmp_path / "b", steps=6, resume=True)
    assert len(full.losses) == 6 and first.losses == full.losses[:3]
    assert resumed.losses == full.losses
    a = load_policy(tmp_path / "a" / "run", which="last").state_dict()
    b = load_policy(tmp_path / "b" / "run", which="last").state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_interrupted_cosine_run_resumes_exactly(tmp_path, synthetic, monkeypatch):
    overrides = {"cameras": ("front",), "image_size": 16, "lr_schedule": "cosine"}
    full = _train(tmp_path / "a", steps=6, overrides=overrides)
    calls = {"n": 0}
    original = ToyPolicy.compute_loss

    def crash_on_fifth(self, batch):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return original(self, batch)

    monkeypatch.setattr(ToyPolicy, "compute_loss", crash_on_fifth)
    with pytest.raises(KeyboardInterrupt):
        _train(tmp_path / "b", steps=6, overrides=overrides)
    monkeypatch.setattr(ToyPolicy, "compute_loss", original)
    resumed = _train(tmp_path / "b", resume=True, overrides={})  # the horizon comes from the checkpoint
    assert resumed.losses == full.losses
    history = json.loads((tmp_path / "b" / "run" / "validation.json").read_text())
    assert [h["step"] for h in history] == [3, 6]  # the pre-interruption validation is kept
    reference = json.loads((tmp_path / "a" / "run" / "validation.json").read_text())
    assert [h["val/position_error_cm"] for h in history] == [h["val/position_error_cm"] for h in reference]
    assert train_mod.learning_rate(1.0, "cosine", 0, 6) == 1.0 and train_mod.learning_rate(1.0, "cosine", 6, 6) < 1e-12
    assert 0.49 < train_mod.learning_rate(1.0, "cosine", 3, 6) < 0.51


def test_checkpoint_folders_and_loading(tmp_path, synthetic):
    result = _train(tmp_path, steps=6)
    run = tmp_path / "run"
    for name in ("last", "best"):
        assert {"model.safetensors", "config.json", "stats.json"} <= {p.name for p in (run / name).iterdir()}
    assert (run / "last" / "train_state.safetensors").is_file() and any((run / "tb").iterdir())
    policy = load_policy(run)
    assert isinstance(policy, ToyPolicy) and not policy.training and policy.config.hidden == 8
    assert result.best_val_position_cm is not None and result.best_val_position_cm >= 0
    assert json.loads((run / "best" / "config.json").read_text())["policy"] == "_toy"
    record = json.loads((run / "run.json").read_text())
    assert record["steps"] == record["steps_done"] == 6 and record["train_seconds"] > 0  # the budget spent
    assert not list(run.glob(".*tmp*")), "temporary checkpoint folders left behind"


def test_bad_checkpoints_are_clear_errors(tmp_path, synthetic):
    with pytest.raises(ValueError, match="checkpoint not found"):
        load_policy(tmp_path / "nope")
    _train(tmp_path, steps=3)
    run = tmp_path / "run"
    (run / "best" / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="corrupt"):
        load_policy(run, which="best")
    cfg = json.loads((run / "last" / "config.json").read_text())
    (run / "last" / "config.json").write_text(json.dumps({**cfg, "bogus_key": 1}))
    with pytest.raises(ValueError, match="unknown config key.*bogus_key"):
        load_policy(run, which="last")
    (run / "last" / "config.json").write_text(json.dumps({**cfg, "hidden": 5}))
    with pytest.raises(ValueError, match="does not match the model"):
        load_policy(run, which="last")


def test_training_input_errors(tmp_path, synthetic):
    with pytest.raises(ValueError, match="no training data"):
        train_mod.train("_toy", [], tmp_path / "run", preset="cpu", steps=1, progress=False)
    with pytest.raises(ValueError, match="unknown policy"):
        train_mod.train("nope", [tmp_path], tmp_path / "run", preset="cpu", steps=1, progress=False)
    with pytest.raises(ValueError, match="nothing to resume"):
        _train(tmp_path, steps=1, resume=True)
    _train(tmp_path, steps=1)
    with pytest.raises(ValueError, match="already holds a run"):
        _train(tmp_path, steps=1)


def test_config_validates_itself():
    with pytest.raises(ValueError, match="hidden"):
        ToyConfig(hidden=0)
    with pytest.raises(ValueError, match="unknown config key"):
        ToyConfig.from_dict({"hiddn": 3})
    cfg = ToyConfig(cameras=["front"])
    assert ToyConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    assert dataclasses.asdict(cfg)["cameras"] == ("front",)


def test_first_keyposes_are_drawn_more_often_when_weighted():
    class Indexed(torch.utils.data.Dataset):
        keypose_index = np.array([0, 1, 2, 3, 0, 1, 2, 3])

        def __len__(self):
            return 8

    assert train_mod.sample_weights(Indexed(), 1.0) is None
    p = train_mod.sample_weights(Indexed(), 3.0)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] == pytest.approx(3 * p[1]) and p[4] == p[0] and p[1] == p[2] == p[3]


def test_task_weights_multiply_the_draws_of_their_tasks_samples():
    class Tasked(torch.utils.data.Dataset):
        keypose_index = np.array([0, 1, 0, 1, 0, 1])
        task_names = np.array(["A", "A", "B", "B", "C", "C"], dtype=object)

        def __len__(self):
            return 6

    assert train_mod.sample_weights(Tasked(), 1.0, {"A": 1.0}) is None
    p = train_mod.sample_weights(Tasked(), 2.0, {"B": 4.0})
    assert p.sum() == pytest.approx(1.0)
    assert p[2] == pytest.approx(4 * p[0]) and p[3] == pytest.approx(4 * p[1]) and p[0] == pytest.approx(2 * p[1])
    assert p[4] == p[0] and p[5] == p[1]
    draws = np.random.RandomState(0).choice(6, size=60_000, p=p)
    share_b = np.isin(draws, [2, 3]).mean()
    assert share_b == pytest.approx(4 / 6, abs=0.01)  # B's weight 4 against 1 + 1
    with pytest.raises(ValueError, match=r"does not hold.*\['A', 'B', 'C'\]"):
        train_mod.sample_weights(Tasked(), 1.0, {"RLB-SlideBlock-v1": 3.0})
    with pytest.raises(ValueError, match="task_weights must map task ids to weights > 0"):
        train_mod.TrainConfig(task_weights={"A": 0})


def test_training_keys_live_in_the_train_config_and_resume_from_it(tmp_path, synthetic):
    """The checkpoint's config.json holds the policy only; a resumed run keeps its saved training settings."""
    from maniskill_dda.policies.checkpoint import read_configs

    overrides = {"cameras": ("front",), "image_size": 16, "batch_size": 2, "val_every": 2}
    full = _train(tmp_path / "a", steps=4, overrides=overrides)
    _train(tmp_path / "b", steps=2, overrides=overrides)
    resumed = _train(tmp_path / "b", steps=4, resume=True, overrides={})  # batch 2, every 2: from the checkpoint
    assert resumed.losses == full.losses
    run = tmp_path / "b" / "run"
    saved = json.loads((run / "last" / "config.json").read_text())
    assert not set(saved) & {"batch_size", "train_steps", "val_every", "seed", "augment"}
    config, tcfg = read_configs(run / "last")
    assert config.hidden == 8 and (tcfg.batch_size, tcfg.val_every, tcfg.train_steps) == (2, 2, 4)
    record = json.loads((run / "run.json").read_text())
    assert record["train"]["batch_size"] == 2 and "batch_size" not in record["config"]
    assert [h["step"] for h in json.loads((run / "validation.json").read_text())] == [2, 4]


def test_a_checkpoint_from_before_the_split_loads_and_yields_its_train_config(tmp_path, synthetic):
    """Old config.json files kept every training key; they are split off on load, not rejected."""
    from maniskill_dda.policies.checkpoint import read_configs

    _train(tmp_path, steps=3)
    folder = tmp_path / "run" / "best"
    (folder / "train_config.json").unlink()
    cfg = json.loads((folder / "config.json").read_text())
    legacy = {**cfg, "batch_size": 3, "train_steps": 9, "val_every": 3, "seed": 5, "augment": False,
              "first_keypose_weight": 2.0}
    (folder / "config.json").write_text(json.dumps(legacy))
    policy = load_policy(folder)
    assert policy.config.hidden == 8
    _, tcfg = read_configs(folder)
    assert (tcfg.batch_size, tcfg.train_steps, tcfg.seed, tcfg.augment, tcfg.first_keypose_weight) == \
        (3, 9, 5, False, 2.0)


def test_processes_must_match_the_world_size(tmp_path, synthetic):
    with pytest.raises(ValueError, match="torchrun --nproc-per-node 2"):
        _train(tmp_path, steps=1, overrides={"cameras": ("front",), "image_size": 16, "processes": 2})
    with pytest.raises(ValueError, match="does not split evenly"):
        _train(tmp_path / "b", steps=1, overrides={"cameras": ("front",), "image_size": 16, "processes": 3,
                                                   "batch_size": 4})


def test_init_from_starts_from_a_checkpoint_and_refuses_one_that_does_not_fit(tmp_path, synthetic):
    _train(tmp_path / "a", steps=6)
    source = tmp_path / "a" / "run" / "last"
    trained = load_policy(source).state_dict()
    # lr 1e-12: the warm-started weights are the source's, not a fresh initialisation.
    _train(tmp_path / "b", steps=1, overrides={"cameras": ("front",), "image_size": 16, "lr": 1e-12,
                                               "init_from": str(source)})
    warm = load_policy(tmp_path / "b" / "run", which="last").state_dict()
    assert all(torch.allclose(warm[k], trained[k], atol=1e-9) for k in trained)
    cold = _train(tmp_path / "c", steps=1, overrides={"cameras": ("front",), "image_size": 16, "lr": 1e-12})
    assert not all(torch.allclose(cold.model.state_dict()[k], trained[k]) for k in trained)
    record = json.loads((tmp_path / "b" / "run" / "run.json").read_text())
    assert record["train"]["init_from"] == str(source)

    with pytest.raises(ValueError, match="do not fit the new model"):
        _train(tmp_path / "d", steps=1, overrides={"cameras": ("front",), "image_size": 16, "hidden": 5,
                                                   "init_from": str(source)})


def test_a_run_from_a_checkpoint_keeps_its_workspace_bounds_and_refuses_data_far_outside(tmp_path, synthetic):
    # the synthetic data's bounds are [-1, 1] on every axis
    _train(tmp_path / "a", steps=3)
    source = tmp_path / "a" / "run" / "last"
    stats = json.loads((source / "stats.json").read_text())
    over = {"cameras": ("front",), "image_size": 16, "init_from": str(source)}
    for name, high in (("wider", [2.0, 2.0, 2.0]), ("1 cm short", [0.99, 1.0, 1.0])):
        (source / "stats.json").write_text(json.dumps({**stats, "workspace_max": high}))
        _train(tmp_path / name, steps=1, overrides=over)
        kept = json.loads((tmp_path / name / "run" / "last" / "stats.json").read_text())
        assert kept["workspace_max"] == high and kept["workspace_min"] == [-1, -1, -1]
    (source / "stats.json").write_text(json.dumps({**stats, "workspace_max": [1.0, 0.9, 1.0]}))
    with pytest.raises(ValueError, match=r"10\.0 cm beyond the checkpoint's .* on axis y"):
        _train(tmp_path / "far", steps=1, overrides=over)


def test_resuming_keeps_the_runs_own_workspace_bounds(tmp_path, synthetic):
    _train(tmp_path, steps=2)
    last = tmp_path / "run" / "last" / "stats.json"
    stats = json.loads(last.read_text())
    last.write_text(json.dumps({**stats, "workspace_min": [-1.5, -1.5, -1.5]}))
    _train(tmp_path, steps=3, resume=True)
    assert json.loads(last.read_text())["workspace_min"] == [-1.5, -1.5, -1.5]


def test_merged_training_sets_use_their_common_cameras_and_refuse_other_image_sizes():
    a = DatasetStats(workspace_min=[-1, -1, -1], workspace_max=[1, 1, 1], cameras=["front", "left", "wrist"],
                     image_size=128, tasks=["A"], num_samples=3)
    b = DatasetStats(workspace_min=[-2, -1, -1], workspace_max=[1, 1, 3], cameras=["wrist", "front"],
                     image_size=128, tasks=["B"], num_samples=4)
    merged = train_mod.merge_stats([a, b])
    assert merged.cameras == ["front", "wrist"] and merged.tasks == ["A", "B"] and merged.num_samples == 7
    assert merged.workspace_min == [-2, -1, -1] and merged.workspace_max == [1, 1, 3]
    with pytest.raises(ValueError, match=r"different image sizes \[64, 128\]"):
        train_mod.merge_stats([a, DatasetStats(workspace_min=[-1] * 3, workspace_max=[1] * 3, cameras=["front"],
                                               image_size=64)])
    with pytest.raises(ValueError, match="share no camera"):
        train_mod.merge_stats([a, DatasetStats(workspace_min=[-1] * 3, workspace_max=[1] * 3, cameras=["top"])])


def test_keep_checkpoints_keeps_one_per_validation(tmp_path, synthetic):
    _train(tmp_path, steps=6, overrides={"cameras": ("front",), "image_size": 16, "keep_checkpoints": True})
    run = tmp_path / "run"
    assert sorted(p.name for p in (run / "steps").iterdir()) == ["3", "6"]
    at_6, last = load_policy(run / "steps" / "6").state_dict(), load_policy(run, which="last").state_dict()
    assert all(torch.equal(at_6[k], last[k]) for k in last)
    at_3 = load_policy(run / "steps" / "3").state_dict()
    assert not all(torch.equal(at_3[k], last[k]) for k in last)


def test_bf16_autocast_runs_the_forward_pass_in_bf16_or_falls_back_and_says_so(tmp_path, synthetic, monkeypatch,
                                                                              capsys):
    seen = []
    original = ToyPolicy.compute_loss

    def recording(self, batch):
        seen.append(torch.is_autocast_enabled("cpu") and torch.get_autocast_dtype("cpu") == torch.bfloat16)
        return original(self, batch)

    monkeypatch.setattr(ToyPolicy, "compute_loss", recording)
    overrides = {"cameras": ("front",), "image_size": 16, "autocast": "bf16"}
    monkeypatch.setattr(train_mod, "bf16_supported", lambda device: True)
    result = _train(tmp_path / "a", steps=3, overrides=overrides)
    assert seen == [True] * 3 and all(np.isfinite(result.losses))
    assert json.loads((tmp_path / "a" / "run" / "run.json").read_text())["forward_precision"] == "bf16"
    seen.clear()
    monkeypatch.setattr(train_mod, "bf16_supported", lambda device: False)
    _train(tmp_path / "b", steps=3, overrides=overrides)
    assert seen == [False] * 3
    assert "not supported" in capsys.readouterr().out
    assert json.loads((tmp_path / "b" / "run" / "run.json").read_text())["forward_precision"] == "none"
    with pytest.raises(ValueError, match="autocast must be one of"):
        _train(tmp_path / "c", steps=1, overrides={**overrides, "autocast": "fp8"})


def test_caching_image_features_is_refused_where_nothing_can_be_cached(tmp_path, synthetic):
    # the toy policy has no frozen trunk
    with pytest.raises(ValueError, match="no frozen image features"):
        _train(tmp_path, steps=1, overrides={"cameras": ("front",), "image_size": 16, "augment": False,
                                             "cache_image_features": True})
    # image-space augmentation changes the images at every draw
    with pytest.raises(ValueError, match="augment_space"):
        _train(tmp_path / "b", steps=1, overrides={"cameras": ("front",), "image_size": 16,
                                                   "cache_image_features": True})
