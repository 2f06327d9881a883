"""Attention building blocks: 3D relative (rotary) or absolute attention, FFN, AdaLN, stacks.

Tokens are (B, N, C) tensors, optionally with xyz positions (B, N, 3) normalised to [-1, 1].

``attention="relative"``: the rotary encoding of :mod:`maniskill_dda.nn.rotary` is applied
to every head's queries and keys (the head dimension is split into x, y, z blocks), so the
attention weights depend only on relative positions ``p_q - p_k`` (translation invariant).
``attention="absolute"``: no rotary; a 3D absolute position embedding (sinusoidal or
learned) is added to the tokens that feed the query and key projections (values stay
content only), the "w/o relative attention" ablation of 3D Diffuser Actor.

``position_values=True`` (either kind) adds where each head looks to the attention output:
``Linear(concat_h(sum_k a_hk p_k - p_q))``, the linear case of Point Transformer's
``v_k + phi(p_k - p_q)``. Rotary attention puts positions into the weights only, so without
this term a query learns *that* it matches a key but not *where* the key is relative to it;
with it, a head that attends to one object hands over the displacement to that object. The
term depends on positions only through ``p_k - p_q`` (translation invariant) and costs three
extra value channels per head.
Token sets without positions (language) pass ``None`` and get plain content attention in
either mode. ``attention="none"`` builds content-only layers (no rotary, no absolute
embedding), for stacks that never see positions.

Layers are pre-norm residual blocks. Each can be conditioned through adaptive LayerNorm
(:class:`AdaLN`): ``x * (1 + scale) + shift`` with ``(scale, shift)`` from
``SiLU -> Linear(C, 2C)`` of the conditioning vector, zero-initialised so that a new layer
starts unmodulated. Padding masks follow PyTorch's convention: ``True`` marks a padded key
that must be ignored (a row with every key masked yields NaN, as in PyTorch); a float mask
is an additive per-key bias on the attention logits.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Literal

import torch
import torch.nn.functional as F
from torch import nn

from maniskill_dda.nn.rotary import DEFAULT_POSITION_SCALE, RotaryPositionEncoding3D, apply_rotary

__all__ = [
    "AttentionKind",
    "AbsolutePositionKind",
    "AdaLN",
    "FeedForward",
    "AbsolutePositionEmbedding3D",
    "MultiheadAttention3D",
    "SelfAttentionLayer",
    "CrossAttentionLayer",
    "AttentionStack",
    "reusing_context_keys",
    "sinusoidal_embedding",
]

AttentionKind = Literal["relative", "absolute", "none"]
AbsolutePositionKind = Literal["sinusoidal", "learned"]


class AdaLN(nn.Module):
    """Adaptive LayerNorm modulation: ``x * (1 + scale) + shift``, (scale, shift) = Linear(SiLU(cond)).

    The linear layer is zero-initialised, so the module is the identity until trained.
    ``cond`` is (B, cond_dim) (broadcast over tokens) or (B, N, cond_dim) (per token);
    ``cond=None`` returns ``x`` unchanged. Apply it to an already normalised ``x``.
    """

    def __init__(self, dim: int, cond_dim: int | None = None) -> None:
        super().__init__()
        self.act = nn.SiLU()
        self.linear = nn.Linear(cond_dim or dim, 2 * dim)
        nn.init.zeros_(self.linear.weight)
        nn.init.zeros_(self.linear.bias)

    def forward(self, x: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        """Modulate tokens ``x`` (B, N, C) with ``cond``."""
        if cond is None:
            return x
        scale, shift = self.linear(self.act(cond)).chunk(2, dim=-1)
        if cond.dim() == x.dim() - 1:
            scale, shift = scale.unsqueeze(-2), shift.unsqueeze(-2)
        return x * (1 + scale) + shift


class FeedForward(nn.Module):
    """Position-wise MLP: Linear(C, hidden) -> GELU -> Dropout -> Linear(hidden, C) -> Dropout."""

    def __init__(self, dim: int, hidden_dim: int | None = None, dropout: float = 0.0) -> None:
        super().__init__()
        hidden_dim = hidden_dim or 4 * dim
        self.net = nn.Sequential(
            nn.Linear(dim, hidden_dim), nn.GELU(), nn.Dropout(dropout), nn.Linear(hidden_dim, dim), nn.Dropout(dropout)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Apply the MLP to every token of ``x`` (..., C)."""
        return self.net(x)


