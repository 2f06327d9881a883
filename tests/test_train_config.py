"""The policy config / train config split: routing of flat keys, validation, and the committed checkpoints."""

from __future__ import annotations

from pathlib import Path

import pytest

from maniskill_dda.policies.base import POLICIES, make_config, make_configs, make_train_config
from maniskill_dda.train_config import TRAIN_KEYS, TrainConfig, split_values

ROOT = Path(__file__).resolve().parents[1]


def test_flat_keys_go_to_the_config_that_owns_them():
    config, tcfg = make_configs("3dda", "cpu", attention="absolute", batch_size=4, augment=False)
    assert config.attention == "absolute" and not hasattr(config, "batch_size")
    assert (tcfg.batch_size, tcfg.augment, tcfg.train_steps) == (4, False, 7000)  # the preset's steps
    assert make_config("3dda", "cpu", batch_size=4) == make_config("3dda", "cpu")  # the policy part only
    assert make_train_config("3dda").train_steps == 100_000  # 3DDA's train_defaults
    assert make_train_config("dp3", "cpu").augment is False
    policy_part, train_part = split_values({"lr": 1e-3, "seed": 2, "nope": 1})
    assert policy_part == {"lr": 1e-3, "nope": 1} and train_part == {"seed": 2}


def test_no_policy_config_keeps_a_training_field():
    for name, entry in POLICIES.items():
        fields = set(entry.config_cls.__dataclass_fields__)
        assert not fields & TRAIN_KEYS, f"{name} config still has training fields {sorted(fields & TRAIN_KEYS)}"
        assert set(entry.config_cls.train_defaults) <= TRAIN_KEYS, name


def test_bad_training_values_and_misplaced_keys_are_clear_errors():
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        make_configs("3dda", "cpu", batch_size=0)
    with pytest.raises(ValueError, match="device must be one of"):
        TrainConfig(device="tpu")
    with pytest.raises(ValueError, match="unknown config key.*bogus"):
        make_configs("3dda", "cpu", bogus=1)
    entry = POLICIES["3dda"]
    with pytest.raises(ValueError, match=r"\['batch_size'\] are training settings"):
        entry.config_cls.from_dict({**make_config("3dda", "cpu").to_dict(), "batch_size": 8})
    with pytest.raises(ValueError, match="unknown training key"):
        TrainConfig.from_dict({"steps": 3})
    assert TrainConfig.from_dict(TrainConfig(batch_size=6, processes=3).to_dict()).processes == 3


@pytest.mark.parametrize("name", sorted(p.name for p in (ROOT / "leaderboard" / "checkpoints").iterdir()
                                        if (p / "best" / "config.json").is_file()))
def test_committed_checkpoints_still_load_their_configs(name):
    """Every committed checkpoint's config (written before the split) reads as a policy and a train config."""
    from maniskill_dda.io import read_json
    from maniskill_dda.policies.checkpoint import read_configs

    folder = ROOT / "leaderboard" / "checkpoints" / name / "best"
    config, tcfg = read_configs(folder)
    run = read_json(folder.parent / "run.json", "run record") if (folder.parent / "run.json").is_file() else {}
    assert tcfg is not None and tcfg.train_steps == run.get("steps", tcfg.train_steps)
    assert config.name == read_json(folder / "config.json", "config")["policy"]
