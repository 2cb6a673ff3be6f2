"""Conditional mean prior: a direct regression of the action chunk from the pooled tokens.

With ``ModelConfig.mean_prior`` the policy's chunk is ``mu(C) + r``: ``mu`` (this module) regresses
the chunk from the mean of the conditioning tokens C under a plain masked MSE, and the flow head
models only the residual ``r = x1 - mu(C)`` (``mu`` detached in the flow target). Why: under flow
matching alone the DiT head ignores its conditioning for its first ~1,000 steps on 64 windows
(docs/evidence/key_insertion-kicks: own vs shuffled conditioning loss 0.0860 / 0.0860 at step
250), while the same encoder with a mean-pooled linear readout follows the expert's first actions
within 250 steps (r = 0.83 / 0.81 / 0.63 / 0.96). The regression gives the encoder a clean
gradient from the first step; the flow head adds what a mean cannot (spread, several modes).
"""

from __future__ import annotations

from torch import Tensor, nn


class MeanPrior(nn.Module):
    """mu(C) = W mean_N(C) + b: (B, N, D) -> (B, H, d_a), in normalised action units.

    Deliberately linear on the raw token mean: measured on the 64 windows above, this readout
    follows the chunk (r = 0.57 / 0.72 / 0.60 / 0.89 at step 250) while LayerNorm + MLP on the
    same mean stayed at the marginal mean (r <= 0.2): the mean carries a large constant part
    (the position and modality embeddings) that a LayerNorm lets dominate.
    """

    def __init__(self, dim: int, horizon: int, action_dim: int) -> None:
        super().__init__()
        self.horizon = horizon
        self.action_dim = action_dim
        self.linear = nn.Linear(dim, horizon * action_dim)

    def forward(self, cond: Tensor) -> Tensor:
        out = self.linear(cond.mean(dim=1))  # (B, N, D) -> (B, H*d_a)
        return out.view(-1, self.horizon, self.action_dim)
