"""Evetac's background-activity filter (``ModelConfig.evetac_denoise``)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from mitas_data.errors import ConfigError
from mitas_data.model import build_model
from mitas_data.model.config import preset
from mitas_data.model.stems import _isolated_dense, drop_isolated_events


def sparse_stack(seed: int = 0, density: float = 2e-3) -> torch.Tensor:
    """Event stacks (2, 1, 16, 120, 160) of scattered noise cells and one contact blob."""
    g = torch.Generator().manual_seed(seed)
    x = torch.zeros(2, 1, 16, 120, 160)
    noise = torch.rand(x.shape, generator=g) < density
    x[noise] = torch.where(torch.rand(int(noise.sum()), generator=g) < 0.6, 0.1, -0.1)
    x[1, 0, 5:9, 40:52, 70:90] = -0.25  # a patch of dots moving: clustered events
    return x


def test_isolated_cells_go_and_clustered_ones_stay() -> None:
    x = torch.zeros(1, 1, 16, 120, 160)
    x[0, 0, 3, 10, 10] = 0.1  # alone
    x[0, 0, 7, 50, 50] = 0.1  # a pair across one frame and one row and column
    x[0, 0, 8, 51, 51] = -0.2
    x[0, 0, 0, 0, 0] = 0.1  # a corner cell with a neighbour outside its frame's range only
    x[0, 0, 15, 119, 159] = 0.1
    y = drop_isolated_events(x)
    assert y[0, 0, 3, 10, 10] == 0 and y[0, 0, 0, 0, 0] == 0 and y[0, 0, 15, 119, 159] == 0
    assert y[0, 0, 7, 50, 50] == pytest.approx(0.1) and y[0, 0, 8, 51, 51] == pytest.approx(-0.2)
    assert int((y != 0).sum()) == 2


def test_the_sparse_and_dense_filters_equal_a_27_tap_convolution() -> None:
    x = sparse_stack()
    occupied = (x != 0).float()
    support = nn.functional.conv3d(occupied, torch.ones(1, 1, 3, 3, 3), padding=1)
    ref = x * (support > 1.5).float()
    assert torch.equal(drop_isolated_events(x), ref)
    assert torch.equal(_isolated_dense(x), ref)
    # samples do not lend each other neighbours: sample 0 alone filters the same
    assert torch.equal(drop_isolated_events(x[:1]), ref[:1])
    assert int((ref[0] != 0).sum()) < 0.1 * int((x[0] != 0).sum())  # noise mostly gone
    blob = ref[1, 0, 5:9, 40:52, 70:90]
    assert torch.equal(blob, x[1, 0, 5:9, 40:52, 70:90])  # the contact patch whole


def test_a_denoising_policy_reads_isolated_noise_as_no_events() -> None:
    obs = {
        "wrist": torch.rand(1, 6, 128, 128),
        "gelsight": torch.rand(1, 6, 120, 160),
    }
    noise = sparse_stack(density=3e-4)[:1]
    noise[:, :, 5:9, 40:52, 70:90] = 0  # no contact: noise only
    cfg = preset("tiny", sensors="V+G+E")
    for denoise in (False, True):
        torch.manual_seed(0)
        enc = build_model(cfg.__class__.from_dict({**cfg.to_dict(), "evetac_denoise": denoise}))
        enc.eval()
        with torch.no_grad():
            a = enc.encoder({**obs, "evetac": noise}, enc.encoder.sensors)
            b = enc.encoder({**obs, "evetac": torch.zeros_like(noise)}, enc.encoder.sensors)
        assert torch.equal(a, b) == denoise


def test_only_mitas_filters_events() -> None:
    with pytest.raises(ConfigError, match="evetac_denoise"):
        preset("sparsh-x", sensors="V+G+E").__class__.from_dict(
            {**preset("sparsh-x", sensors="V+G+E").to_dict(), "evetac_denoise": True}
        )


@pytest.mark.filterwarnings("ignore::DeprecationWarning", "ignore::torch.jit.TracerWarning")
def test_a_traced_graph_filters_as_the_eager_one() -> None:
    """ONNX export traces the module: the traced (dense) filter gives the eager (sparse) result
    on other stacks than the one it was traced with."""
    traced = torch.jit.trace(drop_isolated_events, (sparse_stack(seed=1),))
    x = sparse_stack(seed=2)
    assert torch.equal(traced(x), drop_isolated_events(x))
