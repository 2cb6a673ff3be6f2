"""DiT action head with AdaLN-Zero time conditioning and cross-attention to sensor tokens.

Per block (paper appendix "AdaLN-Zero time conditioning"): a SiLU + Linear on the time
embedding tau(t) gives (shift, scale, gate) for self-attention, cross-attention and the MLP;
each sublayer is ``x <- x + gate * f(LN(x) * (1 + scale) + shift)``. Self-attention runs over the
H action tokens; cross-attention takes queries from the action tokens and keys/values from the
(LayerNorm-ed) conditioning tokens C. The adaLN projections and the output layer are
zero-initialised, so every block is the identity and the velocity is 0 at initialisation.

Sizes for the paper's head (D = 256, L = 10, d_t = 128, time MLP hidden 512, H = 16, d_a = 4):
13,701,508 parameters, exactly the paper's figure.

The head offers two ways to evaluate the velocity: ``forward`` (plain reference: everything from
scratch) and ``prepare`` + ``forward_cached`` (keys/values of C and the time modulations computed
once and reused across Euler steps; each step one compiled call, see ``dit_cache``).
"""

from __future__ import annotations

import math
from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mitas_data.model.dit_cache import (
    HeadCache,
    InferenceWeights,
    blocked,
    compiled_step,
    context_keys_values,
    context_weights,
)
from mitas_data.model.fusion import Attention, Mlp, init_linear


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """AdaLN: x (B, N, D) * (1 + scale) + shift, with shift/scale (B, D) broadcast over N."""
    return x * (1 + scale.unsqueeze(1)) + shift.unsqueeze(1)


def timestep_embedding(t: Tensor, dim: int, *, scale: float = 1000.0) -> Tensor:
    """Sinusoidal embedding of flow times t (B,) in [0, 1] -> (B, dim): [cos, sin] halves."""
    half = dim // 2
    freqs = torch.exp(
        -math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half
    )
    args = (t.float() * scale)[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


class TimeEmbedder(nn.Module):
    """tau(t): sinusoid(d_t) -> Linear(d_t, hidden) -> SiLU -> Linear(hidden, d_t)."""

    def __init__(self, dim: int, hidden: int, *, scale: float) -> None:
        super().__init__()
        self.dim = dim
        self.scale = scale
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.SiLU(), nn.Linear(hidden, dim))

    def forward(self, t: Tensor) -> Tensor:
        return self.mlp(timestep_embedding(t, self.dim, scale=self.scale))


class CrossAttention(nn.Module):
    """Queries from x, keys/values from the context; ``kv`` can be computed once and reused."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def keys_values(self, ctx: Tensor) -> tuple[Tensor, Tensor]:
        """ctx (B, N, D) -> k, v (B, heads, N, D/heads)."""
        b, n, d = ctx.shape
        kv = self.kv(ctx).view(b, n, 2, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        return kv[0], kv[1]

    def forward(
        self, x: Tensor, k: Tensor, v: Tensor, capture: list[Tensor] | None = None
    ) -> Tensor:
        b, h, d = x.shape
        q = self.q(x).view(b, h, self.heads, d // self.heads).transpose(1, 2)
        if capture is None:
            y = F.scaled_dot_product_attention(q, k, v)
        else:
            w = torch.softmax((q @ k.transpose(-2, -1)) / math.sqrt(q.shape[-1]), dim=-1)
            capture.append(w.detach())  # (B, heads, H, N)
            y = w @ v
        return self.proj(y.transpose(1, 2).reshape(b, h, d))


class DiTBlock(nn.Module):
    """Self-attention, cross-attention and MLP, each AdaLN-Zero modulated by tau(t)."""

    def __init__(self, dim: int, heads: int, hidden: int, time_dim: int) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.attn = Attention(dim, heads)
        self.norm2 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.norm_ctx = nn.LayerNorm(dim)
        self.cross = CrossAttention(dim, heads)
        self.norm3 = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.mlp = Mlp(dim, hidden)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(time_dim, 9 * dim))

    def context(self, cond: Tensor) -> tuple[Tensor, Tensor]:
        """Keys and values of the conditioning tokens for this block."""
        return self.cross.keys_values(self.norm_ctx(cond))

    def forward(
        self,
        x: Tensor,
        mod: Tensor,
        kv: tuple[Tensor, Tensor],
        capture: list[Tensor] | None = None,
    ) -> Tensor:
        """x (B, H, D); mod (B or 1, 9D) = this block's adaLN output; kv from ``context``."""
        s1, c1, g1, s2, c2, g2, s3, c3, g3 = mod.chunk(9, dim=-1)
        x = x + g1.unsqueeze(1) * self.attn(modulate(self.norm1(x), s1, c1))
        x = x + g2.unsqueeze(1) * self.cross(modulate(self.norm2(x), s2, c2), *kv, capture)
        return x + g3.unsqueeze(1) * self.mlp(modulate(self.norm3(x), s3, c3))