class AbsolutePositionEmbedding3D(nn.Module):
    """Absolute embedding (..., dim) of xyz positions (..., 3), added to tokens by the absolute variant.

    ``kind="sinusoidal"``: per axis ``dim / 3`` channels, ``[sin(a_i), cos(a_i)]`` with
    ``a_i = position_scale * coordinate * base ** (-2 i / (dim / 3))`` (needs ``dim % 6 == 0``).
    ``kind="learned"``: an MLP Linear(3, dim) -> ReLU -> Linear(dim, dim) of the coordinates.
    """

    def __init__(
        self,
        dim: int,
        kind: AbsolutePositionKind = "sinusoidal",
        base: float = 10000.0,
        position_scale: float = DEFAULT_POSITION_SCALE,
    ) -> None:
        super().__init__()
        self.kind = kind
        if kind == "sinusoidal":
            # The rotary module computes exactly the angles needed.
            self.angles = RotaryPositionEncoding3D(dim, base=base, position_scale=position_scale)
        elif kind == "learned":
            self.mlp = nn.Sequential(nn.Linear(3, dim), nn.ReLU(), nn.Linear(dim, dim))
        else:
            raise ValueError(f"unknown absolute position embedding kind {kind!r}")

    def forward(self, positions: torch.Tensor) -> torch.Tensor:
        """Embed positions (..., 3)."""
        if self.kind == "learned":
            return self.mlp(positions)
        ang = self.angles.angles(positions).unflatten(-1, (3, -1))  # (..., 3, d/2)
        return torch.cat([ang.sin(), ang.cos()], dim=-1).flatten(-2)


