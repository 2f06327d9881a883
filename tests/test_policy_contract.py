"""The declared Policy interface, checked on every registered policy and every preset.

A new policy (a folder under ``baselines/``) is picked up here with no edit: it must build
from each of its presets, train one step, round-trip through a checkpoint with identical
outputs, act in world coordinates with unit wxyz quaternions, and reject unknown config keys.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.observation import CameraView, PosedObservation
from maniskill_dda.policies.base import POLICIES, Policy, make_config
from maniskill_dda.policies.checkpoint import load_policy, save_checkpoint

LOW, HIGH = np.array([-0.4, -0.5, 0.0]), np.array([0.4, 0.3, 0.6])

# The package's own policies (test modules register test doubles in the same registry).
SHIPPED = {name: entry for name, entry in POLICIES.items() if entry.policy_cls.__module__.startswith("maniskill_dda.")}
CASES = [(name, preset) for name, entry in sorted(SHIPPED.items()) for preset in (sorted(entry.presets) or [None])]


def _stats(config) -> DatasetStats:
    return DatasetStats(workspace_min=LOW.tolist(), workspace_max=HIGH.tolist(), cameras=list(config.cameras),
                        image_size=config.image_size, tasks=["RLB-OpenDrawer-v1"])


def _batch(config, b: int = 2, seed: int = 0) -> dict:
    gen = np.random.RandomState(seed)
    v, s = len(config.cameras), config.image_size
    xyz = LOW[None, None, :, None, None] + gen.rand(b, v, 3, s, s) * (HIGH - LOW)[None, None, :, None, None]

    def poses(n: int) -> np.ndarray:
        q = gen.randn(b, n, 4)
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
        return np.concatenate([LOW + gen.rand(b, n, 3) * (HIGH - LOW), q, gen.rand(b, n, 1) > 0.5], -1)

    f32 = dict(dtype=torch.float32)
    rgb = np.round(gen.rand(b, v, 3, s, s) * 255) / 255  # exactly representable as uint8 images
    return {"rgb": torch.as_tensor(rgb, **f32), "xyz": torch.as_tensor(xyz, **f32),
            "proprio": torch.as_tensor(poses(config.nhist), **f32),
            "action": torch.as_tensor(poses(config.traj_len), **f32),
            "instruction": ["open the top drawer", "push the red button"][:b],
            "task_id": torch.zeros(b, dtype=torch.long), "variation": torch.zeros(b, dtype=torch.long),
            "keypose_index": torch.zeros(b, dtype=torch.long),
            # as KeyposeDataset yields it: the named object's world point, NaN where none was recorded
            "referent_position": torch.as_tensor(np.where(np.arange(b)[:, None] == 0, poses(1)[:, 0, :3], np.nan),
                                                 **f32)}


def _observation(batch: dict, config) -> PosedObservation:
    views = {cam: CameraView(rgb=np.round(batch["rgb"][0, i].permute(1, 2, 0).numpy() * 255).astype(np.uint8),
                             xyz=batch["xyz"][0, i].permute(1, 2, 0).numpy(),
                             intrinsic=np.eye(3, dtype=np.float32), cam2world=np.eye(4, dtype=np.float32))
             for i, cam in enumerate(config.cameras)}
    return PosedObservation(cameras=views, proprio=batch["proprio"][0].numpy(), instruction=batch["instruction"][0])


def _fast_sampler(policy: Policy) -> None:
    if policy.samplers:
        policy.set_sampler("ddim" if "ddim" in policy.samplers else policy.samplers[0], 2)


def _check_action(action, config) -> None:
    if config.mode == "keypose":
        assert isinstance(action, Keypose)
        positions, quats = action.position[None], action.quat[None]
    else:
        assert isinstance(action, Trajectory) and len(action.positions) == config.traj_len
        positions, quats = action.positions, action.quats
    assert np.all(np.isfinite(positions)) and np.all(np.isfinite(quats))
    np.testing.assert_allclose(np.linalg.norm(quats, axis=-1), 1.0, atol=1e-5)  # wxyz unit quaternions
    # World coordinates: the normalised action space maps back inside (a margin around) the workspace.
    margin = HIGH - LOW
    assert np.all(positions > LOW - margin) and np.all(positions < HIGH + margin)


def test_every_policy_is_registered_with_its_declarations() -> None:
    assert {"3dda", "oracle", "act3d", "2dda", "dp3"} <= set(SHIPPED)
    for name, entry in SHIPPED.items():
        assert issubclass(entry.policy_cls, Policy) and entry.policy_cls.config_cls is entry.config_cls
        assert entry.config_cls.name == name
        if entry.policy_cls.needs_env:
            assert entry.policy_cls.attach_env is not Policy.attach_env, f"{name} needs the env but cannot take it"


@pytest.mark.parametrize(("name", "preset"), CASES, ids=[f"{n}-{p}" for n, p in CASES])
def test_unknown_config_key_is_a_clear_error(name: str, preset: str | None) -> None:
    with pytest.raises(ValueError, match=rf"unknown config key\(s\) for policy '{name}': \['no_such_key'\]"):
        make_config(name, preset, no_such_key=1)


@pytest.mark.parametrize(("name", "preset"), CASES, ids=[f"{n}-{p}" for n, p in CASES])
def test_policy_trains_saves_loads_and_acts(name: str, preset: str | None, tmp_path) -> None:
    entry = POLICIES[name]
    config = make_config(name, preset)
    torch.manual_seed(0)
    policy = entry.policy_cls(config, _stats(config))
    with pytest.raises(TypeError, match="needs a"):
        entry.policy_cls(object(), _stats(config))
    if not entry.policy_cls.trainable:
        with pytest.raises(NotImplementedError, match="not trainable"):
            policy.compute_loss(_batch(config))
        return
    batch = _batch(config)
    trained = [p for p in policy.parameters() if p.requires_grad]
    before = [p.detach().clone() for p in trained]
    optimizer = torch.optim.AdamW(trained, lr=config.lr, weight_decay=config.weight_decay)
    policy.train()
    loss, metrics = policy.compute_loss(batch)
    assert loss.dim() == 0 and torch.isfinite(loss) and all(np.isfinite(float(v)) for v in metrics.values())
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()
    assert any(not torch.equal(a, p) for a, p in zip(before, trained, strict=True)), "one step changed nothing"

    policy.eval()
    _fast_sampler(policy)
    obs = _observation(batch, config)
    torch.manual_seed(3)
    action = policy.act(obs)
    _check_action(action, config)
    torch.manual_seed(3)
    from_batch = policy.predict({k: batch[k][:1] for k in ("rgb", "xyz", "proprio")}
                                | {"instruction": batch["instruction"][:1]})
    assert len(from_batch) == 1
    np.testing.assert_allclose(from_batch[0].to_array(), action.to_array(), atol=1e-4)  # act == predict(batch)

    save_checkpoint(tmp_path / "ckpt", policy, _stats(config))
    loaded = load_policy(tmp_path / "ckpt")
    assert type(loaded) is entry.policy_cls and loaded.config.to_dict() == policy.config.to_dict()
    loaded.eval()
    _fast_sampler(loaded)
    torch.manual_seed(3)
    np.testing.assert_allclose(loaded.act(obs).to_array(), action.to_array(), atol=1e-6)
