"""Act3D: the ghost-point machinery and a small overfit that must localise to 1 cm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from maniskill_dda.baselines.act3d import Act3D, Act3DConfig
from maniskill_dda.baselines.act3d.model import ghost_targets, sample_ball
from test_diffuser_actor import STATS, HashText, marker_scene

from maniskill_dda.policies.base import make_config

OVERFIT_STEPS = 400


def tiny(**overrides) -> Act3D:
    values = dict(cameras=("front", "wrist"), image_size=32, nhist=2, backbone="resnet", backbone_width=8,
                  embedding_dim=24, num_heads=2, num_lang_layers=1, num_ghost_layers=2, ghost_points_train=300,
                  ghost_points_test=3000, fine_context_tokens=32, text_max_length=6, lr=1e-3)
    values.update(overrides)
    torch.manual_seed(0)
    return Act3D(Act3DConfig(**values), STATS, text_encoder=HashText())


def test_ball_samples_stay_inside_and_soft_targets_peak_at_the_nearest_point() -> None:
    torch.manual_seed(0)
    centre = torch.tensor([[0.1, -0.2, 0.3]], dtype=torch.float64)
    pts = sample_ball(centre, torch.tensor([0.05, 0.02, 0.01], dtype=torch.float64), 5000)
    scaled = (pts - centre[:, None]) / torch.tensor([0.05, 0.02, 0.01], dtype=torch.float64)
    assert float(scaled.norm(dim=-1).max()) <= 1.0 + 1e-9
    assert float(scaled.norm(dim=-1).median()) > 0.7  # uniform in volume, not bunched at the centre
    soft = ghost_targets(pts, centre, temperature=0.01)
    assert torch.allclose(soft.sum(-1), torch.ones(1, dtype=torch.float64))
    assert int(soft.argmax()) == int((pts[0] - centre[0]).norm(dim=-1).argmin())


def test_overfit_a_few_samples_to_within_1cm() -> None:
    """Eight scenes, each with its target marked by a red block lifted to it: the best ghost point lands within 1 cm."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = tiny(cameras=("front",), embedding_dim=48, num_heads=2)
        batch, target = marker_scene()
        opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=3e-3, weight_decay=0.0)
        sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=3e-3, total_steps=OVERFIT_STEPS, pct_start=0.1)
        model.train()
        torch.manual_seed(1)
        for _ in range(OVERFIT_STEPS):
            loss, _ = model.compute_loss(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
        model.eval()
        torch.manual_seed(0)
        errors = np.array([np.linalg.norm(a.position - t) for a, t in zip(model.predict(batch), target.numpy(),
                                                                            strict=True)])
        assert errors.max() < 0.01, np.round(100 * errors, 2)
    finally:
        torch.set_num_threads(threads)


def test_config_errors() -> None:
    with pytest.raises(ValueError, match="mode must be 'keypose'"):
        make_config("act3d", "cpu", mode="trajectory", traj_len=4)
    with pytest.raises(ValueError, match="ghost_radii must be positive and decreasing"):
        make_config("act3d", "cpu", ghost_radii=[0.02, 0.08])
    with pytest.raises(ValueError, match="divisible by 6"):
        make_config("act3d", "cpu", embedding_dim=64, num_heads=4)