class FinalLayer(nn.Module):
    """LN -> AdaLN (shift, scale) -> Linear(D, d_a)."""

    def __init__(self, dim: int, out: int, time_dim: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.adaLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(time_dim, 2 * dim))
        self.linear = nn.Linear(dim, out)

    def forward(self, x: Tensor, mod: Tensor) -> Tensor:
        shift, scale = mod.chunk(2, dim=-1)
        return self.linear(modulate(self.norm(x), shift, scale))


def _split_mods(mod: Tensor, parts: int) -> list[tuple[Tensor, ...]]:
    """(K, parts*D) adaLN output -> per step a tuple of ``parts`` (D,) vectors with every
    scale replaced by 1 + scale (positions 1, 4, 7)."""
    k, pd = mod.shape
    m = mod.view(k, parts, pd // parts).clone()
    m[:, 1::3] += 1.0
    return [tuple(m[i].unbind(0)) for i in range(k)]


def _zero(module: nn.Module) -> None:
    """Zero a Linear's weight and bias (AdaLN-Zero)."""
    lin = cast(nn.Linear, module)
    nn.init.zeros_(lin.weight)
    nn.init.zeros_(lin.bias)


class DiTHead(nn.Module):
    """Velocity field v(x_t, t, C): (B, H, d_a), (B,), (B, N, D) -> (B, H, d_a)."""

    def __init__(
        self,
        *,
        dim: int,
        heads: int,
        hidden: int,
        depth: int,
        horizon: int,
        action_dim: int,
        time_dim: int,
        time_hidden: int,
        time_scale: float,
    ) -> None:
        super().__init__()
        self.x_embed = nn.Linear(action_dim, dim)
        self.pos = nn.Parameter(torch.zeros(1, horizon, dim))
        self.time = TimeEmbedder(time_dim, time_hidden, scale=time_scale)
        self.cond_norm = nn.LayerNorm(dim)
        self.blocks = nn.ModuleList(DiTBlock(dim, heads, hidden, time_dim) for _ in range(depth))
        self.final = FinalLayer(dim, action_dim, time_dim)
        self.heads = heads
        # (parameter identities and versions, transposed weights): see ``inference_weights``
        self._inference: tuple[tuple[tuple[int, int], ...], InferenceWeights] | None = None
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears, N(0, 0.02) embeddings, zero adaLN projections and output layer."""
        init_linear(self)
        nn.init.normal_(self.pos, std=0.02)
        for m in self.time.mlp:
            if isinstance(m, nn.Linear):
                nn.init.normal_(m.weight, std=0.02)
        for block in self._blocks():
            _zero(block.adaLN_modulation[-1])
        _zero(self.final.adaLN_modulation[-1])
        nn.init.zeros_(self.final.linear.weight)
        nn.init.zeros_(self.final.linear.bias)

    def forward(
        self, x: Tensor, t: Tensor, cond: Tensor, capture: list[Tensor] | None = None
    ) -> Tensor:
        """Reference path: x (B, H, d_a), t (B,) in [0, 1], cond (B, N, D)."""
        tau = self.time(t)
        c = self.cond_norm(cond)
        h = self.x_embed(x) + self.pos
        for block in self._blocks():
            h = block(h, block.adaLN_modulation(tau), block.context(c), capture)
        return self.final(h, self.final.adaLN_modulation(tau))

    def integrate(self, x: Tensor, cond: Tensor, times: Tensor) -> Tensor:
        """The Euler steps x <- x + v(x, t_k) / K over ``times`` (K,) from x (B, H, d_a), with
        the step-invariant work hoisted out of the loop (the keys/values of ``cond``; the time
        modulations depend on constants only). Plain tensor ops, so a traced graph (ONNX) gets
        the same structure as ``prepare`` + ``forward_cached``; equals ``forward`` step by step
        within float rounding."""
        steps = int(times.shape[0])
        blocks = self._blocks()
        c = self.cond_norm(cond)
        kvs = [b.context(c) for b in blocks]  # each (B, heads, N, D/heads) x 2
        for k in range(steps):
            tau = self.time(times[k : k + 1])  # (1, d_t), broadcast over the batch
            h = self.x_embed(x) + self.pos  # (B, H, D)
            for block, kv in zip(blocks, kvs, strict=True):
                h = block(h, block.adaLN_modulation(tau), kv)
            x = x + self.final(h, self.final.adaLN_modulation(tau)) / steps
        return x

    def inference_weights(self) -> InferenceWeights:
        """The weights laid out for inference (:class:`InferenceWeights`; no gradient flows
        through them). Kept between calls and rebuilt whenever a parameter changes (an optimizer
        step, ``load_state_dict``, a move to another device), detected by each parameter's
        storage and version counter.

        ``Tensor._version`` is a private torch API; there is no public version counter, and
        the public alternatives (load-state-dict and optimizer-step hooks) miss in-place edits
        such as ``p.add_(...)`` under ``no_grad``, which would leave stale weights here."""
        key = tuple((p.data_ptr(), p._version) for p in self.parameters())
        if self._inference is None or self._inference[0] != key:
            blocks = self._blocks()
            hd = self.pos.shape[-1] // self.heads
            with torch.no_grad():
                layers = [
                    blocked(lin, hd)
                    for b in blocks
                    for lin in (
                        b.attn.qkv,
                        b.attn.proj,
                        b.cross.q,
                        b.cross.proj,
                        b.mlp.fc1,
                        b.mlp.fc2,
                    )
                ]
                ada = [cast(nn.Linear, b.adaLN_modulation[-1]) for b in blocks]
                weights = InferenceWeights(
                    [w for w, _ in layers],
                    [b for _, b in layers],
                    (
                        torch.cat([a.weight for a in ada]).t().contiguous(),
                        torch.cat([a.bias for a in ada]),
                    ),
                    context_weights([b.cross.kv for b in blocks], [b.norm_ctx for b in blocks], hd),
                )
            self._inference = (key, weights)
        return self._inference[1]

    def prepare(self, cond: Tensor, times: Tensor) -> HeadCache:
        """Step-invariant work for ``cond`` (B, N, D) and the Euler times ``times`` (K,)."""
        iw = self.inference_weights()
        depth, d = len(self.blocks), cond.shape[-1]
        keys, values = context_keys_values(
            self.cond_norm(cond),
            iw.ctx,
            blocks=depth,
            heads=self.heads,
            eps=self._blocks()[0].norm_ctx.eps,
        )
        tau = self.time(times)  # (K, d_t)
        steps = tau.shape[0]
        mods = torch.addmm(iw.ada[1], F.silu(tau), iw.ada[0]).view(steps, depth, 9, d)
        mods[:, :, 1::3] += 1.0  # scale -> 1 + scale
        norm = self.final.norm
        final = []
        for shift, scale1 in _split_mods(self.final.adaLN_modulation(tau), 2):
            final.append((norm.weight * scale1, torch.addcmul(shift, norm.bias, scale1)))
        return HeadCache(keys, values, mods, final, iw)

    def forward_cached(
        self, x: Tensor, step: int, cache: HeadCache, capture: list[Tensor] | None = None
    ) -> Tensor:
        """Velocity at Euler step ``step`` using ``cache`` from ``prepare`` (one call of
        :func:`~mitas_data.model.dit_cache.velocity_step`); appends the cross-attention weights
        of every block to ``capture`` when given."""
        v, attention = compiled_step()(*self.step_inputs(x, step, cache, capture is not None))
        if capture is not None:
            capture.extend(a.detach() for a in attention)
        return cast(Tensor, v)

    def step_inputs(
        self, x: Tensor, step: int, cache: HeadCache, capture: bool
    ) -> tuple[Tensor | list[Tensor] | int | float | bool, ...]:
        """The arguments of :func:`~mitas_data.model.dit_cache.velocity_step` for ``step``."""
        weight, bias = cache.final_mods[step]
        return (
            x,
            cache.block_mods[step],
            weight,
            bias,
            cache.keys,
            cache.values,
            cache.weights.weights,
            cache.weights.biases,
            self.x_embed.weight,
            self.x_embed.bias,
            self.pos,
            self.final.linear.weight,
            self.final.linear.bias,
            self.heads,
            self.final.norm.eps,
            capture,
        )

    def _blocks(self) -> list[DiTBlock]:
        return [cast(DiTBlock, b) for b in self.blocks]
