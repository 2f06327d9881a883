"""3D Diffuser Actor: translation invariance, loss and gradients, sampling, config validation (tiny, CPU)."""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.evaluation.grounding_probe import table_plane
from maniskill_dda.nn.backbone import ClipResNet50Trunk, ImageBackbone, WorkspaceNormalizer, lift_features
from maniskill_dda.nn.text import TextTokens
from maniskill_dda.observation import CameraView, PosedObservation
from maniskill_dda.policies.base import get_policy_entry, make_config
from maniskill_dda.policies.diffuser_actor import DiffuserActor, DiffuserActorConfig

STATS = DatasetStats(workspace_min=[-0.4, -0.5, 0.0], workspace_max=[0.4, 0.3, 0.6], cameras=["front", "wrist"],
                     image_size=32)
TEXT_DIM, TEXT_LEN = 16, 6


class HashText:
    """Deterministic stand-in for the MiniLM encoder (keeps the tests fast)."""

    feature_dim = TEXT_DIM

    def encode_batch(self, texts: list[str]) -> TextTokens:
        feats, mask = torch.zeros(len(texts), TEXT_LEN, TEXT_DIM), torch.zeros(len(texts), TEXT_LEN, dtype=torch.bool)
        for i, t in enumerate(texts):
            seed = int(hashlib.sha256(t.encode()).hexdigest()[:8], 16)
            n = 2 + seed % (TEXT_LEN - 2)
            feats[i, :n] = torch.randn(n, TEXT_DIM, generator=torch.Generator().manual_seed(seed))
            mask[i, :n] = True
        return TextTokens(feats, mask)


def tiny(**overrides) -> DiffuserActorConfig:
    values = dict(cameras=("front", "wrist"), image_size=32, nhist=2, backbone="resnet", backbone_width=8,
                  embedding_dim=24, num_heads=2,
                  num_lang_layers=1, num_proprio_layers=1, num_cross_layers=1, num_self_layers=1, num_branch_layers=1,
                  fps_ratio=0.25, diffusion_steps=10, text_max_length=TEXT_LEN)
    values.update(overrides)
    return DiffuserActorConfig(**values)


def build(**overrides) -> DiffuserActor:
    torch.manual_seed(0)
    return DiffuserActor(tiny(**overrides), STATS, text_encoder=HashText())


def randomise_adaln(model: torch.nn.Module, scale: float = 0.1) -> None:
    """AdaLN is zero-initialised (identity); give it weights so that the conditioning path matters."""
    gen = torch.Generator().manual_seed(1)
    for name, p in model.named_parameters():
        if ".ada_" in name or ".position_proj." in name:
            with torch.no_grad():
                p.copy_(scale * torch.randn(p.shape, generator=gen, dtype=p.dtype))


def random_quats(gen: torch.Generator, *shape: int) -> torch.Tensor:
    q = torch.randn(*shape, 4, generator=gen)
    return q / q.norm(dim=-1, keepdim=True)


def make_batch(b: int = 2, t: int = 1, nhist: int = 2, size: int = 32, seed: int = 0) -> dict:
    gen = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(STATS.workspace_min), torch.tensor(STATS.workspace_max)
    xyz = lo[:, None, None] + torch.rand(b, 2, 3, size, size, generator=gen) * (hi - lo)[:, None, None]
    proprio = torch.cat([lo + torch.rand(b, nhist, 3, generator=gen) * (hi - lo), random_quats(gen, b, nhist),
                         torch.ones(b, nhist, 1)], -1)
    action = torch.cat([lo + torch.rand(b, t, 3, generator=gen) * (hi - lo), random_quats(gen, b, t),
                        (torch.rand(b, t, 1, generator=gen) > 0.5).float()], -1)
    return {"rgb": torch.rand(b, 2, 3, size, size, generator=gen), "xyz": xyz, "proprio": proprio, "action": action,
            "instruction": ["open the top drawer", "push the red button"][:b] + ["x"] * max(0, b - 2),
            "task_id": torch.zeros(b, dtype=torch.long), "variation": torch.zeros(b, dtype=torch.long)}


def make_obs(batch: dict, i: int = 0) -> PosedObservation:
    views = {}
    for v, cam in enumerate(("front", "wrist")):
        rgb = (batch["rgb"][i, v].permute(1, 2, 0).numpy() * 255).astype(np.uint8)
        views[cam] = CameraView(rgb=rgb, xyz=batch["xyz"][i, v].permute(1, 2, 0).numpy().copy(),
                                intrinsic=np.eye(3, dtype=np.float32), cam2world=np.eye(4, dtype=np.float32))
    return PosedObservation(cameras=views, proprio=batch["proprio"][i].numpy().copy(),
                            instruction=batch["instruction"][i])


# ---------------------------------------------------------------- translation invariance


