"""2D Diffuser Actor: no 3D in the scene (xyz is never read; the grid layout of a view's features is pooled away)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from maniskill_dda.baselines.diffuser_actor_2d import DiffuserActor2D, DiffuserActor2DConfig
from test_diffuser_actor import STATS, HashText, make_batch, randomise_adaln

from maniskill_dda.policies.base import make_config


def build_2d(**overrides) -> DiffuserActor2D:
    values = dict(cameras=("front", "wrist"), image_size=32, nhist=2, backbone="resnet", backbone_width=8,
                  embedding_dim=24, num_heads=2, num_lang_layers=1, num_proprio_layers=1, num_cross_layers=1,
                  num_self_layers=1, num_branch_layers=1, diffusion_steps=10, sampler="ddim", ddim_steps=3,
                  text_max_length=6)
    values.update(overrides)
    torch.manual_seed(0)
    model = DiffuserActor2D(DiffuserActor2DConfig(**values), STATS, text_encoder=HashText()).double().eval()
    randomise_adaln(model)
    return model


def _predict(model, batch, seed: int = 5) -> np.ndarray:
    torch.manual_seed(seed)
    items = model.predict({k: batch[k].double() for k in ("rgb", "xyz", "proprio")}
                          | {"instruction": batch["instruction"]})
    return np.stack([a.to_array() for a in items])


def test_output_does_not_depend_on_xyz() -> None:
    model = build_2d()
    batch = make_batch()
    other = dict(batch, xyz=torch.randn_like(batch["xyz"]) * 3.0)
    np.testing.assert_array_equal(_predict(model, batch), _predict(model, other))
    # ... while the images do matter (the test can fail).
    recoloured = dict(batch, rgb=torch.rand_like(batch["rgb"]))
    assert np.abs(_predict(model, batch) - _predict(model, recoloured)).max() > 1e-6


def test_a_permutation_of_a_views_feature_grid_changes_nothing() -> None:
    """Each view is one average-pooled token: where in the image a feature sits does not matter."""
    model = build_2d()
    gen = torch.Generator().manual_seed(3)
    features = torch.randn(4, model.config.embedding_dim, 4, 4, generator=gen, dtype=torch.float64)
    perm = torch.randperm(16, generator=gen)
    permuted = features.flatten(2)[..., perm].reshape(features.shape)
    batch = make_batch()
    outputs = []
    for feats in (features, permuted):
        model.backbone.forward = lambda rgb, f=feats: f  # noqa: B023  (each run binds its own map)
        outputs.append(_predict(model, batch))
    np.testing.assert_allclose(outputs[0], outputs[1], atol=1e-10)
    # Swapping the two cameras does matter: views keep their identity through the learned embedding.
    swapped = features.reshape(2, 2, *features.shape[1:]).flip(1).reshape(features.shape)
    model.backbone.forward = lambda rgb: swapped
    assert np.abs(_predict(model, batch) - outputs[0]).max() > 1e-6


def test_3d_fields_are_fixed() -> None:
    for key, value in (("attention", "relative"), ("workspace_mask", True), ("fps_ratio", 0.2),
                       ("target_loss_weight", 1.0)):
        with pytest.raises(ValueError, match=f"config.{key} must be .* for 2D Diffuser Actor"):
            make_config("2dda", "cpu", **{key: value})
    assert make_config("2dda", "paper").embedding_dim == make_config("3dda", "paper").embedding_dim
