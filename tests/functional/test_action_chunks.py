"""Action chunks and masks at the episode end; min-max normalisation."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.errors import ConfigError, DataError
from mitas_data.functional import action_chunks, minmax_normalize, minmax_unnormalize


def test_chunks_and_mask_at_episode_end():
    rng = np.random.default_rng(0)
    n, h = 20, 16
    a = rng.normal(size=(n, 4)).astype(np.float32)
    chunks, mask = action_chunks(a, horizon=h)
    assert chunks.shape == (n, h, 4) and mask.shape == (n, h) and mask.dtype == np.bool_
    for i in range(n):
        for j in range(h):
            if i + j < n:
                assert mask[i, j]
                np.testing.assert_array_equal(chunks[i, j], a[i + j])
            else:
                assert not mask[i, j]
                assert (chunks[i, j] == 0).all()
    assert mask[n - h].all() and not mask[n - h + 1, -1]
    assert mask[-1].sum() == 1


def test_chunks_at_given_indices_and_pad_value():
    a = np.arange(12, dtype=np.float32).reshape(3, 4)
    chunks, mask = action_chunks(a, horizon=4, indices=[2], pad_value=-9.0)
    np.testing.assert_array_equal(mask, [[True, False, False, False]])
    np.testing.assert_array_equal(chunks[0, 0], a[2])
    assert (chunks[0, 1:] == -9.0).all()
    with pytest.raises(DataError):
        action_chunks(a, horizon=4, indices=[3])
    with pytest.raises(ConfigError):
        action_chunks(a, horizon=0)
    with pytest.raises(DataError):
        action_chunks(a[0], horizon=4)


def test_minmax_round_trip_and_bounds():
    rng = np.random.default_rng(1)
    a = rng.uniform(-0.01, 0.02, size=(50, 4)).astype(np.float32)
    a[:, 3] = 0.0  # a constant dimension (no yaw)
    lo, hi = a.min(axis=0), a.max(axis=0)
    z = minmax_normalize(a, lo, hi)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z[:, :3].min(axis=0), -1.0, atol=1e-6)
    np.testing.assert_allclose(z[:, :3].max(axis=0), 1.0, atol=1e-6)
    assert (z[:, 3] == 0).all()
    np.testing.assert_allclose(minmax_unnormalize(z, lo, hi), a, atol=1e-7)
    with pytest.raises(DataError, match="do not match"):
        minmax_normalize(a[:, :3], lo, hi)
    with pytest.raises(DataError, match="below min"):
        minmax_normalize(a, hi + 1, lo)