@pytest.mark.parametrize("attention", ["relative", "absolute"])
@pytest.mark.parametrize("variant", [dict(), dict(mode="trajectory", traj_len=3, action_space="relative"),
                                     dict(position_prediction="epsilon", position_values=False,
                                          num_traj_lang_layers=0, target_loss_weight=0.0),
                                     dict(target_head="grounded", target_attention_bias=True),
                                     dict(target_token=True, target_token_pool="peak"),
                                     dict(mode="trajectory", traj_len=3, action_space="relative", target_token=True)],
                         ids=["keypose-absolute", "trajectory-relative", "keypose-epsilon-plain", "grounded-bias",
                              "target-token-peak", "target-token-relative"])
def test_denoiser_translation_invariance(attention: str, variant: dict) -> None:
    model = build(attention=attention, **variant).double().eval()
    randomise_adaln(model)
    gen = torch.Generator().manual_seed(2)
    b, n, t_len, c = 2, 20, model.config.traj_len, model.config.embedding_dim

    def rnd(*shape, scale=1.0):
        return scale * torch.randn(*shape, generator=gen, dtype=torch.float64)

    tokens, scene_pos = rnd(b, n, c), rnd(b, n, 3, scale=0.4)
    text, padding = rnd(b, TEXT_LEN, TEXT_DIM), torch.zeros(b, TEXT_LEN, dtype=torch.bool)
    padding[1, -2:] = True
    proprio_pos, noisy_pos, noisy_rot = rnd(b, 2, 3, scale=0.4), rnd(b, t_len, 3, scale=0.4), rnd(b, t_len, 6)
    timesteps = torch.tensor([3, 7])
    relative_space = model.config.action_space == "relative"

    def run(shift: torch.Tensor):
        ctx = model.condition(tokens, scene_pos + shift, text, padding, proprio_pos + shift)
        # A displacement (relative action space) does not move with the scene; an absolute position does.
        noisy_in = noisy_pos if relative_space else noisy_pos + shift
        position, rotation, grip = model.denoise(noisy_in, noisy_rot, timesteps, ctx)
        if model.config.position_prediction == "displacement":
            # The predicted clean position moves with the scene: its offset from the input is invariant.
            position = position - noisy_in
        return position, rotation, grip

    base = run(torch.zeros(3, dtype=torch.float64))
    shifted = run(torch.tensor([0.23, -0.31, 0.12], dtype=torch.float64))
    assert all(torch.isfinite(x).all() for x in base)
    diff = max(float((x - y).abs().max()) for x, y in zip(base, shifted, strict=True))
    if attention == "relative":
        assert diff < 1e-4, diff
    else:
        assert diff > 1e-3, diff


# ---------------------------------------------------------------- loss and gradients


@pytest.mark.parametrize("options", [dict(), dict(token_colour=True),
                                     dict(target_head="grounded", target_attention_bias=True),
                                     dict(target_head="grounded", target_token=True)],
                         ids=["default", "token-colour", "grounded-target-bias", "grounded-target-token"])
def test_loss_finite_and_gradients_reach_every_parameter(options: dict) -> None:
    model = build(**options)
    randomise_adaln(model)
    torch.manual_seed(0)
    loss, metrics = model.compute_loss(make_batch())
    assert torch.isfinite(loss) and loss.dim() == 0
    assert {"loss_position", "loss_rotation", "loss_gripper", "gripper_accuracy"} <= set(metrics)
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, f"no gradient for {name}"
        assert torch.isfinite(p.grad).all(), name
    for name, child in model.named_children():
        params = list(child.parameters())
        if params:
            assert sum(float(p.grad.abs().sum()) for p in params) > 0, f"zero gradient for {name}"
    assert float(model.proprio_queries.grad.abs().sum()) > 0


def test_overfit_one_batch(cpu_kernel: str) -> None:
    model = build(mode="trajectory", traj_len=2)
    batch = make_batch(t=2)
    opt = torch.optim.AdamW(model.parameters(), lr=3e-3, weight_decay=0.0)

    def loss_at_seed() -> torch.Tensor:
        torch.manual_seed(123)  # same timesteps and noises every time: a pure overfit of one batch
        return model.compute_loss(batch)[0]

    with torch.no_grad():
        before = float(loss_at_seed())
    for _ in range(15):
        loss = loss_at_seed()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(loss_at_seed())
    assert after < 0.7 * before, (before, after)


def test_batch_shape_errors() -> None:
    model = build()
    batch = make_batch(t=3)
    with pytest.raises(ValueError, match="traj_len"):
        model.compute_loss(batch)


# ---------------------------------------------------------------- act


def test_act_keypose_in_workspace_and_deterministic() -> None:
    model = build(sampler="ddpm").eval()
    obs = make_obs(make_batch())
    torch.manual_seed(5)
    a = model.act(obs)
    assert isinstance(a, Keypose)
    assert model.last_num_denoiser_calls == model.config.diffusion_steps
    assert abs(np.linalg.norm(a.quat) - 1) < 1e-6
    assert np.all(a.position >= np.array(STATS.workspace_min) - 1e-6)
    assert np.all(a.position <= np.array(STATS.workspace_max) + 1e-6)
    torch.manual_seed(5)
    b = model.act(obs)
    np.testing.assert_array_equal(a.to_array(), b.to_array())


