"""Property tests of the shared neural-network blocks (CPU, small sizes)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from maniskill_dda import geometry
from maniskill_dda.nn import rotations as R
from maniskill_dda.nn.attention import AttentionStack, CrossAttentionLayer, MultiheadAttention3D, SelfAttentionLayer
from maniskill_dda.nn.fps import farthest_point_sampling, gather_tokens, sample_tokens
from maniskill_dda.nn.rotary import RotaryPositionEncoding3D, apply_rotary
from maniskill_dda.nn.schedules import DiffusionConfig, PoseDiffusion

DIM, HEADS = 48, 4  # head dim 12: 3 axis blocks of 4 channels


def _randomise_adaln(module: torch.nn.Module, gen: torch.Generator) -> None:
    """AdaLN starts at zero (identity); give it weights so that the conditioning path is exercised."""
    for name, p in module.named_parameters():
        if "ada_" in name:
            with torch.no_grad():
                p.copy_(0.1 * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def _tokens(gen: torch.Generator, b: int, n: int) -> tuple[torch.Tensor, torch.Tensor]:
    x = torch.randn(b, n, DIM, generator=gen, dtype=torch.float64)
    pos = torch.rand(b, n, 3, generator=gen, dtype=torch.float64) * 2 - 1
    return x, pos


@pytest.mark.parametrize("attention", ["relative", "absolute"])
def test_attention_translation(attention: str) -> None:
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    self_layer = SelfAttentionLayer(DIM, HEADS, attention=attention, adaln=True).double().eval()
    cross_layer = CrossAttentionLayer(DIM, HEADS, attention=attention, adaln=True).double().eval()
    stack = AttentionStack(2, DIM, HEADS, kind="self", attention=attention, adaln=True).double().eval()
    for m in (self_layer, cross_layer, stack):
        _randomise_adaln(m, gen)
    x, pos = _tokens(gen, 2, 7)
    ctx, ctx_pos = _tokens(gen, 2, 11)
    cond = torch.randn(2, DIM, generator=gen, dtype=torch.float64)
    mask = torch.zeros(2, 11, dtype=torch.bool)
    mask[1, -3:] = True
    shift = torch.tensor([0.31, -0.52, 0.17], dtype=torch.float64)

    outs = [
        lambda dp: self_layer(x, pos + dp, cond=cond),
        lambda dp: cross_layer(x, ctx, pos + dp, ctx_pos + dp, cond=cond, context_padding_mask=mask),
        lambda dp: stack(x, pos + dp, cond=cond),
    ]
    for f in outs:
        base, shifted = f(torch.zeros(3, dtype=torch.float64)), f(shift)
        assert torch.isfinite(base).all()
        if attention == "relative":
            torch.testing.assert_close(shifted, base, atol=1e-5, rtol=0)
        else:
            assert (shifted - base).abs().max() > 1e-3

    # Positions do matter for the relative variant: moving one key (not all) changes the output.
    if attention == "relative":
        moved = ctx_pos.clone()
        moved[:, 0] += 0.2
        diff = cross_layer(x, ctx, pos, moved, cond=cond) - cross_layer(x, ctx, pos, ctx_pos, cond=cond)
        assert diff.abs().max() > 1e-3


def test_attention_padding_mask_ignores_padded_keys() -> None:
    gen = torch.Generator().manual_seed(1)
    torch.manual_seed(1)
    layer = CrossAttentionLayer(DIM, HEADS).double().eval()
    x, pos = _tokens(gen, 1, 5)
    ctx, ctx_pos = _tokens(gen, 1, 8)
    mask = torch.zeros(1, 8, dtype=torch.bool)
    mask[:, 5:] = True
    full = layer(x, ctx, pos, ctx_pos, context_padding_mask=mask)
    cut = layer(x, ctx[:, :5], pos, ctx_pos[:, :5])
    torch.testing.assert_close(full, cut, atol=1e-10, rtol=0)


def test_attention_rejects_bad_sizes() -> None:
    with pytest.raises(ValueError):
        SelfAttentionLayer(48, 5)  # heads do not divide C
    with pytest.raises(ValueError):
        SelfAttentionLayer(120, 8)  # head dim 15: no even x/y/z blocks
    SelfAttentionLayer(120, 8, attention="absolute", absolute_kind="learned")  # fine without rotary
    with pytest.raises(ValueError):
        RotaryPositionEncoding3D(9)


def test_rotary_dot_product_matches_relative_formula() -> None:
    gen = torch.Generator().manual_seed(2)
    dim, scale = 12, 3.0
    d = dim // 3
    rope = RotaryPositionEncoding3D(dim, position_scale=scale)
    q = torch.randn(dim, generator=gen, dtype=torch.float64)
    k = torch.randn(dim, generator=gen, dtype=torch.float64)
    p_q = torch.tensor([0.2, -0.7, 0.4], dtype=torch.float64)
    p_k = torch.tensor([-0.5, 0.1, 0.9], dtype=torch.float64)

    def encoded_dot(pq: torch.Tensor, pk: torch.Tensor) -> torch.Tensor:
        cq, sq = rope(pq)
        ck, sk = rope(pk)
        return apply_rotary(q, cq, sq) @ apply_rotary(k, ck, sk)

    # Explicit construction: block-diagonal M(p_k - p_q) of 2x2 rotations, pair i of axis a
    # turned by scale * (p_k - p_q)[a] * 10000 ** (-2 i / d).
    delta = p_k - p_q
    m = torch.zeros(dim, dim, dtype=torch.float64)
    for axis in range(3):
        for i in range(d // 2):
            theta = scale * delta[axis] * 10000.0 ** (-2.0 * i / d)
            c, s = torch.cos(theta), torch.sin(theta)
            j = axis * d + 2 * i
            m[j : j + 2, j : j + 2] = torch.stack([torch.stack([c, -s]), torch.stack([s, c])])
    expected = q @ m @ k
    torch.testing.assert_close(encoded_dot(p_q, p_k), expected, atol=1e-12, rtol=0)
    shift = torch.tensor([1.3, -2.1, 0.6], dtype=torch.float64)
    torch.testing.assert_close(encoded_dot(p_q + shift, p_k + shift), expected, atol=1e-12, rtol=0)
    assert (encoded_dot(p_q, p_q) - q @ k).abs() < 1e-12  # zero offset: plain dot product
    assert (encoded_dot(p_q, p_k) - q @ k).abs() > 1e-3


def _random_quats(n: int, seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    special = np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [0.5, 0.5, 0.5, 0.5]], dtype=float)
    return geometry.quat_normalize(np.concatenate([q, special]))


def test_rotations_match_numpy_and_round_trip() -> None:
    q_np = _random_quats(64, 3)
    q = torch.from_numpy(q_np)
    m = R.quat_to_matrix(q)
    np.testing.assert_allclose(m.numpy(), geometry.quat_to_matrix(q_np), atol=1e-12)
    torch.testing.assert_close(m @ m.transpose(-1, -2), torch.eye(3, dtype=m.dtype).expand_as(m), atol=1e-12, rtol=0)

    q_back = R.matrix_to_quat(m)
    # q and -q are the same rotation; for w = 0 the sign convention cannot fix it.
    assert np.allclose(np.abs(np.sum(q_back.numpy() * q_np, -1)), 1.0, atol=1e-12)
    generic = np.abs(q_np[:, 0]) > 1e-6
    np.testing.assert_allclose(q_back.numpy()[generic], q_np[generic], atol=1e-12)
    np.testing.assert_allclose(q_back.numpy()[generic], geometry.matrix_to_quat(m.numpy())[generic], atol=1e-12)

    d6 = R.matrix_to_6d(m)
    np.testing.assert_allclose(d6.numpy(), geometry.matrix_to_6d(m.numpy()), atol=1e-12)
    torch.testing.assert_close(R.sixd_to_matrix(d6), m, atol=1e-12, rtol=0)
    torch.testing.assert_close(R.quat_to_matrix(R.sixd_to_quat(R.quat_to_6d(q))), m, atol=1e-12, rtol=0)

    # Gram-Schmidt decoding of arbitrary (non-orthonormal) 6D vectors agrees with numpy.
    raw = np.random.default_rng(4).normal(size=(32, 6))
    decoded = R.sixd_to_matrix(torch.from_numpy(raw)).numpy()
    np.testing.assert_allclose(decoded, geometry.sixd_to_matrix(raw), atol=1e-12)
    assert np.allclose(np.linalg.det(geometry.sixd_to_matrix(raw)), 1.0)

    # Batch shapes and float32 pass through.
    q32 = q.float()[:69].reshape(23, 3, 4)
    assert R.quat_to_6d(q32).shape == (23, 3, 6) and R.quat_to_6d(q32).dtype == torch.float32


def test_ddpm_noising_matches_closed_form() -> None:
    diff = PoseDiffusion(DiffusionConfig(num_train_timesteps=100))
    sl = diff.position.betas.double()
    assert abs(float(sl[0]) - 1e-4) < 1e-7 and abs(float(sl[-1]) - 0.02) < 1e-7  # float32 betas
    assert not torch.allclose(diff.position.betas, diff.rotation.betas)
    gen = torch.Generator().manual_seed(5)
    x0 = torch.rand(8, 3, generator=gen) * 2 - 1
    eps = torch.randn(8, 3, generator=gen)
    t = torch.tensor([0, 1, 10, 33, 50, 75, 98, 99])
    for sched in (diff.position, diff.rotation):
        abar = torch.cumprod(1.0 - sched.betas.double(), 0)[t][:, None]
        expected = abar.sqrt() * x0.double() + (1 - abar).sqrt() * eps.double()
        torch.testing.assert_close(sched.add_noise(x0, eps, t).double(), expected, atol=1e-5, rtol=0)

    noisy_pos, noisy_rot, e_pos, e_rot = diff.add_noise(x0, torch.zeros(8, 6), t, generator=gen)
    abar = torch.cumprod(1.0 - diff.rotation.betas.double(), 0)[t][:, None]
    torch.testing.assert_close(noisy_rot.double(), (1 - abar).sqrt() * e_rot.double(), atol=1e-5, rtol=0)


@pytest.mark.parametrize(
    ("sampler", "steps", "expected_calls"), [("ddim", 5, 5), ("ddim", None, 100), ("ddpm", None, 100)]
)
def test_sampler_model_calls(sampler: str, steps: int | None, expected_calls: int) -> None:
    diff = PoseDiffusion(DiffusionConfig(num_train_timesteps=100, sampler=sampler, num_inference_steps=steps))
    seen: list[int] = []

    def denoiser(pos: torch.Tensor, rot: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, ...]:
        assert t.shape == (2,) and t.dtype == torch.long
        seen.append(int(t[0]))
        return torch.zeros_like(pos), torch.zeros_like(rot), torch.ones(2, 1)

    out = diff.sample(denoiser, (2, 3), (2, 6), generator=torch.Generator().manual_seed(6))
    assert len(seen) == expected_calls == out.num_model_calls
    assert seen == sorted(seen, reverse=True) and len(set(seen)) == len(seen) and seen[0] == 99
    assert out.position.shape == (2, 3) and out.rotation.shape == (2, 6)
    assert torch.isfinite(out.position).all() and out.last_output[2].shape == (2, 1)


def test_ddim_is_deterministic_and_clips() -> None:
    diff = PoseDiffusion(DiffusionConfig(sampler="ddim", num_inference_steps=4))

    def denoiser(pos: torch.Tensor, rot: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return -pos, -rot  # a pull-to-far-away prediction; clipping keeps x0 in [-1, 1]

    a = diff.sample(denoiser, (4, 3), (4, 6), generator=torch.Generator().manual_seed(7))
    b = diff.sample(denoiser, (4, 3), (4, 6), generator=torch.Generator().manual_seed(7))
    torch.testing.assert_close(a.position, b.position, atol=0, rtol=0)
    assert a.position.abs().max() <= 1.0 + 1e-5 and a.rotation.abs().max() <= 1.0 + 1e-5


def test_fps_properties() -> None:
    tiny = torch.tensor([[[0.0, 0.0], [1.0, 0.0], [5.0, 0.0], [2.0, 0.0]]])
    idx = farthest_point_sampling(tiny, 3)
    assert idx.tolist() == [[0, 2, 3]]  # farthest from x=0 is x=5; then x=2 (distance 2 to {0, 5}) beats x=1

    gen = torch.Generator().manual_seed(8)
    pts = torch.randn(3, 50, 16, generator=gen)
    pts[1, 10:20] = pts[1, 5]  # duplicates must never produce a repeated index
    idx = farthest_point_sampling(pts, 50)
    assert (idx[:, 0] == 0).all()
    for row in idx:
        assert len(set(row.tolist())) == 50
    # Each pick is the point farthest from those already picked.
    sub = farthest_point_sampling(pts, 6)
    for b in range(3):
        chosen = pts[b, sub[b, :5]]
        dmin = torch.cdist(pts[b], chosen).min(-1).values
        assert float(dmin[sub[b, 5]]) == pytest.approx(float(dmin.max()), abs=1e-5)

    feats = torch.randn(2, 30, 8, generator=gen)
    xyz = torch.rand(2, 30, 3, generator=gen)
    f_s, p_s, i_s = sample_tokens(feats, xyz, 10, space="xyz")
    torch.testing.assert_close(i_s, farthest_point_sampling(xyz, 10))
    torch.testing.assert_close(f_s, gather_tokens(feats, i_s))
    torch.testing.assert_close(p_s[1], xyz[1, i_s[1]])
    _, _, i_f = sample_tokens(feats, xyz, 10)
    torch.testing.assert_close(i_f, farthest_point_sampling(feats, 10))


# ---------------------------------------------------------------- text encoder (real MiniLM)


@pytest.fixture(scope="module")
def text_cache(tmp_path_factory: pytest.TempPathFactory):
    from maniskill_dda.nn import text

    text.clear_memory_cache()
    yield tmp_path_factory.mktemp("text_cache")
    text.clear_memory_cache()


def _count_forward(monkeypatch: pytest.MonkeyPatch, encoder) -> list[int]:
    _, model = encoder.model()
    calls: list[int] = []
    original = model.forward

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "forward", counting)
    return calls


def test_text_encoder_embeddings_and_caches(text_cache, monkeypatch: pytest.MonkeyPatch) -> None:
    from maniskill_dda.nn.text import TEXT_FEATURE_DIM, TextEncoder, clear_memory_cache

    enc = TextEncoder(cache_dir=text_cache, max_length=16)
    calls = _count_forward(monkeypatch, enc)
    a = enc.encode("open the top drawer")
    assert len(calls) == 1
    assert a.features.shape == (16, TEXT_FEATURE_DIM) and a.mask.dtype == torch.bool
    n = int(a.mask.sum())
    assert 2 < n < 16 and a.mask[:n].all() and (a.features[n:] == 0).all()
    assert (a.padding_mask == ~a.mask).all()

    a2 = enc.encode("open the top drawer")
    assert len(calls) == 1  # memory hit: no model call
    assert torch.equal(a.features, a2.features) and torch.equal(a.mask, a2.mask)

    b = enc.encode("close the jar")
    assert len(calls) == 2
    assert not torch.allclose(a.features[:2], b.features[:2])  # CLS features already differ

    # Same process, another instance: still not encoded again.
    other = TextEncoder(max_length=16)
    assert torch.equal(other.encode("open the top drawer").features, a.features) and len(calls) == 2

    # Batch with a mix of cached and new strings: one model call for the new ones only.
    batch = enc.encode_batch(["close the jar", "turn the tap", "open the top drawer", "turn the tap"])
    assert len(calls) == 3 and batch.features.shape == (4, 16, TEXT_FEATURE_DIM)
    assert torch.equal(batch.features[0], b.features) and torch.equal(batch.features[1], batch.features[3])

    # Disk cache: a fresh process state (memory cleared) and a new instance need no model call.
    files = sorted(p.name for p in text_cache.iterdir())
    assert len(files) == 3 and all(f.endswith(".safetensors") for f in files)  # no leftover temp files
    clear_memory_cache()
    fresh = TextEncoder(cache_dir=text_cache, max_length=16)
    again = fresh.encode("open the top drawer")
    assert len(calls) == 3 and fresh.num_model_calls == 0
    assert torch.equal(again.features, a.features) and torch.equal(again.mask, a.mask)


@pytest.mark.parametrize(("sampler", "steps"), [("ddim", 10), ("ddim", 100), ("ddim", 7), ("ddpm", None)])
def test_sampler_with_oracle_noise_recovers_x0(sampler: str, steps: int | None) -> None:
    """A DDIM / DDPM sample from a model that returns the true noise recovers x_0.

    The oracle returns eps = (x_t - sqrt(abar_t) x_0) / sqrt(1 - abar_t), the only noise
    consistent with x_0 at the current x_t, so every step's predicted x_0 is x_0 itself.
    DDIM (eta = 0): x_prev = sqrt(abar_prev) x_0 + sqrt(1 - abar_prev) eps, and the last
    step's abar_prev is 1 (``set_alpha_to_one``; with "trailing" spacing the last step goes
    to t = -1), so the output is x_0. DDPM: diffusers adds variance noise at every t > 0
    (the oracle absorbs it, since it recomputes eps from the noisy x_t), and at t = 0 the
    posterior-mean coefficients are exactly (1, 0) on (x_0, x_t) with no noise, so again
    the output is x_0. ``clip_sample`` only clamps the predicted x_0 to [-1, 1], which is a
    no-op here because x_0 lies inside it.
    """
    diff = PoseDiffusion(DiffusionConfig(num_train_timesteps=100, sampler=sampler, num_inference_steps=steps))
    gen = torch.Generator().manual_seed(11)
    x0_pos = torch.rand(6, 3, generator=gen) * 1.9 - 0.95
    x0_rot = torch.rand(6, 6, generator=gen) * 1.9 - 0.95
    abar_pos, abar_rot = diff.position.alphas_cumprod, diff.rotation.alphas_cumprod
    seen: list[int] = []

    def oracle(pos: torch.Tensor, rot: torch.Tensor, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        seen.append(int(t[0]))
        a_p, a_r = abar_pos[t][:, None], abar_rot[t][:, None]
        return (pos - a_p.sqrt() * x0_pos) / (1 - a_p).sqrt(), (rot - a_r.sqrt() * x0_rot) / (1 - a_r).sqrt()

    sample_gen = torch.Generator().manual_seed(12)
    x_t_pos = torch.randn(6, 3, generator=sample_gen)  # what sample() draws first from the same seed
    out = diff.sample(oracle, (6, 3), (6, 6), generator=torch.Generator().manual_seed(12))
    assert len(seen) == (steps or 100) and seen[0] == 99
    assert (x_t_pos - x0_pos).abs().max() > 0.5  # started far from x_0
    torch.testing.assert_close(out.position, x0_pos, atol=1e-5, rtol=0)
    torch.testing.assert_close(out.rotation, x0_rot, atol=1e-5, rtol=0)
    if sampler == "ddim":  # deterministic: the initial noise does not matter either
        again = diff.sample(oracle, (6, 3), (6, 6), generator=torch.Generator().manual_seed(99))
        torch.testing.assert_close(again.position, x0_pos, atol=1e-5, rtol=0)


# ---------------------------------------------------------------- position-aware values, masked FPS, masked lifting


def test_position_values_are_translation_invariant_and_report_where_heads_look() -> None:
    gen = torch.Generator().manual_seed(3)
    torch.manual_seed(3)
    layer = CrossAttentionLayer(DIM, HEADS, attention="relative", adaln=True, position_values=True).double().eval()
    _randomise_adaln(layer, gen)
    with torch.no_grad():
        layer.attn.position_proj.weight.copy_(torch.randn(layer.attn.position_proj.weight.shape, generator=gen))
    x, pos = _tokens(gen, 2, 5)
    ctx, ctx_pos = _tokens(gen, 2, 9)
    cond = torch.randn(2, DIM, generator=gen, dtype=torch.float64)
    shift = torch.tensor([0.4, -0.2, 0.3], dtype=torch.float64)
    base = layer(x, ctx, pos, ctx_pos, cond=cond)
    torch.testing.assert_close(layer(x, ctx, pos + shift, ctx_pos + shift, cond=cond), base, atol=1e-6, rtol=0)
    # Without the term, moving every key far away along one axis changes nothing once attention is uniform;
    # with it the output reads the displacement: a single key (weight 1) at p_k gives W (p_k - p_q).
    attn = layer.attn
    q = torch.zeros(1, 1, DIM, dtype=torch.float64)
    key = torch.randn(1, 1, DIM, generator=gen, dtype=torch.float64)
    p_q = torch.tensor([[[0.1, 0.2, -0.3]]], dtype=torch.float64)
    p_k = torch.tensor([[[0.5, -0.1, 0.2]]], dtype=torch.float64)
    plain = attn.out_proj(attn.v_proj(key))
    expected = plain + attn.position_proj((p_k - p_q).repeat(1, 1, HEADS))
    torch.testing.assert_close(attn(q, key, query_pos=p_q, key_pos=p_k), expected, atol=1e-9, rtol=0)


def test_fps_keeps_invalid_points_out() -> None:
    gen = torch.Generator().manual_seed(4)
    pts = torch.randn(2, 40, 3, generator=gen)
    valid = torch.rand(2, 40, generator=gen) > 0.4
    valid[0, 0] = False  # the default start must move to the first valid point
    pts[~valid] *= 50  # invalid points are the farthest of all: unmasked FPS would take them first
    n_valid = int(valid.sum(-1).min())
    idx = farthest_point_sampling(pts, n_valid, valid=valid)
    for b in range(2):
        assert valid[b, idx[b]].all()
        assert int(idx[b, 0]) == int(valid[b].nonzero()[0])
    # Asking for more than the valid points takes every valid one first, then invalid ones, all distinct.
    idx_all = farthest_point_sampling(pts, 40, valid=valid)
    for b in range(2):
        k = int(valid[b].sum())
        assert valid[b, idx_all[b, :k]].all() and not valid[b, idx_all[b, k:]].any()
        assert len(set(idx_all[b].tolist())) == 40



@pytest.mark.parametrize("k", [5, 30, 60, 100])
def test_fps_over_valid_points_equals_the_dense_loop(k: int) -> None:
    from maniskill_dda.nn.fps import _fps_dense

    gen = torch.Generator().manual_seed(11)
    pts = torch.randn(3, 100, 3, generator=gen).round(decimals=1)  # rounding makes distance ties
    valid = torch.rand(3, 100, generator=gen) > 0.6
    valid[2] = False
    valid[2, [7, 50, 93]] = True  # one item with far fewer valid points than the others
    torch.testing.assert_close(farthest_point_sampling(pts, k, valid=valid), _fps_dense(pts, k, 0, valid))

def test_masked_lifting_drops_pixels_without_depth() -> None:
    from maniskill_dda.nn.backbone import WorkspaceNormalizer, lift_features
    from maniskill_dda.nn.lifting import lift_valid_features

    norm = WorkspaceNormalizer([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])
    gen = torch.Generator().manual_seed(5)
    xyz = torch.rand(2, 3, 16, 16, generator=gen) * 0.6 - 0.3 + torch.tensor([0.0, 0.0, 0.5])[:, None, None]
    feats = torch.randn(2, 4, 4, 4, generator=gen)
    # Fully valid maps: identical to plain bilinear lifting.
    tokens, pos, valid = lift_valid_features(feats, xyz, 1, norm)
    tokens_ref, pos_ref = lift_features(feats, xyz, 1, norm)
    torch.testing.assert_close(pos, pos_ref)
    torch.testing.assert_close(tokens, tokens_ref)
    assert valid.all()
    # Missing depth unprojects to the camera origin (outside the workspace): it must not pull a token
    # towards the camera, and a patch with no valid pixel is invalid.
    holed = xyz.clone()
    camera = torch.tensor([0.0, -1.5, 1.4])[:, None]
    holed[0, :, 5, 5] = camera[:, 0]  # one of the central pixels of token (1, 1)
    holed[0, :, 8:12, 8:12] = camera[..., None]  # the whole patch of token (2, 2)
    _, pos_h, valid_h = lift_valid_features(feats, holed, 1, norm)
    world = norm.denormalize(pos_h[0]).reshape(4, 4, 3)
    centre = xyz[0, :, 5:7, 5:7].reshape(3, 4)
    kept = torch.ones(4, dtype=torch.bool)
    kept[0] = False  # pixel (5, 5) is the first of the 2x2 centre
    torch.testing.assert_close(world[1, 1], centre[:, kept].mean(-1), atol=1e-5, rtol=0)
    assert not bool(valid_h[0].reshape(4, 4)[2, 2]) and int(valid_h[0].sum()) == 15 and valid_h[1].all()
    _, pos_plain = lift_features(feats, holed, 1, norm)
    plain_world = norm.denormalize(pos_plain[0]).reshape(4, 4, 3)
    assert float((plain_world[1, 1] - centre.mean(-1)).norm()) > 0.3  # what the mask fixes


def test_float_key_mask_is_an_additive_bias() -> None:
    gen = torch.Generator().manual_seed(9)
    attn = MultiheadAttention3D(DIM, HEADS, rotary=True).double().eval()
    q, _ = _tokens(gen, 1, 2)
    k, k_pos = _tokens(gen, 1, 6)
    q_pos = torch.zeros(1, 2, 3, dtype=torch.float64)
    bias = torch.tensor([[0.0, 50.0, 0.0, 0.0, 0.0, float("-inf")]], dtype=torch.float64)
    out = attn(q, k, query_pos=q_pos, key_pos=k_pos, key_padding_mask=bias)
    # A +50 logit puts (nearly) all weight on key 1: the output is that key's value alone.
    only = attn(q, k[:, 1:2], query_pos=q_pos, key_pos=k_pos[:, 1:2])
    torch.testing.assert_close(out, only, atol=1e-9, rtol=0)
    # -inf is the same as a True padding entry.
    pad = torch.tensor([[False, False, False, False, False, True]])
    zero_bias = torch.where(pad, float("-inf"), 0.0).double()
    torch.testing.assert_close(attn(q, k, query_pos=q_pos, key_pos=k_pos, key_padding_mask=zero_bias),
                               attn(q, k, query_pos=q_pos, key_pos=k_pos, key_padding_mask=pad))


def test_patch_colours_average_the_valid_pixels_of_each_token() -> None:
    from maniskill_dda.nn.backbone import WorkspaceNormalizer
    from maniskill_dda.nn.lifting import lift_valid_features, patch_colours

    norm = WorkspaceNormalizer([-0.5, -0.5, 0.0], [0.5, 0.5, 1.0])
    gen = torch.Generator().manual_seed(11)
    xyz = torch.rand(2, 3, 16, 16, generator=gen) * 0.6 - 0.3 + torch.tensor([0.0, 0.0, 0.5])[:, None, None]
    rgb = torch.full((2, 3, 16, 16), 0.5)
    rgb[0, :, 4:8, 4:8] = torch.tensor([1.0, 0.0, 0.0])[:, None, None]  # token (1, 1) of view 0 is red
    # Pixels without depth in token (2, 2) of view 0 carry another colour, which must not leak in.
    rgb[0, :, 8:10, 8:12] = torch.tensor([0.0, 0.0, 1.0])[:, None, None]
    xyz[0, :, 8:10, 8:12] = torch.tensor([0.0, -1.5, 1.4])[:, None, None]
    # View 1 token (3, 3) has no valid pixel at all.
    xyz[1, :, 12:16, 12:16] = torch.tensor([0.0, -1.5, 1.4])[:, None, None]
    colours = patch_colours(rgb, xyz, (4, 4), 2, norm)  # two views of one sample
    assert colours.shape == (1, 32, 3)
    grid = colours[0].reshape(2, 4, 4, 3)
    torch.testing.assert_close(grid[0, 1, 1], torch.tensor([1.0, -1.0, -1.0]))
    torch.testing.assert_close(grid[0, 2, 2], torch.zeros(3))  # grey (0.5 -> 0), the blue holes left out
    torch.testing.assert_close(grid[1, 3, 3], torch.zeros(3))
    # Token order matches the scene tokens of lift_valid_features.
    feats = torch.arange(2 * 4 * 4, dtype=torch.float32).reshape(2, 1, 4, 4)
    tokens, _, valid = lift_valid_features(feats, xyz, 2, norm)
    assert int(tokens[0, 5, 0]) == 5 and not bool(valid[0, 16 + 15])
    # Recolouring pixels outside the workspace changes nothing.
    rgb2 = rgb.clone()
    rgb2[1, :, 12:16, 12:16] = 1.0
    torch.testing.assert_close(patch_colours(rgb2, xyz, (4, 4), 2, norm), colours)
