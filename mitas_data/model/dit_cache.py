"""Fast inference for the DiT head: the step-invariant work done once, one Euler step as one
TorchScript call.

``DiTHead.prepare`` fills a :class:`HeadCache` once per observation: the keys and values of the
conditioning tokens for every block (one matmul for all blocks, each block's context LayerNorm
affine folded into its key/value projection) and the AdaLN vectors of every Euler step (one
matmul for all blocks and steps). ``DiTHead.forward_cached`` then runs :func:`velocity_step`,
the reference computation rearranged for batch-1 CPU latency:

* rows: the action tokens of the whole batch as (B*H, D), AdaLN fused into LayerNorm's affine;
* blocked weights: every linear layer's output columns split into head_dim-wide blocks, each
  block's (in, head_dim) matrix contiguous (:func:`blocked`). A batched matmul streams such
  blocks faster than one GEMM reads an (in, out) matrix at 16 rows (a 256 -> 1024 layer on the
  2-core development CPU: 73 us against 136 us for ``addmm``), and its output comes out already
  split per attention head;
* the residual stream updated in place through a (B*H, heads, head_dim) view;
* cross-attention as two batched matmuls and a softmax on pre-transposed, pre-scaled keys (the
  weights are at hand for attention capture at no extra cost).

:func:`velocity_step` is plain Python that TorchScript compiles (:func:`compiled_step`), which
removes the interpreter's per-operation overhead: ~50 tensor operations per block and Euler step,
about 10 ms of the paper head's 10 steps on that CPU (2 threads, quiet), and 20 ms of a whole
V+G+E plan with 1 thread under load ~3.4 (397 against 417 ms eager, same process, interleaved),
so TorchScript stays although it is deprecated.
Where TorchScript is unavailable the same function runs eagerly.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn


@dataclass(frozen=True)
class InferenceWeights:
    """The head's weights laid out for :func:`velocity_step` (kept between calls).

    ``weights``/``biases``: per block its six linear layers in :func:`blocked` form, in the order
    self-attention qkv and output, cross-attention query and output, MLP fc1 and fc2.
    ``ada``: every block's AdaLN projection stacked for one ``addmm``: (weight (d_t, blocks*9D),
    bias (blocks*9D,)). ``ctx``: every block's context LayerNorm affine and key/value projection
    folded into one projection of the normalised context: (weight (2*blocks*D, D), bias
    (2*blocks*D, 1)), rows ordered keys of every block, then values of every block, keys
    pre-scaled by 1/sqrt(head_dim).
    """

    weights: list[Tensor]
    biases: list[Tensor]
    ada: tuple[Tensor, Tensor]
    ctx: tuple[Tensor, Tensor]


@dataclass(frozen=True)
class HeadCache:
    """Step-invariant work for one batch of observations.

    ``keys``: per block the conditioning tokens' keys, transposed and pre-scaled by
    1/sqrt(head_dim): (B*heads, head_dim, N). ``values``: per block (B*heads, N, head_dim).
    ``block_mods``: (K, blocks, 9, D): per Euler step and block the nine AdaLN vectors in the
    order (shift, 1 + scale, gate) x (self-attention, cross-attention, MLP); the time is shared by
    the whole batch, so one vector serves every sample. ``final_mods``: per Euler step the final
    LayerNorm's affine folded with its AdaLN: (weight * (1 + scale), bias * (1 + scale) + shift),
    each (D,). ``weights``: the :class:`InferenceWeights` it was made with.
    """

    keys: list[Tensor]
    values: list[Tensor]
    block_mods: Tensor
    final_mods: list[tuple[Tensor, Tensor]]
    weights: InferenceWeights


def blocked(lin: nn.Linear, width: int) -> tuple[Tensor, Tensor]:
    """``lin`` as (weight (blocks, in, width), bias (blocks, 1, width)) with its output columns
    in blocks of ``width`` (one block of all columns where ``width`` does not divide them)."""
    w = lin.weight.detach()  # (out, in)
    out, inp = w.shape
    if out % width:
        width = out
    blocks = out // width
    wb = w.t().reshape(inp, blocks, width).permute(1, 0, 2).contiguous()
    return wb, lin.bias.detach().reshape(blocks, 1, width).clone()


def context_weights(
    kv: list[nn.Linear], norms: list[nn.LayerNorm], head_dim: int
) -> tuple[Tensor, Tensor]:
    """Fold each block's context LayerNorm affine (gamma, beta) into its key/value projection
    (W, b): kv = n(c) (W * gamma)^T + (W beta + b), n = LayerNorm without affine."""
    scale = 1.0 / math.sqrt(head_dim)
    keys: list[Tensor] = []
    values: list[Tensor] = []
    key_bias: list[Tensor] = []
    value_bias: list[Tensor] = []
    for lin, norm in zip(kv, norms, strict=True):
        w = lin.weight * norm.weight
        b = torch.addmv(lin.bias, lin.weight, norm.bias)
        d = w.shape[0] // 2
        keys.append(w[:d] * scale)
        key_bias.append(b[:d] * scale)
        values.append(w[d:])
        value_bias.append(b[d:])
    return torch.cat(keys + values), torch.cat(key_bias + value_bias).unsqueeze(1)


def context_keys_values(
    ctx: Tensor, weights: tuple[Tensor, Tensor], *, blocks: int, heads: int, eps: float
) -> tuple[list[Tensor], list[Tensor]]:
    """Per block the keys (B*heads, hd, N) and values (B*heads, N, hd) of ``ctx`` (B, N, D)
    with the folded projection ``weights`` from :func:`context_weights`."""
    b, n, d = ctx.shape
    hd = d // heads
    c = F.layer_norm(ctx, (d,), None, None, eps)
    kvt = torch.matmul(weights[0], c.transpose(1, 2)).add_(weights[1])  # (B, 2*L*D, N)
    kvt = kvt.view(b, 2, blocks, heads, hd, n).permute(1, 2, 0, 3, 4, 5)  # (2, L, B, nh, hd, N)
    if b > 1:
        kvt = kvt.contiguous()
    keys = [kvt[0, i].reshape(b * heads, hd, n) for i in range(blocks)]
    values = [
        kvt[1, i].reshape(b * heads, hd, n).transpose(1, 2).contiguous() for i in range(blocks)
    ]
    return keys, values


def _linear(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """x (M, in) with a :func:`blocked` layer -> (blocks, M, width)."""
    return torch.baddbmm(bias, x.expand(weight.shape[0], x.shape[0], x.shape[1]), weight)


def velocity_step(
    x: Tensor,
    mods: Tensor,
    final_weight: Tensor,
    final_bias: Tensor,
    keys: list[Tensor],
    values: list[Tensor],
    weights: list[Tensor],
    biases: list[Tensor],
    embed_weight: Tensor,
    embed_bias: Tensor,
    pos: Tensor,
    out_weight: Tensor,
    out_bias: Tensor,
    heads: int,
    final_eps: float,
    capture: bool,
) -> tuple[Tensor, list[Tensor]]:
    """One evaluation of the velocity: x (B, H, d_a) -> (B, H, d_a), and when ``capture`` the
    cross-attention weights of every block (B, heads, H, N).

    ``mods``: this step's (blocks, 9, D) AdaLN vectors; ``final_weight``/``final_bias``: this
    step's folded final LayerNorm affine; ``keys``/``values``/``weights``/``biases``: from
    :class:`HeadCache`; the rest are the head's own parameters.
    """
    b, n = x.shape[0], x.shape[1]
    d = pos.shape[-1]
    hd, m = d // heads, b * n
    h = torch.addmm(embed_bias, x.reshape(m, -1), embed_weight.t())
    h = (h.view(b, n, d) + pos).view(m, d)  # (B*H, D)
    hb = h.view(m, heads, hd)  # the residual by output block
    attention: list[Tensor] = []
    for i in range(len(keys)):
        md = mods[i].view(9, heads, hd)
        ws = weights[6 * i : 6 * i + 6]
        bs = biases[6 * i : 6 * i + 6]
        # self-attention over the H action tokens of each sample
        y = F.layer_norm(h, [d], md[1].reshape(d), md[0].reshape(d), 1e-6)
        qkv = _linear(y, ws[0], bs[0]).view(3, heads, b, n, hd).transpose(1, 2)
        a = F.scaled_dot_product_attention(qkv[0], qkv[1], qkv[2])  # (B, heads, H, hd)
        hb.addcmul_(md[2], _linear(a.transpose(1, 2).reshape(m, d), ws[1], bs[1]).transpose(0, 1))
        # cross-attention to the conditioning tokens (keys pre-scaled)
        y = F.layer_norm(h, [d], md[4].reshape(d), md[3].reshape(d), 1e-6)
        q = _linear(y, ws[2], bs[2]).view(heads, b, n, hd).transpose(0, 1).reshape(b * heads, n, hd)
        att = torch.softmax(torch.bmm(q, keys[i]), dim=-1)  # (B*heads, H, N)
        if capture:
            attention.append(att.view(b, heads, n, -1))
        a = torch.bmm(att, values[i]).view(b, heads, n, hd)
        hb.addcmul_(md[5], _linear(a.transpose(1, 2).reshape(m, d), ws[3], bs[3]).transpose(0, 1))
        # MLP
        y = F.layer_norm(h, [d], md[7].reshape(d), md[6].reshape(d), 1e-6)
        f = F.gelu(_linear(y, ws[4], bs[4]).transpose(0, 1).reshape(m, -1))
        hb.addcmul_(md[8], _linear(f, ws[5], bs[5]).transpose(0, 1))
    y = F.layer_norm(h, [d], final_weight, final_bias, final_eps)
    return torch.addmm(out_bias, y, out_weight.t()).view(b, n, -1), attention


@cache
def compiled_step() -> Callable[..., Any]:
    """:func:`velocity_step` compiled by TorchScript once per process (the function itself
    where TorchScript is unavailable). TorchScript is deprecated in favour of ``torch.compile``,
    which needs a C++ toolchain at run time and tens of seconds per process; this needs
    neither."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            return torch.jit.script(velocity_step)  # type: ignore[no-any-return]
    except (AttributeError, RuntimeError):  # a torch without TorchScript, or it refused
        return velocity_step