@pytest.mark.parametrize("action_space", ["absolute", "relative"])
def test_act_trajectory(action_space: str) -> None:
    model = build(mode="trajectory", traj_len=4, action_space=action_space, sampler="ddim", ddim_steps=3).eval()
    torch.manual_seed(0)
    traj = model.act(make_obs(make_batch()))
    assert isinstance(traj, Trajectory) and len(traj) == 4
    np.testing.assert_allclose(np.linalg.norm(traj.quats, axis=-1), 1.0, atol=1e-6)
    assert np.all(np.isfinite(traj.positions))
    # Relative displacements are at most one workspace extent from the gripper.
    extent = np.array(STATS.workspace_max) - np.array(STATS.workspace_min)
    if action_space == "relative":
        assert np.all(np.abs(traj.positions - make_obs(make_batch()).ee_position) <= extent + 1e-6)
    else:
        assert np.all(traj.positions >= np.array(STATS.workspace_min) - 1e-6)


@pytest.mark.parametrize("attention", ["relative", "absolute"])
def test_reverse_diffusion_projects_each_context_once_with_bit_identical_output(attention, monkeypatch) -> None:
    from maniskill_dda.nn import attention as attn_mod

    model = build(sampler="ddpm", attention=attention, num_traj_lang_layers=1).eval()
    randomise_adaln(model)
    obs = make_obs(make_batch())
    projections = []
    real = attn_mod.MultiheadAttention3D.project_keys

    def counting(self, *a, **k):
        projections.append(self)
        return real(self, *a, **k)

    monkeypatch.setattr(attn_mod.MultiheadAttention3D, "project_keys", counting)
    torch.manual_seed(5)
    fast = model.act(obs).to_array()
    cross = [m for m in model.modules() if isinstance(m, attn_mod.CrossAttentionLayer)]
    cross_attn = {id(m.attn) for m in cross}
    per_denoise = len(model.traj_scene) + len(model.traj_language)

    def context_projections() -> int:
        return sum(id(m) in cross_attn for m in projections)

    # the observation encoding's cross-attentions once each, then each denoiser cross-attention once in all
    assert context_projections() == len(cross) and model.last_num_denoiser_calls == model.config.diffusion_steps > 1
    assert all(not m.reuse_context and m._memo is None for m in cross)  # nothing is kept after sampling
    projections.clear()
    monkeypatch.setattr("maniskill_dda.policies.diffuser_actor.model.reusing_context_keys",
                        lambda module: contextlib.nullcontext())
    torch.manual_seed(5)
    slow = model.act(obs).to_array()
    assert context_projections() == len(cross) - per_denoise + per_denoise * model.config.diffusion_steps
    np.testing.assert_array_equal(fast, slow)


def test_ddim_calls_denoiser_k_times(monkeypatch) -> None:
    model = build(sampler="ddim", ddim_steps=3).eval()
    calls = []
    original = model.denoise

    def counting(*args, **kwargs):
        calls.append(int(args[2][0]))
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "denoise", counting)
    model.act(make_obs(make_batch()))
    assert len(calls) == 3 and model.last_num_denoiser_calls == 3
    assert calls == sorted(calls, reverse=True) and calls[0] == model.config.diffusion_steps - 1


def test_act_validates_observation() -> None:
    model = build().eval()
    batch = make_batch()
    obs = make_obs(batch)
    obs.cameras["wrist"].xyz[3, 4, 1] = np.nan
    with pytest.raises(ValueError, match=r"cameras\['wrist'\]\.xyz"):
        model.act(obs)
    obs = make_obs(batch)
    obs.proprio[-1, 0] = np.nan
    with pytest.raises(ValueError, match="proprio"):
        model.act(obs)
    obs = make_obs(batch)
    del obs.cameras["wrist"]
    with pytest.raises(ValueError, match=r"'wrist'.*\['front', 'wrist'\]"):
        model.act(obs)


def test_minilm_resized_images_and_checkpoint_round_trip(tmp_path) -> None:
    """The default text encoder (real MiniLM, offline), observations larger than image_size, save/load."""
    from maniskill_dda.policies.checkpoint import load_policy, save_checkpoint

    torch.manual_seed(0)
    model = DiffuserActor(tiny(sampler="ddim", ddim_steps=2), STATS).eval()
    batch = make_batch(size=48)
    loss, _ = model.compute_loss(batch)
    assert torch.isfinite(loss)
    torch.manual_seed(4)
    a = model.act(make_obs(batch))
    assert isinstance(a, Keypose)
    save_checkpoint(tmp_path / "ckpt", model, STATS)
    loaded = load_policy(tmp_path / "ckpt")
    torch.manual_seed(4)
    np.testing.assert_allclose(loaded.act(make_obs(batch)).to_array(), a.to_array(), atol=1e-6)


# ---------------------------------------------------------------- config


