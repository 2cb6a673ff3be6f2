"""Conditional flow matching: straight noise-to-action paths, masked MSE, Euler sampling.

Training (paper Sec. "Flow-matching training and inference"): x0 ~ N(0, I), x1 = normalised action
chunk, t ~ U(0, 1), x_t = t * x1 + (1 - t) * x0, target u = x1 - x0; the loss is the squared error
of the predicted velocity averaged over the real (unpadded) horizon steps and action dimensions.
Inference: K explicit Euler steps x <- x + v(x, k/K) / K, k = 0..K-1, from x0 ~ N(0, I).
With ``ModelConfig.action_power`` p < 1, x1 is the companded chunk ``compand(a, p)`` and a sample
is mapped back by ``compand(x, 1 / p)``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from mitas_data.errors import ConfigError, DataError

Velocity = Callable[[Tensor, Tensor, int], Tensor]  # (x, t (B,), step index) -> v


def flow_pair(x1: Tensor, x0: Tensor, t: Tensor) -> tuple[Tensor, Tensor]:
    """(x_t, u): the on-path state and its target velocity; t (B,) broadcast over (H, d_a)."""
    tb = t.view(-1, *([1] * (x1.dim() - 1)))
    return tb * x1 + (1 - tb) * x0, x1 - x0


def masked_mse(pred: Tensor, target: Tensor, mask: Tensor | None) -> Tensor:
    """Mean squared error over (B, H, d_a), counting only horizon steps where ``mask`` (B, H)."""
    err = (pred - target).square()
    if mask is None:
        return err.mean()
    if mask.shape != pred.shape[:2]:
        raise DataError(f"action_mask shape {tuple(mask.shape)} != {tuple(pred.shape[:2])}")
    m = mask.to(err.dtype).unsqueeze(-1)
    denom = m.sum() * pred.shape[-1]
    return (err * m).sum() / denom.clamp_min(1.0)


def compand(a: Tensor, power: float) -> Tensor:
    """sign(a) |a|^power, elementwise; its inverse is ``compand(y, 1 / power)`` (power 1: a)."""
    if power == 1.0:
        return a
    return torch.sign(a) * a.abs().pow(power)


def euler_times(steps: int, *, device: torch.device | None = None) -> Tensor:
    """The K flow times k / K, k = 0..K-1, at which the velocity is evaluated."""
    return torch.arange(steps, dtype=torch.float32, device=device) / steps


def euler_integrate(velocity: Velocity, x0: Tensor, steps: int) -> Tensor:
    """Integrate dx/dt = velocity(x, t) from t = 0 to 1 with ``steps`` Euler steps."""
    if steps < 1:
        raise ConfigError(f"must be >= 1, got {steps}", field="steps")
    x = x0
    dt = 1.0 / steps
    times = euler_times(steps, device=x0.device)
    for k in range(steps):
        t = times[k].expand(x0.shape[0])
        x = x + dt * velocity(x, t, k)
    return x
