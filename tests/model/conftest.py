"""Shared fixtures for the model tests: synthetic batches of the windowing shapes."""

from __future__ import annotations

import pytest
import torch
from torch import Tensor

from mitas_data.model import MitasPolicy


def make_batch(batch: int, seed: int = 0) -> dict[str, Tensor]:
    """A batch with every sensor key, actions in [-1, 1] and the last 3 steps of sample 0 padded."""
    g = torch.Generator().manual_seed(seed)
    mask = torch.ones(batch, 16, dtype=torch.bool)
    mask[0, -3:] = False
    return {
        "wrist": torch.rand(batch, 6, 128, 128, generator=g),
        "gelsight": torch.rand(batch, 6, 120, 160, generator=g),
        "evetac": torch.rand(batch, 1, 16, 120, 160, generator=g) - 0.5,
        "action": torch.rand(batch, 16, 4, generator=g) * 2 - 1,
        "action_mask": mask,
    }


def perturb_zero_init(model: MitasPolicy, seed: int = 0) -> None:
    """Give the zero-initialised adaLN and output layers random weights (a 'trained' head)."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.head.named_parameters():
            if "adaLN" in name or "final.linear" in name:
                p.copy_(torch.randn(p.shape, generator=g) * 0.05)


@pytest.fixture(autouse=True, scope="session")
def _one_thread() -> None:
    # One intra-op thread: on a shared 2-core machine, OpenMP threads that wait on each other
    # make small-tensor work several times slower than a single thread.
    torch.set_num_threads(1)
