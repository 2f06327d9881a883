"""DP3: the cropped point cloud, the U-Net at any horizon, language conditioning, and an overfit."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from maniskill_dda.baselines.dp3 import DP3, DP3Config
from maniskill_dda.baselines.dp3.model import crop_and_sample_points
from test_diffuser_actor import STATS, HashText, make_batch

from maniskill_dda.nn.backbone import WorkspaceNormalizer
from maniskill_dda.nn.unet1d import ConditionalUnet1D


def tiny(**overrides) -> DP3:
    values = dict(cameras=("front", "wrist"), image_size=32, nhist=2, num_points=64, point_stride=1,
                  encoder_dim=32, state_dim=16, num_lang_layers=1, num_heads=2, down_dims=(64, 128),
                  diffusion_steps=20, ddim_steps=5, text_max_length=6)
    values.update(overrides)
    torch.manual_seed(0)
    return DP3(DP3Config(**values), STATS, text_encoder=HashText())


def test_points_outside_the_workspace_never_reach_the_cloud() -> None:
    norm = WorkspaceNormalizer(STATS.workspace_min, STATS.workspace_max)
    batch = make_batch(b=2, size=16)
    xyz = batch["xyz"].clone()
    xyz[:, :, :, :8] = torch.tensor([0.0, -1.5, 1.4])[:, None, None]  # half of every view without depth
    torch.manual_seed(0)
    cloud = crop_and_sample_points(xyz, norm, 100)
    assert cloud.shape == (2, 100, 3) and float(cloud.abs().max()) <= 1.0
    moved = xyz.clone()
    moved[:, :, :, :8] = torch.tensor([2.0, 2.0, -1.0])[:, None, None]  # elsewhere outside: same cloud
    torch.testing.assert_close(crop_and_sample_points(moved, norm, 100), cloud)
    # More points asked than are valid: valid points are repeated, never an invalid one taken.
    few = batch["xyz"].clone()
    few[:, :, :, 2:] = torch.tensor([0.0, -1.5, 1.4])[:, None, None]
    assert float(crop_and_sample_points(few, norm, 200).abs().max()) <= 1.0



def test_memoised_point_clouds_equal_fresh_ones_and_follow_the_scene() -> None:
    model = tiny()
    xyz = make_batch(b=3, size=32)["xyz"].double().float()
    fresh = crop_and_sample_points(xyz, model.normalizer, 64, 1)
    torch.testing.assert_close(model._point_clouds(xyz), fresh)
    torch.testing.assert_close(model._point_clouds(xyz), fresh)  # served from the cache
    moved = xyz.clone()
    moved[1] += 0.05
    again = model._point_clouds(moved)
    torch.testing.assert_close(again[[0, 2]], fresh[[0, 2]])
    torch.testing.assert_close(again[1], crop_and_sample_points(moved[1:2], model.normalizer, 64, 1)[0])
    assert float((again[1] - fresh[1]).abs().max()) > 1e-3

@pytest.mark.parametrize("horizon", [1, 5, 16])
def test_unet_keeps_the_horizon_and_uses_its_conditioning(horizon: int) -> None:
    torch.manual_seed(0)
    net = ConditionalUnet1D(9, 12, out_dim=10, down_dims=(64, 72, 80)).double()
    x, t = torch.randn(2, horizon, 9, dtype=torch.float64), torch.tensor([1, 7])
    cond = torch.randn(2, 12, dtype=torch.float64)
    y = net(x, t, cond)
    assert y.shape == (2, horizon, 10)
    assert float((net(x, t, cond + 1.0) - y).abs().max()) > 1e-6
    assert float((net(x, torch.tensor([2, 8]), cond) - y).abs().max()) > 1e-6


def test_overfit_two_keyposes_and_follow_the_instruction(cpu_kernel: str) -> None:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = tiny()
        batch = make_batch(b=2, seed=4)
        batch["xyz"][1] = batch["xyz"][0]  # the same scene and state: only the instruction tells them apart
        batch["proprio"][1] = batch["proprio"][0]
        opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)
        model.train()
        torch.manual_seed(1)
        for _ in range(300):
            loss, _ = model.compute_loss(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
        model.eval()
        torch.manual_seed(0)
        pred = model.predict(batch)
        errors = [np.linalg.norm(a.position - batch["action"][i, 0, :3].numpy()) for i, a in enumerate(pred)]
        gap = np.linalg.norm(batch["action"][0, 0, :3].numpy() - batch["action"][1, 0, :3].numpy())
        assert gap > 0.1 and max(errors) < 0.02, (gap, errors)
    finally:
        torch.set_num_threads(threads)


def test_config_errors() -> None:
    from maniskill_dda.policies.base import make_config

    with pytest.raises(ValueError, match="down_dims must be multiples of 8 and >= 64"):
        make_config("dp3", "cpu", down_dims=[16, 32])
    with pytest.raises(ValueError, match="num_heads"):
        make_config("dp3", "cpu", num_heads=5)


def test_dp3_trains_without_3d_augmentation_unless_asked() -> None:
    from maniskill_dda.policies.base import make_train_config

    for preset in ("cpu", "paper"):
        assert make_train_config("dp3", preset).augment is False
    assert make_train_config("dp3", "cpu", augment=True).augment is True
