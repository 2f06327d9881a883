"""3D Diffuser Actor (Ke, Gkanatsios, Fragkiadaki, CoRL 2024): a 3D relative denoising transformer.

Pipeline (B samples, V cameras, T poses, C = ``embedding_dim``):

1. Scene tokens: each camera image goes through :class:`~maniskill_dda.nn.backbone.ImageBackbone`
   (by default the frozen pretrained EfficientNet-Lite0 trunk + a trainable FPN; the level at
   ``feature_stride``); the xyz map is resized to the feature grid and normalised to [-1, 1]
   with the workspace bounds. With ``workspace_mask`` pixels outside the workspace box (which
   includes pixels without depth) are left out of that resize and tokens without a valid pixel
   are masked out of FPS and attention (:mod:`maniskill_dda.nn.lifting`). With
   ``scene_token_norm`` a LayerNorm brings the lifted tokens to unit scale.
2. Language: MiniLM token features (:class:`~maniskill_dda.nn.text.TextEncoder`) -> Linear -> C.
   Scene tokens cross-attend to them (``num_lang_layers``, with FFN, no positions). With
   ``token_colour`` each token first gets a Linear of its mean patch colour added.
3. FPS on the scene token features (or xyz, ``fps_space``) keeps ``fps_ratio`` of them.
4. Proprioception: ``nhist`` learnable tokens placed at the last gripper positions
   cross-attend to all N scene tokens (``num_proprio_layers``); flattened -> MLP -> C and
   added to the diffusion-step embedding (sinusoidal -> MLP). The sum conditions every
   denoiser layer through AdaLN.
5. Denoiser: trajectory tokens = Linear(9 -> C) of the noisy [xyz, 6D rotation] + a
   sinusoidal index embedding, at the rotary position of their own noisy xyz. Cross-
   attention to all N scene tokens, then to the language tokens (``num_traj_lang_layers``),
   self-attention over [trajectory; FPS tokens], then separate position and rotation branches
   (self-attention stacks) with MLP heads: position (3), rotation noise (6), gripper-open
   logit (1, from the position branch). With ``position_values`` every position-aware
   attention also returns where its heads look (:mod:`maniskill_dda.nn.attention`).
6. Auxiliary (``target_loss_weight > 0``): a linear score per language-fused scene token
   (``target_head="grounded"`` adds the best dot product between the token's visual feature
   and an instruction token, through two Linear maps),
   trained towards the tokens nearest the next keypose (soft cross-entropy, as Act3D's
   ghost-point loss), so that the scene tokens mark the target the denoiser has to find.
   With ``target_token`` the scores' expected position becomes one more token of the
   denoiser's self-attention, and its offset from the gripper joins the AdaLN conditioning.

Steps 1-4 (and 6) depend on the observation only: :meth:`DiffuserActor.encode` runs them once
per observation (and once per training sample for ``noise_samples`` noise draws) and
:meth:`DiffuserActor.denoise` runs step 5 once per diffusion step.

Diffusion variables (all in normalised units): position ``x = normalize(p)`` in the
absolute action space, ``x = (p - p_gripper) / (max - min)`` in the relative one (a
displacement, also inside [-1, 1]; its attention position is ``normalize(p_gripper) + 2 x``);
the 6D rotation (first two matrix columns, decoded by Gram-Schmidt). Position schedule
``position_schedule`` (the paper's ``scaled_linear`` or ``squaredcos_cap_v2``, which reaches
noise), rotation ``squaredcos_cap_v2`` with epsilon prediction, from
:mod:`maniskill_dda.nn.schedules`. The position output is the noise (``"epsilon"``, the paper)
or the clean variable predicted as ``x_t + Delta`` (``"displacement"``): a translation-invariant
network can predict Delta, while the noise of a far-off target depends on absolute positions
(see :mod:`.config`). Loss: ``30 L1(position output) + 10 L1(eps_rot) + BCE(open)``
``+ target_loss_weight * CE``.

Deviations from the reference code, on purpose: (a) by default the trajectory tokens'
Linear sees the noisy xyz relative to the current gripper (``traj_feature_xyz=
"gripper_offset"``), so the relative model is exactly translation invariant (its Delta
output is invariant, its clean-position output moves with the scene); ``"world"`` restores
the reference's absolute xyz input. (b) Per-head rotary encoding, hence 5 heads at C = 120
(see :mod:`.config`). (c) The proprioception tokens condition the denoiser through AdaLN
only; they are not among the self-attention tokens. (d) The ``cpu`` preset's
localisation fixes (displacement prediction, the noise-reaching schedule, position-aware
values, the auxiliary loss, masking) are not in the paper; the ``paper`` preset turns the
ones that change the method off.
Proprioception enters through the gripper positions only (the learnable tokens' rotary
positions); its orientation and gripper state are not inputs, as in the reference code.
The random rescale augmentation is the dataset's job (``config.augment``), not the model's.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import torch
import torch.nn.functional as F
from torch import nn

from maniskill_dda.actions import Keypose, Trajectory
from maniskill_dda.data.stats import DatasetStats
from maniskill_dda.nn.attention import AttentionStack, reusing_context_keys, sinusoidal_embedding
from maniskill_dda.nn.backbone import ImageBackbone, WorkspaceNormalizer
from maniskill_dda.nn.fps import gather_tokens, sample_tokens
from maniskill_dda.nn.lifting import lift_scene
from maniskill_dda.nn.rotations import quat_to_6d, sixd_to_quat
from maniskill_dda.nn.text import TextEncoder, TextTokens
from maniskill_dda.observation import PROPRIO_DIM
from maniskill_dda.policies.base import Policy, register_policy
from maniskill_dda.policies.diffuser_actor.config import PRESETS, DiffuserActorConfig

__all__ = ["DiffuserActor", "SceneContext", "TextEncoderLike"]


class TextEncoderLike(Protocol):
    """What the policy needs from a text encoder (``TextEncoder`` or a test double)."""

    feature_dim: int

    def encode_batch(self, texts: list[str]) -> TextTokens:
        """Padded token features (B, L, feature_dim) and masks (B, L), True at real tokens."""
        ...


@dataclass
class SceneContext:
    """Everything the denoiser needs from one batch of observations (computed once per observation).

    Attributes:
        tokens: (B, N, C) scene tokens after the language cross-attention.
        positions: (B, N, 3) their normalised positions.
        fps_tokens: (B, K, C) the FPS-sampled scene tokens.
        fps_positions: (B, K, 3) their positions.
        proprio: (B, C) proprioception embedding (added to the diffusion-step embedding).
        anchor: (B, 3) normalised current gripper position (last proprio row).
        valid: (B, N) True at scene tokens with depth inside the workspace (all True unmasked).
        fps_valid: (B, K) the same for the FPS tokens.
        language: (B, L, C) projected instruction tokens.
        language_padding: (B, L) True at padding.
        target_logits: (B, N) the auxiliary per-token target scores (None when the loss is off).
        target_position: (B, 3) normalised expected position of those scores (``target_token``).
        target_feature: (B, C) the target token's features (``target_token``).
        target_offset: (B, C) the embedded offset of ``target_position`` from the gripper, added to
            the denoiser's conditioning (``target_token``; computed once per observation).
    """

    tokens: torch.Tensor
    positions: torch.Tensor
    fps_tokens: torch.Tensor
    fps_positions: torch.Tensor
    proprio: torch.Tensor
    anchor: torch.Tensor
    valid: torch.Tensor
    fps_valid: torch.Tensor
    language: torch.Tensor
    language_padding: torch.Tensor | None
    target_logits: torch.Tensor | None = None
    target_position: torch.Tensor | None = None
    target_feature: torch.Tensor | None = None
    target_offset: torch.Tensor | None = None

    def repeat(self, k: int) -> SceneContext:
        """Each batch item repeated ``k`` times in a row (B*k items), to share one encoding among k noise draws."""
        if k == 1:
            return self
        fields = {name: getattr(self, name) for name in self.__dataclass_fields__}
        return SceneContext(**{name: None if v is None else v.repeat_interleave(k, dim=0)
                               for name, v in fields.items()})


def _mlp(dim: int, out: int) -> nn.Sequential:
    return nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim), nn.ReLU(), nn.Linear(dim, out))


@register_policy(DiffuserActorConfig, presets=PRESETS)
class DiffuserActor(Policy):
    """3D Diffuser Actor policy.

    Args:
        config: the validated :class:`DiffuserActorConfig`.
        stats: dataset statistics; ``workspace_min``/``workspace_max`` normalise positions.
        text_encoder: instruction encoder (default: a cached MiniLM :class:`TextEncoder` with
            ``config.text_max_length``); it is not a submodule and holds no trainable weights.

    Training: ``loss, metrics = policy.compute_loss(batch)`` (layout in
    :mod:`maniskill_dda.policies.base`), optimise ``policy.parameters()`` (the frozen CLIP
    trunk, if used, has ``requires_grad=False``). Inference: ``policy.act(obs)``.
    """

    config: DiffuserActorConfig
    samplers = ("ddpm", "ddim")

    def __init__(
        self, config: DiffuserActorConfig, stats: DatasetStats, text_encoder: TextEncoderLike | None = None
    ) -> None:
        super().__init__(config, stats)
        c, heads = config.embedding_dim, config.num_heads
        self.text_encoder: TextEncoderLike = (
            TextEncoder(max_length=config.text_max_length) if text_encoder is None else text_encoder
        )
        self.normalizer = WorkspaceNormalizer(stats.workspace_min, stats.workspace_max)
        layer = dict(attention=config.attention, dropout=config.dropout, position_scale=config.position_scale,
                     absolute_kind=config.absolute_embedding, position_values=config.position_values)

        # Observation encoder.
        self.backbone = ImageBackbone(c, kind=config.backbone, width=config.backbone_width,
                                      blocks=config.backbone_blocks, feature_stride=config.feature_stride,
                                      clip_weights=config.clip_weights or None)
        self.text_proj = nn.Linear(self.text_encoder.feature_dim, c)
        self.colour_proj = nn.Linear(3, c) if config.token_colour else None
        self.scene_norm = nn.LayerNorm(c) if config.scene_token_norm else None
        # Language tokens have no positions: their stacks get no position-aware values.
        no_pos = dict(layer, position_values=False)
        self.scene_language = AttentionStack(config.num_lang_layers, c, heads, kind="cross", **no_pos)
        self.target_head = nn.Linear(c, 1) if config.target_loss_weight > 0 else None
        grounded = config.target_loss_weight > 0 and config.target_head == "grounded"
        self.ground_visual = nn.Linear(c, c) if grounded else None
        self.ground_language = nn.Linear(c, c) if grounded else None
        self.target_embedding = nn.Parameter(torch.randn(c) * 0.02) if config.target_token else None
        self.target_offset_mlp = (nn.Sequential(nn.Linear(3, c), nn.ReLU(), nn.Linear(c, c))
                                  if config.target_token else None)
        self.proprio_queries = nn.Parameter(torch.randn(config.nhist, c) * 0.02)
        self.proprio_scene = AttentionStack(config.num_proprio_layers, c, heads, kind="cross", **layer)
        self.proprio_mlp = nn.Sequential(nn.Linear(config.nhist * c, c), nn.ReLU(), nn.Linear(c, c))

        # Denoiser.
        self.time_mlp = nn.Sequential(nn.Linear(c, c), nn.ReLU(), nn.Linear(c, c))
        self.traj_in = nn.Linear(9, c)
        self.register_buffer("traj_index", sinusoidal_embedding(torch.arange(config.traj_len), c), persistent=False)
        cond = dict(layer, adaln=True)
        self.traj_scene = AttentionStack(config.num_cross_layers, c, heads, kind="cross", **cond)
        self.traj_language = (AttentionStack(config.num_traj_lang_layers, c, heads, kind="cross",
                                             **dict(cond, position_values=False))
                              if config.num_traj_lang_layers else None)
        self.joint = AttentionStack(config.num_self_layers, c, heads, kind="self", **cond)
        self.position_branch = AttentionStack(config.num_branch_layers, c, heads, kind="self", **cond)
        self.rotation_branch = AttentionStack(config.num_branch_layers, c, heads, kind="self", **cond)
        self.position_head = _mlp(c, 3)
        self.rotation_head = _mlp(c, 6)
        self.open_head = _mlp(c, 1)

        self.set_sampler(config.sampler, config.ddim_steps)
        #: denoiser calls of the last `act` (DDPM: diffusion_steps, DDIM: ddim_steps).
        self.last_num_denoiser_calls = 0

    def pretrained_prefixes(self) -> tuple[str, ...]:
        """The frozen pretrained trunk (Lite0 from its package, CLIP from its file) is not saved in checkpoints."""
        return ("backbone.trunk.",) if self.backbone.frozen_trunk else ()

    def set_sampler(self, sampler: str | None, steps: int | None = None) -> None:
        """Switch inference between full DDPM ("ddpm", all steps) and DDIM with `steps` steps (None: keep)."""
        from maniskill_dda.nn.schedules import DiffusionConfig, PoseDiffusion, resolve_sampler  # diffusers: slow

        sampler, steps = resolve_sampler(sampler, steps, self.config.sampler, self.config.ddim_steps,
                                         self.config.diffusion_steps)

        self.config.sampler = sampler
        if sampler == "ddim":
            self.config.ddim_steps = steps
        self.diffusion = PoseDiffusion(DiffusionConfig(
            num_train_timesteps=self.config.diffusion_steps,
            position_beta_schedule=self.config.position_schedule,
            position_prediction_type="sample" if self.config.position_prediction == "displacement" else "epsilon",
            sampler=sampler,
            num_inference_steps=steps if sampler == "ddim" else None,
        ))

    # ------------------------------------------------------------------ helpers

    @property
    def _device(self) -> torch.device:
        return self.traj_in.weight.device

    @property
    def _dtype(self) -> torch.dtype:
        return self.traj_in.weight.dtype

    def _resize(self, maps: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) -> (N, 3, S, S) with S = config.image_size (bilinear), when needed."""
        size = self.config.image_size
        if tuple(maps.shape[-2:]) == (size, size):
            return maps
        return F.interpolate(maps, size=(size, size), mode="bilinear", align_corners=False)

    def encode_text(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw token features (B, L, D_text) and padding mask (B, L), True at padding, on the model's device."""
        tokens = self.text_encoder.encode_batch(list(instructions))
        return tokens.features.to(self._device, self._dtype), (~tokens.mask.bool()).to(self._device)

    def image_features(self, rgb: torch.Tensor) -> tuple[torch.Tensor, ...] | None:
        """The frozen trunk's outputs that the FPN reads, per sample: a tuple of (B, V, C_s, h_s, w_s),
        one per stage, of images ``rgb`` (B, V, 3, H, W); None when the trunk is trained.

        Passed back as ``image_features`` (to :meth:`encode_images`, or in a training batch) they
        give the same scene tokens as the images do.
        """
        if not self.backbone.frozen_trunk:
            return None
        b, v = rgb.shape[:2]
        flat = self._resize(torch.as_tensor(rgb).to(self._device, self._dtype).flatten(0, 1))
        with torch.no_grad():
            feats = self.backbone.cacheable_features(flat)
        return tuple(f.reshape(b, v, *f.shape[1:]) for f in feats)

    def backbone_features(self, rgb: torch.Tensor, image_features: Sequence[torch.Tensor] | None = None
                          ) -> torch.Tensor:
        """FPN features (B*V, C, h, w) of resized images ``rgb`` (B*V, 3, S, S), or of their cached
        ``image_features`` (from :meth:`image_features`) when given."""
        if image_features is None:
            return self.backbone(rgb)
        return self.backbone.from_cached([torch.as_tensor(f).to(self._device, rgb.dtype).flatten(0, 1)
                                          for f in image_features])

    def encode_images(self, rgb: torch.Tensor, xyz: torch.Tensor,
                      image_features: Sequence[torch.Tensor] | None = None
                      ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Scene tokens (B, V*h*w, C), normalised positions (B, V*h*w, 3) and validity (B, V*h*w) from rgb/xyz.

        ``rgb`` and ``xyz`` are (B, V, 3, H, W); ``image_features``: the images' cached
        :meth:`image_features`, which replace the trunk pass. Without ``config.workspace_mask``
        every token is valid.
        """
        if rgb.dim() != 5 or xyz.shape != rgb.shape or rgb.shape[2] != 3:
            raise ValueError(f"rgb and xyz must both be (B, V, 3, H, W); got {tuple(rgb.shape)} and {tuple(xyz.shape)}")
        b, v = rgb.shape[:2]
        if v != len(self.config.cameras):
            raise ValueError(f"got {v} camera views; the policy uses {len(self.config.cameras)}: "
                             f"{list(self.config.cameras)}")
        rgb = self._resize(rgb.flatten(0, 1))
        xyz = self._resize(xyz.flatten(0, 1))
        tokens, positions, valid = lift_scene(self.backbone_features(rgb, image_features), rgb, xyz, v, self.normalizer,
                                              self.config.workspace_mask, self.colour_proj)
        if self.scene_norm is not None:
            tokens = self.scene_norm(tokens)
        return tokens, positions, valid

    def condition(
        self,
        scene_tokens: torch.Tensor,
        scene_positions: torch.Tensor,
        text_features: torch.Tensor,
        text_padding: torch.Tensor | None,
        proprio_positions: torch.Tensor,
        valid: torch.Tensor | None = None,
    ) -> SceneContext:
        """Language fusion, FPS and proprioception: the observation-dependent part of the model.

        ``scene_tokens`` (B, N, C) at normalised ``scene_positions`` (B, N, 3), ``valid`` (B, N)
        True at usable tokens (default: all); raw ``text_features`` (B, L, D_text) with
        ``text_padding`` (B, L) True at padding; ``proprio_positions`` (B, nhist, 3) normalised
        gripper positions, oldest first.
        """
        if valid is None:
            valid = torch.ones(scene_tokens.shape[:2], dtype=torch.bool, device=scene_tokens.device)
        lang = self.text_proj(text_features)
        tokens = self.scene_language(scene_tokens, context=lang, padding_mask=text_padding)
        k = max(1, round(tokens.shape[1] * self.config.fps_ratio))
        fps_tokens, fps_positions, idx = sample_tokens(tokens, scene_positions, k, space=self.config.fps_space,
                                                       valid=valid)
        queries = self.proprio_queries.to(tokens.dtype).expand(tokens.shape[0], -1, -1)
        proprio = self.proprio_scene(queries, pos=proprio_positions, context=tokens, context_pos=scene_positions,
                                     padding_mask=~valid)
        target_logits = None
        if self.target_head is not None:
            target_logits = self.target_head(tokens)[..., 0]
            if self.ground_visual is not None:
                target_logits = target_logits + self.grounding_scores(scene_tokens, lang, text_padding)
            target_logits = target_logits.masked_fill(~valid, float("-inf"))
        target_position = target_feature = target_offset = None
        if self.target_embedding is not None:
            weights = self.target_weights(target_logits, scene_positions)[..., None]
            target_position = (weights * scene_positions).sum(1)
            target_feature = self.target_embedding.to(tokens.dtype) + (weights * tokens).sum(1)
            target_offset = self.target_offset_mlp(target_position - proprio_positions[:, -1])
        return SceneContext(tokens=tokens, positions=scene_positions, fps_tokens=fps_tokens,
                            fps_positions=fps_positions, proprio=self.proprio_mlp(proprio.flatten(1)),
                            anchor=proprio_positions[:, -1], valid=valid, fps_valid=gather_tokens(valid, idx),
                            language=lang, language_padding=text_padding, target_logits=target_logits,
                            target_position=target_position, target_feature=target_feature,
                            target_offset=target_offset)

    def target_weights(self, target_logits: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """Pooling weights (B, N) of the target token over the scene tokens (``config.target_token_pool``)."""
        if self.config.target_token_pool == "peak":
            world = self.normalizer.denormalize(positions)
            peak = world.gather(1, target_logits.argmax(-1)[:, None, None].expand(-1, 1, 3))
            near = (world - peak).norm(dim=-1) <= 2 * self.config.target_loss_temperature
            target_logits = target_logits.masked_fill(~near, float("-inf"))
        return target_logits.softmax(-1)

    def grounding_scores(
        self, visual: torch.Tensor, language: torch.Tensor, padding: torch.Tensor | None
    ) -> torch.Tensor:
        """Per-token match (B, N) of visual tokens (B, N, C) with their best instruction token (B, L, C)."""
        sim = torch.einsum("bnc,blc->bnl", self.ground_visual(visual), self.ground_language(language))
        if padding is not None:
            sim = sim.masked_fill(padding[:, None], float("-inf"))
        return sim.max(-1).values / self.config.embedding_dim ** 0.5

    def encode(
        self, rgb: torch.Tensor, xyz: torch.Tensor, proprio: torch.Tensor, instructions: list[str],
        image_features: Sequence[torch.Tensor] | None = None,
    ) -> SceneContext:
        """The full observation encoding from batch tensors (rgb/xyz (B, V, 3, H, W), proprio (B, nhist, 8));
        ``image_features``: the images' cached :meth:`image_features`, if any."""
        tokens, positions, valid = self.encode_images(rgb, xyz, image_features)
        text, padding = self.encode_text(instructions)
        return self.condition(tokens, positions, text, padding, self.normalizer.normalize(proprio[..., :3]), valid)

    def trajectory_positions(self, noisy_position: torch.Tensor, context: SceneContext) -> torch.Tensor:
        """Normalised world positions (B, T, 3) of the trajectory tokens from the position diffusion variable."""
        if self.config.action_space == "relative":
            return context.anchor[:, None] + 2 * noisy_position
        return noisy_position

    def denoise(
        self, noisy_position: torch.Tensor, noisy_rotation: torch.Tensor, timesteps: torch.Tensor,
        context: SceneContext,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One denoiser call: ``(position_output (B, T, 3), eps_rotation (B, T, 6), open_logit (B, T))``.

        ``noisy_position`` (B, T, 3) is the position diffusion variable, ``noisy_rotation``
        (B, T, 6) the noisy 6D rotation, ``timesteps`` (B,) the diffusion steps. The position
        output is the predicted noise (``position_prediction="epsilon"``) or the predicted clean
        variable ``noisy_position + Delta`` (``"displacement"``).
        """
        t_len = noisy_position.shape[1]
        if t_len != self.config.traj_len:
            raise ValueError(f"trajectory length {t_len} != config.traj_len {self.config.traj_len}")
        pos = self.trajectory_positions(noisy_position, context)
        xyz_in = pos - context.anchor[:, None] if self.config.traj_feature_xyz == "gripper_offset" else pos
        x = self.traj_in(torch.cat([xyz_in, noisy_rotation], -1)) + self.traj_index.to(noisy_position.dtype)
        step = sinusoidal_embedding(timesteps, self.config.embedding_dim).to(noisy_position.dtype)
        cond = self.time_mlp(step) + context.proprio
        if context.target_offset is not None:
            cond = cond + context.target_offset

        scene_mask = ~context.valid
        if self.config.target_attention_bias and context.target_logits is not None:
            scene_mask = context.target_logits  # -inf at invalid tokens, the learned target score elsewhere
        x = self.traj_scene(x, pos=pos, cond=cond, context=context.tokens, context_pos=context.positions,
                            padding_mask=scene_mask)
        if self.traj_language is not None:
            x = self.traj_language(x, cond=cond, context=context.language, padding_mask=context.language_padding)
        joint = torch.cat([x, context.fps_tokens], 1)
        joint_pos = torch.cat([pos, context.fps_positions], 1)
        joint_pad = torch.cat([torch.zeros(x.shape[:2], dtype=torch.bool, device=x.device), ~context.fps_valid], 1)
        if context.target_feature is not None:
            joint = torch.cat([joint, context.target_feature[:, None]], 1)
            joint_pos = torch.cat([joint_pos, context.target_position[:, None]], 1)
            joint_pad = torch.cat([joint_pad, joint_pad.new_zeros(joint_pad.shape[0], 1)], 1)
        joint = self.joint(joint, pos=joint_pos, cond=cond, padding_mask=joint_pad)
        pos_feats = self.position_branch(joint, pos=joint_pos, cond=cond, padding_mask=joint_pad)[:, :t_len]
        rot_feats = self.rotation_branch(joint, pos=joint_pos, cond=cond, padding_mask=joint_pad)[:, :t_len]
        position = self.position_head(pos_feats)
        if self.config.position_prediction == "displacement":
            position = noisy_position + position
        return position, self.rotation_head(rot_feats), self.open_head(pos_feats)[..., 0]

    # ------------------------------------------------------------------ targets

    def position_variable(self, positions: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """World positions (B, T, 3) -> the position diffusion variable, given the current gripper (B, 3)."""
        if self.config.action_space == "relative":
            return self.normalizer.normalize_offset(positions - gripper[:, None]) / 2
        return self.normalizer.normalize(positions)

    def world_positions(self, variable: torch.Tensor, gripper: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`position_variable`."""
        if self.config.action_space == "relative":
            return gripper[:, None] + self.normalizer.denormalize_offset(2 * variable)
        return self.normalizer.denormalize(variable)

    def _batch_tensors(self, batch: dict[str, Any]) -> tuple[torch.Tensor, ...]:
        missing = [k for k in ("rgb", "xyz", "proprio", "action", "instruction") if k not in batch]
        if missing:
            raise ValueError(f"batch lacks {missing}; see the batch layout in maniskill_dda.policies.base")
        rgb, xyz, proprio, action = (torch.as_tensor(batch[k]).to(self._device, self._dtype)
                                     for k in ("rgb", "xyz", "proprio", "action"))
        b = rgb.shape[0]
        if proprio.shape != (b, self.config.nhist, PROPRIO_DIM):
            raise ValueError(f"batch['proprio'] must be (B, nhist={self.config.nhist}, 8), got {tuple(proprio.shape)}")
        if action.shape != (b, self.config.traj_len, PROPRIO_DIM):
            raise ValueError(f"batch['action'] must be (B, traj_len={self.config.traj_len}, 8) in {self.config.mode} "
                             f"mode, got {tuple(action.shape)}")
        if len(batch["instruction"]) != b:
            raise ValueError(f"batch['instruction'] has {len(batch['instruction'])} strings for {b} samples")
        return rgb, xyz, proprio, action

    # ------------------------------------------------------------------ Policy API

    def compute_loss(self, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Diffusion training loss on a batch; metrics are the unweighted terms and the gripper accuracy.

        The scene is encoded once per sample and shared by ``config.noise_samples`` noise draws
        and timesteps. Uses torch's global RNG for the timesteps and noises (the training loop
        reseeds it).
        """
        rgb, xyz, proprio, action = self._batch_tensors(batch)
        cfg = self.config
        context = self.encode(rgb, xyz, proprio, list(batch["instruction"]), batch.get("image_features"))
        k = cfg.noise_samples
        gripper = proprio[:, -1, :3].repeat_interleave(k, 0)
        action_k = action.repeat_interleave(k, 0)
        pos0 = self.position_variable(action_k[..., :3], gripper)
        rot0 = quat_to_6d(action_k[..., 3:7])
        open_target = (action_k[..., 7] > 0.5).to(pos0.dtype)
        t = self.diffusion.sample_timesteps(pos0.shape[0], device=self._device)
        noisy_pos, noisy_rot, eps_pos, eps_rot = self.diffusion.add_noise(pos0, rot0, t)
        pred_pos, pred_rot, open_logit = self.denoise(noisy_pos, noisy_rot, t, context.repeat(k))
        l_pos = F.l1_loss(pred_pos, pos0 if cfg.position_prediction == "displacement" else eps_pos)
        l_rot = F.l1_loss(pred_rot, eps_rot)
        l_open = F.binary_cross_entropy_with_logits(open_logit, open_target)
        loss = cfg.loss_weight_position * l_pos + cfg.loss_weight_rotation * l_rot + cfg.loss_weight_gripper * l_open
        metrics = {"loss_position": float(l_pos.detach()), "loss_rotation": float(l_rot.detach()),
                   "loss_gripper": float(l_open.detach())}
        if context.target_logits is not None:
            l_target = self.target_loss(context, self._target_point(batch, action))
            loss = loss + cfg.target_loss_weight * l_target
            metrics["loss_target"] = float(l_target.detach())
        acc = ((open_logit > 0).to(pos0.dtype) == open_target).float().mean()
        metrics.update(loss=float(loss.detach()), gripper_accuracy=float(acc))
        return loss, metrics

    def _target_point(self, batch: dict[str, Any], action: torch.Tensor) -> torch.Tensor:
        """Where the auxiliary scores should peak (B, 3), world frame (``config.target_point``): with
        ``"referent"``, the referent's position, and the next keypose for samples without one (NaN rows:
        tasks whose instruction names no object)."""
        keypose = action[:, -1, :3]
        if self.config.target_point == "keypose":
            return keypose
        if "referent_position" not in batch:
            raise ValueError("config.target_point='referent' needs batch['referent_position'] (B, 3), the world "
                             "position of the object each instruction names: train on data that records it, or "
                             "set target_point='keypose'")
        referent = torch.as_tensor(batch["referent_position"]).to(action.device, action.dtype)
        return torch.where(torch.isnan(referent), keypose, referent)

    def target_loss(self, context: SceneContext, target: torch.Tensor) -> torch.Tensor:
        """Soft cross-entropy of the per-token target scores against ``softmax(-d / temperature)``.

        ``d`` is the distance in metres from each valid scene token to ``target`` (B, 3), the
        world position the gripper goes to next.
        """
        if context.target_logits is None:
            raise ValueError("the auxiliary target loss is off (config.target_loss_weight == 0)")
        world = self.normalizer.denormalize(context.positions)
        dist = (world - target[:, None]).norm(dim=-1)
        soft = (-dist / self.config.target_loss_temperature).masked_fill(~context.valid, float("-inf")).softmax(-1)
        log_p = context.target_logits.log_softmax(-1).masked_fill(~context.valid, 0.0)
        return -(soft * log_p).sum(-1).mean()

    @torch.no_grad()
    def sample(self, context: SceneContext, gripper: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Reverse diffusion for a batch of contexts: world positions (B, T, 3), wxyz quats (B, T, 4), open (B, T).

        DDPM with every step or DDIM with ``ddim_steps`` per the config; initial and DDPM
        noises come from torch's global RNG (``torch.manual_seed`` makes it deterministic).
        """
        b, t_len = gripper.shape[0], self.config.traj_len
        with reusing_context_keys(self):  # the scene and the instruction are the same at every step
            result = self.diffusion.sample(
                lambda p, r, t: self.denoise(p, r, t, context), (b, t_len, 3), (b, t_len, 6),
                device=self._device, dtype=self._dtype,
            )
        self.last_num_denoiser_calls = result.num_model_calls
        positions = self.world_positions(result.position, gripper)
        quats = sixd_to_quat(result.rotation)
        return positions, quats, result.last_output[2] > 0

    @torch.no_grad()
    def predict(self, batch: dict[str, Any]) -> list[Keypose | Trajectory]:
        """The next keypose (keypose mode) or trajectory (trajectory mode) per batch item, world frame, wxyz.

        ``batch`` holds ``rgb``, ``xyz``, ``proprio`` and ``instruction`` in the training layout
        (``act`` builds it with :func:`~maniskill_dda.observation.observation_to_batch`).
        """
        missing = [k for k in ("rgb", "xyz", "proprio", "instruction") if k not in batch]
        if missing:
            raise ValueError(f"batch lacks {missing}; see the batch layout in maniskill_dda.policies.base")
        rgb, xyz, proprio = (torch.as_tensor(batch[k]).to(self._device, self._dtype) for k in ("rgb", "xyz", "proprio"))
        context = self.encode(rgb, xyz, proprio, list(batch["instruction"]))
        positions, quats, is_open = self.sample(context, proprio[:, -1, :3])
        positions, quats = positions.double().cpu().numpy(), quats.double().cpu().numpy()
        is_open = is_open.cpu().numpy()
        if self.config.mode == "keypose":
            return [Keypose(p[0], q[0], bool(o[0])) for p, q, o in zip(positions, quats, is_open, strict=True)]
        return [Trajectory(p, q, o) for p, q, o in zip(positions, quats, is_open, strict=True)]
