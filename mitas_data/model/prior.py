"""Conditional mean prior: a direct regression of the action chunk from the sensor tokens.

With ``ModelConfig.mean_prior`` the policy's chunk is ``mu(C) + r``: ``mu`` (this module) regresses
the chunk from the conditioning tokens C under a plain masked MSE, and the flow head models only
the residual ``r = x1 - mu(C)`` (``mu`` detached in the flow target). Why: under flow matching
alone the DiT head ignores its conditioning for its first ~1,000 steps on 64 windows
(docs/evidence/key_insertion-kicks: own vs shuffled conditioning loss 0.0860 / 0.0860 at step
250), while the same encoder with a linear readout follows the expert's first actions within 250
steps. The regression gives the encoder a clean gradient from the first step; the flow head adds
what a mean cannot (spread, several modes).

The readout is linear per sensor on its token grid average-pooled to a coarse grid (:data:`GRID`),
summed over the sensors present: what a grasp shows is where on the gel the key presses, which the
mean over all tokens averages away (measured: a readout of the token mean did not predict the
expert's yaw correction on held-out episode starts, r = -0.04, while a ridge regression on the
GelSight tokens reads the in-hand yaw with R² 0.85). Summing per-sensor terms keeps a co-trained
model's prior defined with and without Evetac. Linear on purpose: a LayerNorm + MLP on the same
features stayed at the marginal mean (r <= 0.2 at step 250).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mitas_data.model.config import TOKEN_GRIDS

#: pooled grid (rows, cols) per sensor token grid
GRID = {"wrist": (4, 4), "gelsight": (3, 4), "evetac": (3, 4)}


class MeanPrior(nn.Module):
    """mu(C) = b + sum_s W_s pool_s(C_s): tokens (B, N, D) -> (B, H, d_a), normalised units."""

    def __init__(self, sensors: tuple[str, ...], dim: int, horizon: int, action_dim: int) -> None:
        super().__init__()
        self.horizon = horizon
        self.action_dim = action_dim
        self.dim = dim
        self.readouts = nn.ModuleDict(
            {
                s: nn.Linear(GRID[s][0] * GRID[s][1] * dim, horizon * action_dim, bias=False)
                for s in sensors
            }
        )
        self.bias = nn.Parameter(torch.zeros(horizon * action_dim))

    def forward(self, cond: Tensor, sensors: tuple[str, ...]) -> Tensor:
        """``cond`` holds the grids of ``sensors`` in order, then any extra tokens (ignored)."""
        out = self.bias
        start = 0
        for s in sensors:
            rows, cols = TOKEN_GRIDS[s]
            grid = cond[:, start : start + rows * cols]  # (B, rows*cols, D)
            start += rows * cols
            x = grid.transpose(1, 2).reshape(grid.shape[0], self.dim, rows, cols)
            pooled = F.adaptive_avg_pool2d(x, GRID[s]).flatten(1)  # (B, D * cells)
            out = out + self.readouts[s](pooled)
        return out.reshape(-1, self.horizon, self.action_dim)
