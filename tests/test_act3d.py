"""Act3D: the ghost-point machinery and a small overfit that must localise to 1 cm."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from maniskill_dda.baselines.act3d import Act3D, Act3DConfig
from maniskill_dda.baselines.act3d.model import ghost_targets, sample_ball
from test_diffuser_actor import STATS, HashText, fit, marker_scene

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


#: ghost-point draws per scene at evaluation; rounds (and their steps) of extra training while not yet localised
GHOST_DRAWS, EXTRA_ROUNDS, EXTRA_STEPS = 5, 2, 200


def _errors(model: Act3D, batch: dict, target: torch.Tensor) -> np.ndarray:
    """Position error (m) per (ghost draw, scene): each draw samples fresh ghost points at every level."""
    model.eval()
    out = []
    for draw in range(GHOST_DRAWS):
        torch.manual_seed(draw)
        with torch.no_grad():
            out.append([np.linalg.norm(a.position - t) for a, t in zip(model.predict(batch), target.numpy(),
                                                                         strict=True)])
    return np.array(out)


def _localised(errors: np.ndarray) -> bool:
    """Every scene within 1 cm in most draws, the typical draw within 0.5 cm, and few far picks overall."""
    return bool(np.median(errors, axis=0).max() < 0.01 and np.median(errors) < 0.005
                and (errors > 0.01).sum() <= 0.1 * errors.size)


def test_overfit_a_few_samples_to_within_1cm(cpu_kernel: str) -> None:
    """Eight scenes, each with its target marked by a red block lifted to it: the best ghost point lands within 1 cm.

    Asserted over 5 ghost draws per scene (`_localised`): every scene's median error < 1 cm,
    the pooled median < 0.5 cm, and at most 10% of the 40 (draw, scene) pairs beyond 1 cm.
    Not asserted: the max over draws. The coarse level samples 1000 points in a 0.38 m^3 box
    (about 7 cm apart), and now and then its best one lies in another region, 8-17 cm off;
    which pairs do so depends on the kernels' rounding. Measured over 5 initialisations on each
    of the AVX2 and AVX-512 kernels after the 400 steps: pooled median 0.15-0.21 cm, far picks
    0-3 of 40, and one initialisation (on both kernels) with one scene at 1.6 cm, which 200 more
    steps bring to 0.13 cm. So training goes on, for at most `EXTRA_ROUNDS` rounds, while the
    property does not yet hold; a model that cannot localise fails after them.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        model = tiny(cameras=("front",), embedding_dim=48, num_heads=2)
        batch, target = marker_scene()
        torch.manual_seed(1)
        fit(model, batch, OVERFIT_STEPS, lr=3e-3, warmup=0.1)
        errors = _errors(model, batch, target)
        for _ in range(EXTRA_ROUNDS):
            if _localised(errors):
                break
            fit(model, batch, EXTRA_STEPS, lr=1e-3, warmup=0.05)
            errors = _errors(model, batch, target)
        assert _localised(errors), np.round(100 * errors, 2)
    finally:
        torch.set_num_threads(threads)


def test_config_errors() -> None:
    with pytest.raises(ValueError, match="mode must be 'keypose'"):
        make_config("act3d", "cpu", mode="trajectory", traj_len=4)
    with pytest.raises(ValueError, match="ghost_radii must be positive and decreasing"):
        make_config("act3d", "cpu", ghost_radii=[0.02, 0.08])
    with pytest.raises(ValueError, match="divisible by 6"):
        make_config("act3d", "cpu", embedding_dim=64, num_heads=4)
