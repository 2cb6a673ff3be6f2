"""Sensor stems: images / event stacks -> token grids of width D.

MiTaS stems (paper Sec. "Sensor Stems"):

* ``Stem2d`` (wrist camera, GelSight): three 3x3 stride-2 conv stages (conv, GroupNorm, GELU),
  then a final conv to D: 3x3 stride 1 for the wrist (128x128 -> 16x16 grid), 4x5 without padding
  for GelSight (120x160 -> 15x20 -> 12x16 grid).
* ``Stem3d`` (Evetac): three 3x3x3 stride-2 conv stages (time and space: 16x120x160 -> 2x15x20),
  then a (2, 4, 5) conv without padding collapsing time -> 12x16 grid.

Sparsh-X tokenizers (``PatchTokenizer``, ``TubeletTokenizer``): non-overlapping patches as in ViT.
All return tokens ``(B, rows*cols, D)`` in row-major grid order.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def _stage2d(cin: int, cout: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, stride=2, padding=1, bias=False),
        nn.GroupNorm(groups, cout),
        nn.GELU(),
    )


def _stage3d(cin: int, cout: int, groups: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv3d(cin, cout, 3, stride=2, padding=1, bias=False),
        nn.GroupNorm(groups, cout),
        nn.GELU(),
    )


class Stem2d(nn.Module):
    """2D CNN stem: (B, C, H, W) -> (B, N, D)."""

    def __init__(
        self,
        in_ch: int,
        widths: tuple[int, int, int],
        dim: int,
        *,
        final_kernel: tuple[int, int],
        groups: int = 8,
    ) -> None:
        super().__init__()
        c1, c2, c3 = widths
        self.stages = nn.Sequential(
            _stage2d(in_ch, c1, groups), _stage2d(c1, c2, groups), _stage2d(c2, c3, groups)
        )
        # 3x3 keeps the grid ("same" padding); 4x5 without padding shrinks 15x20 -> 12x16.
        same = final_kernel == (3, 3)
        self.proj = nn.Conv2d(c3, dim, final_kernel, padding=1 if same else 0)
        # channels-last weights and inputs run oneDNN's fast kernels (same result, another memory
        # layout); with weights in the default layout oneDNN would copy them on every call
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]  # documented, not in the stubs

    def forward(self, x: Tensor) -> Tensor:
        x = x.contiguous(memory_format=torch.channels_last)
        return self.proj(self.stages(x)).flatten(2).transpose(1, 2)


def drop_isolated_events(x: Tensor) -> Tensor:
    """Background-activity filter on event stacks (B, 1, T, H, W): a cell with events (a
    non-zero ON - OFF count) is kept only when another such cell lies in its 3 x 3 x 3
    neighbourhood of frames x rows x columns; isolated cells, as the sensor's leak and shot
    noise mostly are, become 0. Cells without events stay 0.

    The stacks are sparse (about 50 event cells of 307,200 before contact), so the neighbours
    are looked up among the event cells (:func:`_isolated_sparse`); an exported graph (ONNX)
    takes the dense box sum, which gives the same result."""
    if torch.jit.is_tracing() or torch.onnx.is_in_onnx_export():
        return _isolated_dense(x)
    return _isolated_sparse(x)


def _isolated_dense(x: Tensor) -> Tensor:
    support = (x != 0).to(x.dtype)
    for dim in (2, 3, 4):  # a separable 3 x 3 x 3 box sum
        n = support.shape[dim]
        padded = nn.functional.pad(support, [0, 0] * (4 - dim) + [1, 1])
        support = padded.narrow(dim, 0, n) + padded.narrow(dim, 1, n) + padded.narrow(dim, 2, n)
    return x * (support > 1.5).to(x.dtype)  # the cell itself counts 1


def _isolated_sparse(x: Tensor) -> Tensor:
    _, c, t_len, h_len, w_len = x.shape
    flat = x.reshape(-1)
    cells = flat.nonzero().squeeze(1)  # linear indices of the event cells, ascending
    if cells.numel() == 0:
        return x
    w, h = cells % w_len, (cells // w_len) % h_len
    t = (cells // (w_len * h_len)) % (t_len * c)  # C = 1: frames do not cross samples
    near = torch.zeros_like(cells, dtype=torch.bool)
    for dt in (-1, 0, 1):
        for dh in (-1, 0, 1):
            for dw in (-1, 0, 1):
                if dt == dh == dw == 0:
                    continue
                inside = (
                    (t + dt >= 0)
                    & (t + dt < t_len)
                    & (h + dh >= 0)
                    & (h + dh < h_len)
                    & (w + dw >= 0)
                    & (w + dw < w_len)
                )
                q = cells + (dt * h_len + dh) * w_len + dw
                at = torch.searchsorted(cells, q).clamp_(max=cells.numel() - 1)
                near |= inside & (cells[at] == q)
    kept = cells[near]
    out = torch.zeros_like(flat)
    out[kept] = flat[kept]
    return out.view_as(x)


class Stem3d(nn.Module):
    """3D CNN stem for the Evetac stack: (B, 1, T=16, H, W) -> (B, N, D)."""

    def __init__(self, widths: tuple[int, int, int], dim: int, *, groups: int = 8) -> None:
        super().__init__()
        c1, c2, c3 = widths
        self.stages = nn.Sequential(
            _stage3d(1, c1, groups), _stage3d(c1, c2, groups), _stage3d(c2, c3, groups)
        )
        # temporal kernels 3-3-3-2: after three stride-2 stages T = 2, the (2, 4, 5) conv -> T = 1
        self.proj = nn.Conv3d(c3, dim, (2, 4, 5))

    def forward(self, x: Tensor) -> Tensor:
        if torch.is_grad_enabled():
            # channels-last makes the 3D conv backward 2-3x faster on CPU (not the forward)
            x = x.contiguous(memory_format=torch.channels_last_3d)
        y = self.proj(self.stages(x))  # (B, D, 1, 12, 16)
        return y.flatten(2).transpose(1, 2)


class PatchTokenizer(nn.Module):
    """ViT patch embedding: (B, C, H, W) -> (B, (H/p)(W/p), D)."""

    def __init__(self, in_ch: int, patch: int, dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(in_ch, dim, patch, stride=patch)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).flatten(2).transpose(1, 2)


class TubeletTokenizer(nn.Module):
    """Video-ViT tubelets of 2x10x10 events to ``width``, then time folded into D.

    (B, 1, 16, 120, 160) -> (B, 8, 12, 16, width) -> concat the 8 time slices -> Linear
    -> (B, 192, D).
    """

    def __init__(self, width: int, dim: int, *, frames: int = 16, tubelet: int = 2) -> None:
        super().__init__()
        self.embed = nn.Conv3d(1, width, (tubelet, 10, 10), stride=(tubelet, 10, 10))
        self.fold = nn.Linear(width * (frames // tubelet), dim)

    def forward(self, x: Tensor) -> Tensor:
        y = self.embed(x)  # (B, w, T', 12, 16)
        b, w, t, h, ww = y.shape
        y = y.permute(0, 3, 4, 2, 1).reshape(b, h * ww, t * w)
        return self.fold(y)


def grid_tokens(module: nn.Module, shape: tuple[int, ...]) -> int:
    """Number of tokens ``module`` makes from one input of ``shape`` (runs a zero batch)."""
    with torch.no_grad():
        return int(module(torch.zeros(1, *shape)).shape[1])
