from __future__ import annotations

import pytest
import torch

from mitas_data.errors import ConfigError, DataError
from mitas_data.model.flow import euler_integrate, euler_times, flow_pair, masked_mse


def test_euler_constant_velocity_is_exact() -> None:
    g = torch.Generator().manual_seed(0)
    x0 = torch.randn(3, 16, 4, generator=g)
    v = torch.randn(3, 16, 4, generator=g)
    for steps in (1, 4, 10):
        x1 = euler_integrate(lambda x, t, k: v, x0, steps)
        assert torch.allclose(x1, x0 + v, atol=1e-6)


def test_euler_evaluates_at_k_over_steps() -> None:
    seen: list[float] = []

    def vel(x: torch.Tensor, t: torch.Tensor, k: int) -> torch.Tensor:
        seen.append(float(t[0]))
        assert t.shape == (2,)
        return torch.zeros_like(x)

    euler_integrate(vel, torch.zeros(2, 16, 4), 4)
    assert seen == [0.0, 0.25, 0.5, 0.75]
    assert torch.equal(euler_times(4), torch.tensor([0.0, 0.25, 0.5, 0.75]))
    with pytest.raises(ConfigError):
        euler_integrate(vel, torch.zeros(2, 16, 4), 0)


def test_flow_pair_endpoints_and_target() -> None:
    x1, x0 = torch.randn(2, 16, 4), torch.randn(2, 16, 4)
    xt, u = flow_pair(x1, x0, torch.tensor([0.0, 1.0]))
    assert torch.allclose(xt[0], x0[0]) and torch.allclose(xt[1], x1[1])
    assert torch.allclose(u, x1 - x0)
    xt, _ = flow_pair(x1, x0, torch.tensor([0.25, 0.25]))
    assert torch.allclose(xt, 0.25 * x1 + 0.75 * x0)


def test_masked_mse_ignores_padding() -> None:
    pred = torch.zeros(2, 16, 4)
    target = torch.ones(2, 16, 4)
    mask = torch.ones(2, 16, dtype=torch.bool)
    mask[1, 8:] = False
    target[1, 8:] = 100.0  # padded steps carry garbage
    assert masked_mse(pred, target, mask).item() == pytest.approx(1.0)
    assert masked_mse(pred, target, None).item() > 1.0
    with pytest.raises(DataError):
        masked_mse(pred, target, mask[:, :8])