def test_config_validation_errors() -> None:
    with pytest.raises(ValueError, match="attention"):
        tiny(attention="relativ")
    with pytest.raises(ValueError, match="num_heads"):
        tiny(embedding_dim=24, num_heads=5)
    with pytest.raises(ValueError, match="num_heads"):
        tiny(embedding_dim=24, num_heads=8)  # head dim 3: no rotary blocks
    with pytest.raises(ValueError, match="traj_len"):
        tiny(mode="keypose", traj_len=4)
    with pytest.raises(ValueError, match="sampler"):
        tiny(sampler="euler")
    with pytest.raises(ValueError, match="ddim_steps"):
        tiny(sampler="ddim", ddim_steps=50)
    with pytest.raises(ValueError, match="bogus"):
        DiffuserActorConfig.from_dict({**tiny().to_dict(), "bogus": 1})
    cfg = tiny(backbone_blocks=[2, 1, 1, 1])
    assert DiffuserActorConfig.from_dict(cfg.to_dict()) == cfg


def test_presets_build() -> None:
    entry = get_policy_entry("3dda")
    assert set(entry.presets) >= {"cpu", "paper"} and entry.policy_cls is DiffuserActor
    paper = make_config("3dda", "paper")
    assert (paper.embedding_dim, paper.image_size, len(paper.cameras), paper.diffusion_steps) == (120, 256, 4, 100)
    assert (paper.fps_ratio, paper.nhist, paper.lr, paper.weight_decay, paper.sampler) == (0.2, 3, 1e-4, 5e-4, "ddpm")
    cpu = make_config("3dda", "cpu")
    assert cpu.sampler == "ddim" and cpu.ddim_steps == 10 and cpu.diffusion_steps == 100
    for cfg in (cpu, paper):
        model = DiffuserActor(cfg, STATS, text_encoder=HashText())
        assert sum(p.numel() for p in model.parameters()) > 0


# ---------------------------------------------------------------- backbone


def test_clip_backbone_needs_weights_file(tmp_path) -> None:
    with pytest.raises(ValueError, match="clip_weights"):
        tiny(backbone="clip_rn50")
    with pytest.raises(ValueError, match="clip_weights"):
        ImageBackbone(24, kind="clip_rn50", clip_weights=None)
    with pytest.raises(FileNotFoundError, match="not found"):
        ImageBackbone(24, kind="clip_rn50", clip_weights=str(tmp_path / "RN50.pt"))
    with pytest.raises(FileNotFoundError):
        build(backbone="clip_rn50", clip_weights=str(tmp_path / "missing.pt"))


def test_clip_backbone_loads_local_weights(tmp_path) -> None:
    from safetensors.torch import save_file

    torch.manual_seed(0)
    source = ClipResNet50Trunk()
    state = {f"visual.{k}": v.half() for k, v in source.state_dict().items() if not k.endswith("num_batches_tracked")}
    state["visual.attnpool.positional_embedding"] = torch.zeros(2, 2)
    state["token_embedding.weight"] = torch.zeros(2, 2)
    save_file(state, str(tmp_path / "clip.safetensors"))
    backbone = ImageBackbone(24, kind="clip_rn50", clip_weights=tmp_path / "clip.safetensors").train()
    assert not backbone.trunk.training and not any(p.requires_grad for p in backbone.trunk.parameters())
    assert all(p.requires_grad for p in backbone.fpn.parameters())
    torch.testing.assert_close(backbone.trunk.layer3[2].conv2.weight, source.layer3[2].conv2.weight.half().float())
    assert backbone(torch.rand(1, 3, 64, 64)).shape == (1, 24, 8, 8)
    save_file({"conv1.weight": torch.zeros(1)}, str(tmp_path / "bad.safetensors"))
    with pytest.raises(ValueError, match="missing key"):
        ImageBackbone(24, kind="clip_rn50", clip_weights=tmp_path / "bad.safetensors")


def test_lifting_normalises_with_workspace_bounds() -> None:
    norm = WorkspaceNormalizer(STATS.workspace_min, STATS.workspace_max)
    xyz = torch.tensor(STATS.workspace_max).view(1, 3, 1, 1).expand(2, 3, 16, 16).clone()
    xyz[1] = torch.tensor(STATS.workspace_min).view(3, 1, 1)
    tokens, pos = lift_features(torch.randn(2, 5, 2, 2), xyz, num_views=2, normalizer=norm)
    assert tokens.shape == (1, 8, 5) and pos.shape == (1, 8, 3)
    torch.testing.assert_close(pos[0, :4], torch.ones(4, 3))
    torch.testing.assert_close(pos[0, 4:], -torch.ones(4, 3))
    p = torch.tensor([[0.1, -0.2, 0.3]])
    torch.testing.assert_close(norm.denormalize(norm.normalize(p)), p)
    backbone = ImageBackbone(24, width=8, feature_stride=8)
    assert backbone(torch.rand(3, 3, 64, 48)).shape == (3, 24, 8, 6)


# ---------------------------------------------------------------- overfitting 8 samples with act()