class MultiheadAttention3D(nn.Module):
    """Multi-head attention with optional 3D rotary encoding of queries and keys.

    Args:
        dim: token dimension C (queries, keys and values all have C channels).
        num_heads: number of heads; must divide ``dim``.
        rotary: apply the 3D rotary encoding per head when positions are given; then the head
            dimension must split into 3 even per-axis blocks (``(dim // num_heads) % 6 == 0``).
        dropout: attention-weight dropout (training only).
        position_scale: rotary position scale (see :mod:`maniskill_dda.nn.rotary`).
        position_values: add ``Linear(concat_h(sum_k a_hk p_k - p_q))`` to the output when
            positions are given (see the module docstring); zero-initialised.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        rotary: bool = True,
        dropout: float = 0.0,
        position_scale: float = DEFAULT_POSITION_SCALE,
        position_values: bool = False,
    ) -> None:
        super().__init__()
        if dim % num_heads != 0:
            raise ValueError(f"num_heads={num_heads} must divide dim={dim}")
        self.dim, self.num_heads, self.head_dim = dim, num_heads, dim // num_heads
        if rotary and self.head_dim % 6 != 0:
            raise ValueError(
                f"relative attention needs a head dim split into 3 even per-axis blocks (head_dim % 6 == 0); "
                f"dim={dim}, num_heads={num_heads} give head_dim={self.head_dim}"
            )
        self.rope = RotaryPositionEncoding3D(self.head_dim, position_scale=position_scale) if rotary else None
        self.dropout = dropout
        self.q_proj = nn.Linear(dim, dim)
        self.k_proj = nn.Linear(dim, dim)
        self.v_proj = nn.Linear(dim, dim)
        self.out_proj = nn.Linear(dim, dim)
        self.position_proj: nn.Linear | None = None
        if position_values:
            self.position_proj = nn.Linear(3 * num_heads, dim)
            nn.init.zeros_(self.position_proj.weight)
            nn.init.zeros_(self.position_proj.bias)

    def _heads(self, x: torch.Tensor) -> torch.Tensor:
        return x.unflatten(-1, (self.num_heads, self.head_dim)).transpose(1, 2)  # (B, H, N, dh)

    def project_keys(
        self, key: torch.Tensor, value: torch.Tensor | None = None, key_pos: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The query-independent half of :meth:`forward`: keys (rotary applied) and values, (B, H, Nk, dh)."""
        value = key if value is None else value
        k, v = self._heads(self.k_proj(key)), self._heads(self.v_proj(value))
        if self.position_proj is not None and key_pos is not None:
            # The attention-weighted key position of every head comes out of the same softmax as
            # the values: append p_k to each head's values (SDPA allows a wider value dim).
            kp = key_pos.to(v.dtype)[:, None].expand(-1, self.num_heads, -1, -1)
            v = torch.cat([v, kp], dim=-1)
        if self.rope is not None and key_pos is not None:
            cos_k, sin_k = self.rope(key_pos)
            k = apply_rotary(k, cos_k.unsqueeze(1).to(k.dtype), sin_k.unsqueeze(1).to(k.dtype))
        return k, v

    def forward(
        self,
        query: torch.Tensor,
        key: torch.Tensor,
        value: torch.Tensor | None = None,
        query_pos: torch.Tensor | None = None,
        key_pos: torch.Tensor | None = None,
        key_padding_mask: torch.Tensor | None = None,
        projected: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> torch.Tensor:
        """Attend from ``query`` (B, Nq, C) to ``key``/``value`` (B, Nk, C); returns (B, Nq, C).

        ``query_pos``/``key_pos`` (B, N, 3) are used by the rotary encoding (both or neither);
        ``key_padding_mask`` (B, Nk) is True at keys to ignore; a float tensor instead is added to
        every head's attention logits (``-inf`` ignores a key), e.g. a learned per-key score.
        ``projected`` is :meth:`project_keys` of the same ``key``, ``value`` and ``key_pos``,
        computed once for several queries (``key`` and ``value`` are then not read).
        """
        if (query_pos is None) != (key_pos is None) and (self.rope is not None or self.position_proj is not None):
            raise ValueError("relative attention needs positions for both queries and keys, or for neither")
        k, v = projected if projected is not None else self.project_keys(key, value, key_pos)
        with_positions = self.position_proj is not None and key_pos is not None
        q = self._heads(self.q_proj(query))
        if self.rope is not None and query_pos is not None:
            cos_q, sin_q = self.rope(query_pos)
            q = apply_rotary(q, cos_q.unsqueeze(1).to(q.dtype), sin_q.unsqueeze(1).to(q.dtype))
        attn_mask = None
        if key_padding_mask is not None and key_padding_mask.dtype == torch.bool:
            attn_mask = ~key_padding_mask[:, None, None, :]
        elif key_padding_mask is not None:  # a float mask is an additive per-key bias (-inf = ignore)
            attn_mask = key_padding_mask.to(q.dtype)[:, None, None, :]
        out = F.scaled_dot_product_attention(
            q, k, v, attn_mask=attn_mask, dropout_p=self.dropout if self.training else 0.0
        )
        if not with_positions:
            return self.out_proj(out.transpose(1, 2).flatten(-2))
        seen = out[..., -3:] - query_pos.to(out.dtype)[:, None]  # (B, H, Nq, 3): where each head looks
        content = self.out_proj(out[..., :-3].transpose(1, 2).flatten(-2))
        return content + self.position_proj(seen.transpose(1, 2).flatten(-2))


class _Layer(nn.Module):
    """Shared parts of the attention layers: attention module, norms, AdaLN, FFN, absolute embedding."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        attention: AttentionKind = "relative",
        ffn: bool = True,
        ffn_dim: int | None = None,
        adaln: bool = False,
        cond_dim: int | None = None,
        dropout: float = 0.0,
        position_scale: float = DEFAULT_POSITION_SCALE,
        absolute_kind: AbsolutePositionKind = "sinusoidal",
        position_values: bool = False,
    ) -> None:
        super().__init__()
        if attention not in ("relative", "absolute", "none"):
            raise ValueError(f"attention must be 'relative', 'absolute' or 'none', got {attention!r}")
        self.attention = attention
        self.attn = MultiheadAttention3D(
            dim, num_heads, rotary=attention == "relative", dropout=dropout, position_scale=position_scale,
            position_values=position_values,
        )
        self.abs_pos = (
            AbsolutePositionEmbedding3D(dim, kind=absolute_kind, position_scale=position_scale)
            if attention == "absolute"
            else None
        )
        self.norm_attn = nn.LayerNorm(dim)
        self.ada_attn = AdaLN(dim, cond_dim) if adaln else None
        self.drop = nn.Dropout(dropout)
        self.ffn = FeedForward(dim, ffn_dim, dropout) if ffn else None
        self.norm_ffn = nn.LayerNorm(dim) if ffn else None
        self.ada_ffn = AdaLN(dim, cond_dim) if ffn and adaln else None

    @staticmethod
    def _modulate(x: torch.Tensor, norm: nn.LayerNorm, ada: AdaLN | None, cond: torch.Tensor | None) -> torch.Tensor:
        h = norm(x)
        return ada(h, cond) if ada is not None else h

    def _with_abs_pos(self, x: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
        if self.abs_pos is None or pos is None:
            return x
        return x + self.abs_pos(pos).to(x.dtype)

    def _ffn_block(self, x: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
        if self.ffn is None:
            return x
        return x + self.ffn(self._modulate(x, self.norm_ffn, self.ada_ffn, cond))


class SelfAttentionLayer(_Layer):
    """Pre-norm self-attention (+ optional FFN) over a token set, relative or absolute, AdaLN-conditioned.

    Args:
        dim: token dimension C.
        num_heads: attention heads (must divide C; relative needs ``(C // heads) % 6 == 0``).
        attention: ``"relative"`` (3D rotary) or ``"absolute"`` (position embedding added).
        ffn: add a feed-forward block after the attention.
        ffn_dim: FFN hidden size (default 4 C).
        adaln: condition both blocks with :class:`AdaLN` (then ``cond`` may be passed to forward).
        cond_dim: conditioning vector size (default C).
        dropout: dropout on attention weights and residual branches.
        position_scale: coordinate multiplier for rotary or sinusoidal encodings.
        absolute_kind: ``"sinusoidal"`` or ``"learned"`` embedding for the absolute variant.
        position_values: add the attention-weighted relative key position to the output.
    """

    def forward(
        self,
        x: torch.Tensor,
        pos: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Update tokens ``x`` (B, N, C) at positions ``pos`` (B, N, 3); ``padding_mask`` (B, N) True = pad."""
        h = self._modulate(x, self.norm_attn, self.ada_attn, cond)
        qk = self._with_abs_pos(h, pos)
        x = x + self.drop(self.attn(qk, qk, h, query_pos=pos, key_pos=pos, key_padding_mask=padding_mask))
        return self._ffn_block(x, cond)


class CrossAttentionLayer(_Layer):
    """Pre-norm cross-attention from query tokens to context tokens (+ optional FFN), AdaLN-conditioned.

    Same arguments as :class:`SelfAttentionLayer`. The context is layer-normalised (without
    modulation) before the key/value projections.
    """

    def __init__(self, dim: int, num_heads: int, *args, **kwargs) -> None:
        super().__init__(dim, num_heads, *args, **kwargs)
        self.norm_context = nn.LayerNorm(dim)
        self.reuse_context = False  # set by `reusing_context_keys`
        self._memo: tuple[torch.Tensor, torch.Tensor | None, tuple[torch.Tensor, torch.Tensor]] | None = None

    def _context_keys(self, context: torch.Tensor, context_pos: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
        memo = self._memo
        if memo is not None and memo[0] is context and memo[1] is context_pos:
            return memo[2]
        c = self.norm_context(context)
        projected = self.attn.project_keys(self._with_abs_pos(c, context_pos), c, context_pos)
        if self.reuse_context and not torch.is_grad_enabled():
            # holding the tensors themselves makes the identity test above safe: they cannot be freed
            # and their ids reused while the memo lives
            self._memo = (context, context_pos, projected)
        return projected

    def forward(
        self,
        x: torch.Tensor,
        context: torch.Tensor,
        pos: torch.Tensor | None = None,
        context_pos: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        context_padding_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Update ``x`` (B, Nq, C) at ``pos`` by attending to ``context`` (B, Nk, C) at ``context_pos``.

        ``context_padding_mask`` (B, Nk) is True at context tokens to ignore. Pass no positions
        (both None) for position-free context such as language tokens.
        """
        h = self._modulate(x, self.norm_attn, self.ada_attn, cond)
        out = self.attn(self._with_abs_pos(h, pos), context, query_pos=pos, key_pos=context_pos,
                        key_padding_mask=context_padding_mask, projected=self._context_keys(context, context_pos))
        x = x + self.drop(out)
        return self._ffn_block(x, cond)


class AttentionStack(nn.Module):
    """``num_layers`` identical self- or cross-attention layers applied in sequence.

    ``kind="self"`` stacks :class:`SelfAttentionLayer`, ``kind="cross"`` stacks
    :class:`CrossAttentionLayer`; the remaining keyword arguments go to every layer.
    """

    def __init__(
        self, num_layers: int, dim: int, num_heads: int, kind: Literal["self", "cross"] = "self", **layer_kwargs: object
    ) -> None:
        super().__init__()
        if kind not in ("self", "cross"):
            raise ValueError(f"kind must be 'self' or 'cross', got {kind!r}")
        self.kind = kind
        cls = SelfAttentionLayer if kind == "self" else CrossAttentionLayer
        self.layers = nn.ModuleList(cls(dim, num_heads, **layer_kwargs) for _ in range(num_layers))

    def __len__(self) -> int:
        """Number of layers."""
        return len(self.layers)

    def forward(
        self,
        x: torch.Tensor,
        pos: torch.Tensor | None = None,
        cond: torch.Tensor | None = None,
        context: torch.Tensor | None = None,
        context_pos: torch.Tensor | None = None,
        padding_mask: torch.Tensor | None = None,
        return_intermediate: bool = False,
    ) -> torch.Tensor | list[torch.Tensor]:
        """Run every layer on ``x`` (B, N, C).

        For a self stack ``padding_mask`` masks ``x``'s own tokens; for a cross stack ``context``
        is required and ``padding_mask`` masks the context. With ``return_intermediate`` the
        output of every layer is returned as a list (the last item is the final output).
        """
        outs = []
        for layer in self.layers:
            if self.kind == "self":
                x = layer(x, pos=pos, cond=cond, padding_mask=padding_mask)
            else:
                if context is None:
                    raise ValueError("a cross-attention stack needs a context")
                x = layer(x, context, pos=pos, context_pos=context_pos, cond=cond, context_padding_mask=padding_mask)
            outs.append(x)
        return outs if return_intermediate else x


@contextmanager
def reusing_context_keys(module: nn.Module) -> Iterator[None]:
    """Within the block, every :class:`CrossAttentionLayer` of ``module`` projects a context once.

    For reverse diffusion: the denoiser runs many times on one fixed scene and instruction, and
    a cross-attention's keys and values depend on the context alone (it is layer-normalised
    without the timestep's modulation). A layer keeps the last projection, for the very same
    context tensor objects, while gradients are off; the outputs are bit-identical to computing
    it at every call. The memos are dropped on leaving the block.
    """
    layers = [m for m in module.modules() if isinstance(m, CrossAttentionLayer)]
    for layer in layers:
        layer.reuse_context, layer._memo = True, None
    try:
        yield
    finally:
        for layer in layers:
            layer.reuse_context, layer._memo = False, None


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Standard 1D sinusoidal embedding (..., dim) of scalars ``t`` (diffusion steps, token indices)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    ang = t.float()[..., None] * freqs
    emb = torch.cat([ang.sin(), ang.cos()], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb
