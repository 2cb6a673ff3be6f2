from __future__ import annotations

from typing import cast

import torch

from mitas_data.model import build_model, preset
from mitas_data.model.dit import DiTBlock, DiTHead, modulate, timestep_embedding
from mitas_data.model.dit_cache import compiled_step, velocity_step
from mitas_data.model.flow import euler_times


def _head() -> DiTHead:
    return DiTHead(
        dim=32,
        heads=4,
        hidden=64,
        depth=2,
        horizon=16,
        action_dim=4,
        time_dim=16,
        time_hidden=32,
        time_scale=1000.0,
    )


def _perturbed(seed: int) -> tuple[DiTHead, torch.Generator]:
    """A head with random non-zero weights everywhere (the zero-initialised layers too), and the
    generator that drew them."""
    head = _head()
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in head.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.1)
    return head, g


def test_adaln_zero_block_is_identity_at_init() -> None:
    head = _head()
    block = head.blocks[0]
    assert isinstance(block, DiTBlock)
    x = torch.randn(3, 16, 32)
    cond = torch.randn(3, 20, 32)
    tau = head.time(torch.rand(3))
    out = block(x, block.adaLN_modulation(tau), block.context(cond))
    assert torch.equal(out, x)
    # and it is not the identity once the adaLN projection is non-zero
    torch.nn.init.normal_(cast(torch.nn.Linear, block.adaLN_modulation[-1]).weight)
    out = block(x, block.adaLN_modulation(tau), block.context(cond))
    assert not torch.allclose(out, x)


def test_head_outputs_zero_velocity_at_init() -> None:
    head = _head()
    v = head(torch.randn(2, 16, 4), torch.rand(2), torch.randn(2, 7, 32))
    assert v.shape == (2, 16, 4)
    assert torch.count_nonzero(v) == 0


def test_modulate_and_time_embedding() -> None:
    x = torch.randn(2, 5, 8)
    shift, scale = torch.randn(2, 8), torch.randn(2, 8)
    ref = x * (1 + scale[:, None]) + shift[:, None]
    assert torch.allclose(modulate(x, shift, scale), ref)
    e = timestep_embedding(torch.tensor([0.0, 0.5]), 128)
    assert e.shape == (2, 128)
    assert torch.allclose(e[0, :64], torch.ones(64)) and torch.allclose(e[0, 64:], torch.zeros(64))
    assert not torch.allclose(e[0], e[1])


def test_cached_head_equals_reference_per_step() -> None:
    head, g = _perturbed(0)
    with torch.no_grad():
        cond = torch.randn(2, 9, 32, generator=g)
        x = torch.randn(2, 16, 4, generator=g)
        times = euler_times(5)
        cache = head.prepare(cond, times)
        for k in range(5):
            ref = head(x, times[k].expand(2), cond)
            assert torch.allclose(head.forward_cached(x, k, cache), ref, atol=1e-5)


def test_cached_head_follows_weight_changes() -> None:
    """The transposed weights kept between calls are rebuilt after an optimizer step and after
    ``load_state_dict``: the cached path keeps equal to the reference."""
    torch.manual_seed(0)
    head, g = _perturbed(1)
    cond = torch.randn(1, 9, 32, generator=g)
    x = torch.randn(1, 16, 4, generator=g)
    times = euler_times(3)

    def agree() -> bool:
        with torch.no_grad():
            cache = head.prepare(cond, times)
            ref = head(x, times[1].expand(1), cond)
            return torch.allclose(head.forward_cached(x, 1, cache), ref, rtol=1e-4, atol=1e-5)

    assert agree()
    opt = torch.optim.SGD(head.parameters(), lr=0.05)
    head(x, times[:1], cond).square().sum().backward()
    opt.step()
    assert agree()
    other, _ = _perturbed(2)
    head.load_state_dict(other.state_dict())
    assert agree()


def test_full_size_head_block_count() -> None:
    head = build_model(preset("mitas")).head
    assert len(head.blocks) == 10
    assert sum(p.numel() for p in head.parameters()) == 13_701_508


def test_cached_step_is_compiled_and_equals_its_eager_source() -> None:
    """The fast path runs the TorchScript-compiled step; compiled and eager Python agree, with
    and without attention capture, on a batch of 2 (per-sample attention)."""
    head, g = _perturbed(3)
    with torch.no_grad():
        cond = torch.randn(2, 9, 32, generator=g)
        x = torch.randn(2, 16, 4, generator=g)
        cache = head.prepare(cond, euler_times(4))
        step = compiled_step()
        assert isinstance(step, torch.jit.ScriptFunction)
        for capture in (False, True):
            v1, a1 = step(*head.step_inputs(x, 2, cache, capture))
            v2, a2 = velocity_step(*head.step_inputs(x, 2, cache, capture))  # type: ignore[arg-type]
            assert torch.equal(v1, v2)
            assert len(a1) == len(a2) == (2 if capture else 0)
            for u, v in zip(a1, a2, strict=True):
                assert u.shape == (2, 4, 16, 9) and torch.equal(u, v)