def marker_scene(b: int = 8, size: int = 32, seed: int = 3) -> tuple[dict, torch.Tensor]:
    """One "front" camera looking at a table plane, with one marked 8x8-pixel block per sample at its target.

    The xyz map is a plane spanning the workspace at z = min + 5 cm; in sample i one block
    (a distinct cell of the stride-8 token grid) is painted red and lifted to the target
    position, so the target is a scene token. Targets are distinct and at least 10% of the
    extent inside the workspace. Every sample has the same instruction and the same gripper
    history, so a model that reaches the targets found them in the scene; it cannot have
    memorised them per instruction or per gripper pose. Returns
    the batch (keypose mode) and the targets (b, 3).
    """
    gen = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(STATS.workspace_min), torch.tensor(STATS.workspace_max)
    margin = 0.1 * (hi - lo)
    target = lo + margin + torch.rand(b, 3, generator=gen) * (hi - lo - 2 * margin)
    proprio = torch.cat([lo + torch.rand(1, 2, 3, generator=gen) * (hi - lo), random_quats(gen, 1, 2),
                         torch.ones(1, 2, 1)], -1).expand(b, 2, 8).clone()
    action = torch.cat([target[:, None], random_quats(gen, b, 1), (torch.arange(b) % 2).float().view(b, 1, 1)], -1)
    xyz = table_plane(lo, hi, size).expand(b, 1, 3, size, size).clone()
    rgb = 0.3 * torch.rand(b, 1, 3, size, size, generator=gen)
    grid = size // 8
    cells = torch.randperm(grid * grid, generator=gen)[:b]
    for i in range(b):
        r, c = divmod(int(cells[i]), grid)
        block = (slice(8 * r, 8 * r + 8), slice(8 * c, 8 * c + 8))
        xyz[i, 0, :, block[0], block[1]] = target[i].view(3, 1, 1)
        rgb[i, 0, 0, block[0], block[1]] = 1.0
    rgb = (rgb * 255).round() / 255  # exactly representable as the uint8 images act() receives
    batch = {"rgb": rgb, "xyz": xyz, "proprio": proprio, "action": action,
             "instruction": ["reach the red block"] * b}  # one instruction: only the scene tells the targets apart
    return batch, target


def marker_obs(batch: dict, i: int) -> PosedObservation:
    view = CameraView(rgb=(batch["rgb"][i, 0].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8),
                      xyz=batch["xyz"][i, 0].permute(1, 2, 0).numpy().copy(),
                      intrinsic=np.eye(3, dtype=np.float32), cam2world=np.eye(4, dtype=np.float32))
    return PosedObservation(cameras={"front": view}, proprio=batch["proprio"][i].numpy().copy(),
                            instruction=batch["instruction"][i])


#: Overfit recipe (profiled on a busy 2-core CPU, one torch thread: ~25 s for the 400 steps).
OVERFIT_STEPS, OVERFIT_REPEATS, OVERFIT_LR = 400, 8, 3e-3
#: The seed of the shared initial noise in the "same noise" check; its position draw has norm ~0.7 (typical).
SAME_NOISE_SEED = 1


#: rounds (and their steps and peak learning rate) of extra training while the overfit does not yet hold
EXTRA_ROUNDS, EXTRA_STEPS, EXTRA_LR = 2, 200, 1e-3


def fit(model: torch.nn.Module, train: dict, steps: int, lr: float, warmup: float) -> list[float]:
    """`steps` AdamW steps of any policy on the batch `train` under a one-cycle schedule (frozen parameters
    left out); returns the position losses."""
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=steps, pct_start=warmup)
    model.train()
    losses = []
    for _ in range(steps):
        loss, metrics = model.compute_loss(train)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(metrics["loss_position"])
    return losses


def overfit_eight(steps: int = OVERFIT_STEPS) -> tuple[DiffuserActor, dict, torch.Tensor, list[float], dict]:
    """Train a tiny 1-camera keypose model on 8 fixed samples; returns it, the batch, targets, position losses
    and the training batch (the 8 samples repeated 8x per step, 64 rows: fresh timesteps and noises per copy)."""
    cfg = tiny(cameras=("front",), embedding_dim=48, num_heads=2, diffusion_steps=100, sampler="ddim", ddim_steps=10)
    torch.manual_seed(0)
    model = DiffuserActor(cfg, STATS, text_encoder=HashText()).train()
    batch, target = marker_scene()
    train = {k: v.repeat(OVERFIT_REPEATS, *([1] * (v.dim() - 1))) if torch.is_tensor(v) else list(v) * OVERFIT_REPEATS
             for k, v in batch.items()}
    torch.manual_seed(1)
    losses = fit(model, train, steps, OVERFIT_LR, 0.1)
    return model.eval(), batch, target, losses, train


def act_errors(model: DiffuserActor, batch: dict, target: torch.Tensor, seeds: list[int]) -> np.ndarray:
    """Position error (m) of act() on each observation, torch seeded with seeds[i] before observation i."""
    errors = []
    for i, seed in enumerate(seeds):
        torch.manual_seed(seed)
        errors.append(np.linalg.norm(model.act(marker_obs(batch, i)).position - target[i].numpy()))
    return np.array(errors)


