"""Stateless batch order: episode starts drawn more often when asked, deterministically."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.errors import ConfigError
from mitas_data.training.config import TrainConfig
from mitas_data.training.sampling import StepBatchSampler, global_batch, start_pool


def test_start_pool_repeats_the_first_windows_of_every_episode() -> None:
    pool = start_pool([5, 3, 4], start_steps=2, repeat=3)
    assert pool is not None
    counts = np.bincount(pool, minlength=12)
    starts = [0, 1, 5, 6, 8, 9]
    assert counts[starts].tolist() == [3] * 6
    assert np.delete(counts, starts).tolist() == [1] * 6
    assert start_pool([5, 3], start_steps=0, repeat=3) is None
    assert start_pool([5, 3], start_steps=2, repeat=1) is None
    short = start_pool([1, 4], start_steps=3, repeat=2)  # an episode shorter than start_steps
    assert short is not None and np.bincount(short).tolist() == [2, 2, 2, 2, 1]


def test_batches_from_a_pool_draw_starts_as_often_and_repeat_given_the_seed() -> None:
    lengths = [100] * 20
    pool = start_pool(lengths, start_steps=3, repeat=10)
    assert pool is not None
    drawn = np.concatenate(
        [global_batch(s, n=2000, batch_size=64, seed=7, pool=pool) for s in range(len(pool) // 64)]
    )
    is_start = (drawn % 100) < 3
    assert is_start.mean() == pytest.approx(60 * 10 / len(pool), abs=0.01)  # 25 %, not 3 %
    again = list(StepBatchSampler(n=2000, batch_size=64, seed=7, start=3, steps=5, pool=pool))
    assert again[0] == global_batch(3, n=2000, batch_size=64, seed=7, pool=pool).tolist()
    plain = global_batch(0, n=2000, batch_size=64, seed=7)
    assert plain.tolist() != again[0]


def test_start_options_are_validated() -> None:
    with pytest.raises(ConfigError, match="start_repeat"):
        TrainConfig(start_repeat=0)
    with pytest.raises(ConfigError, match="start_steps"):
        TrainConfig(start_steps=-1)