def _act_errors_now(model: DiffuserActor, batch: dict, target: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """act() errors with the shared typical noise (8,) and with three seeds per observation (3, 8)."""
    model.eval()
    same = act_errors(model, batch, target, [SAME_NOISE_SEED] * 8)
    per_obs = np.stack([act_errors(model, batch, target, list(range(b, b + 8))) for b in (100, 200, 300)])
    return same, per_obs


def _overfit(same: np.ndarray, per_obs: np.ndarray) -> bool:
    return bool(same.max() < 0.01 and np.median(per_obs) < 0.0075)


def test_overfit_eight_samples_act_within_1cm(cpu_kernel: str) -> None:
    """Loss decreases, and the model overfits 8 samples that only the scene tells apart: act() (DDIM-10)
    position error under 1 cm.

    Asserted (`_overfit`): max error < 1 cm over the 8 observations with one shared, typical
    initial noise; median < 0.75 cm over 24 (observation, seed) pairs, three seeds per
    observation. Not asserted, on purpose: the max over arbitrary seeds. How far 400 steps get
    depends on the kernels' rounding (on one kernel set one observation was still 1.9 cm off
    with the shared noise, on the other all were within 0.5 cm), so training goes on for at
    most `EXTRA_ROUNDS` rounds while the property does not yet hold; a model that cannot
    find the marked block in the scene fails after them.

    The position schedule (``scaled_linear``, 100 steps) ends at abar_T ~ 0.48, so training
    never sees x_T ~ N(0, I) (it sees 0.70 x_0 + 0.72 eps); after this short overfit, DDIM
    (deterministic) from an initial position draw of norm >~ 2.2 (~20% of 3D draws) ends
    15-40 cm off, while draws of norm < 1 land within ~0.5-0.9 cm. (Measured on the same
    model: full DDPM-100, whose fresh noise at each step keeps x_t near the training marginals,
    stayed under 1.1 cm for all 24 (observation, seed) pairs tried.)
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # deterministic, and far faster than 2 contended threads on a busy CPU
    try:
        model, batch, target, losses, train = overfit_eight()
        gaps = torch.cdist(target, target) + torch.eye(8)
        assert float(gaps.min()) > 0.05  # 8 distinct targets (>= 9 cm apart), none near the gripper:
        assert float((batch["proprio"][:, -1, :3] - target).norm(dim=-1).min()) > 0.1
        assert len(set(batch["instruction"])) == 1  # nothing but the scene tells the targets apart
        assert bool((batch["proprio"] == batch["proprio"][:1]).all())
        first, last = float(np.mean(losses[:20])), float(np.mean(losses[-50:]))
        assert last < 0.2 * first, (first, last)
        assert model.config.sampler == "ddim" and model.config.ddim_steps == 10
        torch.manual_seed(SAME_NOISE_SEED)
        assert float(torch.randn(1, 1, 3).norm()) < 1.0  # the shared start (act's first draw) is a typical one
        same, per_obs = _act_errors_now(model, batch, target)
        assert model.last_num_denoiser_calls == 10
        for _ in range(EXTRA_ROUNDS):
            if _overfit(same, per_obs):
                break
            fit(model, train, EXTRA_STEPS, EXTRA_LR, 0.05)
            same, per_obs = _act_errors_now(model, batch, target)
        assert same.max() < 0.01, np.round(100 * same, 2)
        assert np.median(per_obs) < 0.0075, np.round(100 * per_obs, 2)
    finally:
        torch.set_num_threads(threads)


# ---------------------------------------------------------------- localisation machinery


def test_target_loss_rewards_scores_peaked_at_the_nearest_valid_token() -> None:
    model = build(target_loss_weight=1.0).double()
    gen = torch.Generator().manual_seed(6)
    b, n = 2, 12
    positions = torch.rand(b, n, 3, generator=gen, dtype=torch.float64) * 2 - 1
    valid = torch.ones(b, n, dtype=torch.bool)
    valid[:, -3:] = False
    target = model.normalizer.denormalize(positions[:, 4])  # exactly at token 4
    positions[:, -1] = positions[:, 4]  # an invalid token at the same place must get no credit
    ctx_of = lambda logits: SimpleNamespace(positions=positions, valid=valid,  # noqa: E731
                                            target_logits=logits.masked_fill(~valid, float("-inf")))
    peaked = torch.full((b, n), -20.0, dtype=torch.float64)
    peaked[:, 4] = 20.0
    wrong = torch.full((b, n), -20.0, dtype=torch.float64)
    wrong[:, 0] = 20.0
    flat = torch.zeros(b, n, dtype=torch.float64)
    losses = [float(model.target_loss(ctx_of(x), target)) for x in (peaked, flat, wrong)]
    assert losses[0] < losses[1] < losses[2], losses
    assert losses[0] < 0.1


def test_noise_samples_share_one_scene_encoding(monkeypatch) -> None:
    model = build(noise_samples=3)
    calls: list[int] = []
    original = model.encode

    def counting(*args, **kwargs):
        calls.append(1)
        return original(*args, **kwargs)

    monkeypatch.setattr(model, "encode", counting)
    seen: list[int] = []
    denoise = model.denoise
    monkeypatch.setattr(model, "denoise", lambda p, r, t, c: seen.append(p.shape[0]) or denoise(p, r, t, c))
    loss, _ = model.compute_loss(make_batch(b=2))
    assert torch.isfinite(loss) and calls == [1] and seen == [6]


def test_masked_tokens_do_not_change_the_prediction() -> None:
    """Tokens marked invalid (no depth / outside the workspace) are invisible to FPS and every attention."""
    model = build(fps_space="xyz").double().eval()
    randomise_adaln(model)
    gen = torch.Generator().manual_seed(7)
    b, n, c = 1, 16, model.config.embedding_dim
    tokens = torch.randn(b, n, c, generator=gen, dtype=torch.float64)
    positions = torch.rand(b, n, 3, generator=gen, dtype=torch.float64) * 2 - 1
    valid = torch.ones(b, n, dtype=torch.bool)
    valid[:, 10:] = False
    text, padding = torch.randn(b, TEXT_LEN, TEXT_DIM, generator=gen, dtype=torch.float64), None
    proprio = torch.rand(b, 2, 3, generator=gen, dtype=torch.float64) - 0.5
    noisy, rot, t = torch.randn(b, 1, 3, dtype=torch.float64), torch.randn(b, 1, 6, dtype=torch.float64), \
        torch.tensor([5])

    def run(tok, pos):
        return model.denoise(noisy, rot, t, model.condition(tok, pos, text, padding, proprio, valid))

    base = run(tokens, positions)
    junk_tokens, junk_pos = tokens.clone(), positions.clone()
    junk_tokens[:, 10:] = 100 * torch.randn(b, 6, c, generator=gen, dtype=torch.float64)
    junk_pos[:, 10:] = 3.0
    for x, y in zip(run(junk_tokens, junk_pos), base, strict=True):
        torch.testing.assert_close(x, y, atol=1e-8, rtol=0)


def test_lite0_checkpoint_leaves_out_the_pretrained_trunk(tmp_path) -> None:
    from safetensors.torch import load_file

    from maniskill_dda.policies.checkpoint import load_policy, save_checkpoint

    torch.manual_seed(0)
    model = DiffuserActor(tiny(backbone="efficientnet_lite0", feature_stride=8), STATS).eval()
    assert model.pretrained_prefixes() == ("backbone.trunk.",)
    save_checkpoint(tmp_path / "ckpt", model, STATS)
    saved = load_file(str(tmp_path / "ckpt" / "model.safetensors"))
    assert saved and not [k for k in saved if k.startswith("backbone.trunk.")]
    assert any(k.startswith("backbone.fpn.") for k in saved)
    batch = make_batch()
    loaded = load_policy(tmp_path / "ckpt")
    torch.manual_seed(1)
    a = model.act(make_obs(batch))
    torch.manual_seed(1)
    b = loaded.act(make_obs(batch))
    np.testing.assert_allclose(a.position, b.position, atol=1e-6)
    # A checkpoint that lacks a trained tensor is still an error.
    del saved["backbone.fpn.output.weight"]
    from safetensors.torch import save_file

    save_file(saved, str(tmp_path / "ckpt" / "model.safetensors"))
    with pytest.raises(ValueError, match=r"missing key.*backbone\.fpn\.output\.weight"):
        load_policy(tmp_path / "ckpt")


def test_scene_token_norm_brings_the_lifted_tokens_to_unit_scale():
    batch = make_batch()
    rgb, xyz = torch.as_tensor(batch["rgb"]), torch.as_tensor(batch["xyz"])
    plain, normed = build(), build(scene_token_norm=True)
    normed.load_state_dict(plain.state_dict(), strict=False)  # the same trunk and FPN
    with torch.no_grad():
        raw, _, valid = plain.encode_images(rgb, xyz)
        tokens, _, valid_n = normed.encode_images(rgb, xyz)
    assert torch.equal(valid, valid_n)
    assert not torch.allclose(raw[valid].mean(-1), torch.zeros(int(valid.sum())), atol=1e-3)  # unnormalised
    per_token = tokens[valid]
    assert torch.allclose(per_token.mean(-1), torch.zeros(len(per_token)), atol=1e-4)
    assert torch.allclose(per_token.std(-1, unbiased=False), torch.ones(len(per_token)), atol=1e-2)
    # the norm is part of the trained state and is saved with it
    assert any(k.startswith("scene_norm.") for k in normed.state_dict())


def test_target_token_sits_at_the_expected_position_of_the_scores_and_steers_the_denoiser():
    model = build(target_token=True).double().eval()
    randomise_adaln(model)
    gen = torch.Generator().manual_seed(5)
    b, n, c = 1, 12, model.config.embedding_dim
    tokens = torch.randn(b, n, c, generator=gen, dtype=torch.float64)
    positions = 0.5 * torch.randn(b, n, 3, generator=gen, dtype=torch.float64)
    text, padding = torch.randn(b, TEXT_LEN, TEXT_DIM, generator=gen, dtype=torch.float64), None
    proprio = 0.3 * torch.randn(b, 2, 3, generator=gen, dtype=torch.float64)
    ctx = model.condition(tokens, positions, text, padding, proprio)
    weights = ctx.target_logits.softmax(-1)
    assert torch.allclose(ctx.target_position, (weights[..., None] * positions).sum(1))

    def predict(target_logits: torch.Tensor) -> torch.Tensor:
        weights = target_logits.softmax(-1)[..., None]
        position = (weights * positions).sum(1)
        moved = dataclasses.replace(ctx, target_logits=target_logits, target_position=position,
                                    target_feature=model.target_embedding + (weights * ctx.tokens).sum(1),
                                    target_offset=model.target_offset_mlp(position - ctx.anchor))
        noisy = torch.zeros(b, 1, 3, dtype=torch.float64)
        return model.denoise(noisy, torch.zeros(b, 1, 6, dtype=torch.float64), torch.tensor([5]), moved)[0]

    # Scores peaked on two different tokens give two different predictions from the same scene.
    peak_a, peak_b = torch.full((b, n), -30.0, dtype=torch.float64), torch.full((b, n), -30.0, dtype=torch.float64)
    peak_a[0, 2], peak_b[0, 9] = 0.0, 0.0
    assert float((predict(peak_a) - predict(peak_b)).abs().max()) > 1e-3


def test_peak_pooling_keeps_the_target_token_on_the_best_object():
    model = build(target_token=True, target_token_pool="peak").double().eval()
    positions = torch.zeros(1, 6, 3, dtype=torch.float64)
    world = torch.tensor([[0.10, 0.0, 0.0], [0.11, 0.0, 0.0], [0.10, 0.01, 0.0],  # the best object
                          [-0.20, 0.0, 0.0], [-0.21, 0.0, 0.0], [-0.20, 0.01, 0.0]], dtype=torch.float64)
    positions[0] = model.normalizer.normalize(world)
    logits = torch.tensor([[2.0, 1.5, 1.5, 1.9, 1.9, 1.9]], dtype=torch.float64)  # most mass on the other one
    peak = model.normalizer.denormalize((model.target_weights(logits, positions)[..., None] * positions).sum(1))
    assert float((peak[0] - world[:3].mean(0)).norm()) < 0.01
    assert float(model.target_weights(logits, positions)[0, 3:].sum()) == 0.0
    spread = model.normalizer.denormalize((logits.softmax(-1)[..., None] * positions).sum(1))
    assert float((spread[0] - world[:3].mean(0)).norm()) > 0.1  # plain softmax pooling lands between them


@pytest.mark.parametrize("policy", ["3dda", "2dda"])
def test_cached_image_features_give_the_same_loss_and_gradients_as_the_images(policy: str) -> None:
    from maniskill_dda.policies.base import get_policy_entry

    entry = get_policy_entry(policy)
    values = {f.name: getattr(tiny(), f.name) for f in dataclasses.fields(DiffuserActorConfig)
              if f.name in {g.name for g in dataclasses.fields(entry.config_cls)}}
    fixed = getattr(sys.modules[entry.config_cls.__module__], "FIXED", {})  # 2D Diffuser Actor's fixed fields
    config = entry.config_cls(**{**values, **fixed, "backbone": "efficientnet_lite0", "feature_stride": 8})
    torch.manual_seed(0)
    model = entry.policy_cls(config, STATS, text_encoder=HashText())
    batch = make_batch(b=3)
    feats = model.image_features(batch["rgb"])
    assert feats is not None and all(f.shape[:2] == (3, 2) for f in feats)

    def loss_and_grads(b: dict) -> tuple[torch.Tensor, list[torch.Tensor]]:
        model.zero_grad(set_to_none=True)
        torch.manual_seed(5)
        loss, _ = model.compute_loss(b)
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in model.parameters() if p.grad is not None]

    plain, plain_grads = loss_and_grads(batch)
    cached, cached_grads = loss_and_grads({**batch, "image_features": feats})
    assert torch.allclose(plain, cached, rtol=1e-5, atol=1e-6)
    assert len(plain_grads) == len(cached_grads)
    assert all(torch.allclose(a, b, rtol=1e-4, atol=1e-6) for a, b in zip(plain_grads, cached_grads, strict=True))
    # features of other images give another loss: the cache is read, not ignored
    other = model.image_features(torch.rand_like(batch["rgb"]))
    wrong, _ = loss_and_grads({**batch, "image_features": other})
    assert not torch.allclose(plain, wrong)


def test_a_trained_trunk_has_no_image_features_to_cache() -> None:
    model = build()  # the from-scratch resnet trunk
    assert model.image_features(make_batch()["rgb"]) is None
    with pytest.raises(ValueError, match="cannot be cached"):
        model.backbone.cacheable_features(torch.rand(1, 3, 32, 32))
