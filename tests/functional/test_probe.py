"""ridge_cv: held-out fits across groups (episodes), never within one."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.errors import DataError
from mitas_data.functional.probe import group_folds, ridge_cv


def _episodes(n_ep: int = 40, per: int = 6, seed: int = 0):  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    y_ep = rng.normal(size=(n_ep, 2))
    groups = np.repeat(np.arange(n_ep), per)
    return rng, y_ep[groups], groups


def test_linear_information_is_found_on_held_out_episodes() -> None:
    rng, y, g = _episodes()
    mix = rng.normal(size=(2, 30))
    x = y @ mix + 0.1 * rng.normal(size=(len(y), 30))
    a, b = ridge_cv(x, y, g, alpha=1e-3)
    assert a.r2 > 0.95 and b.r2 > 0.95
    assert a.rms < 0.25 * a.std


def test_noise_and_memorised_episodes_score_nothing() -> None:
    rng, y, g = _episodes()
    (noise,) = ridge_cv(rng.normal(size=(len(y), 30)), y[:, :1], g)
    assert noise.r2 < 0.1
    # a one-hot episode id fits the training windows exactly but says nothing about others
    onehot = np.eye(g.max() + 1)[g]
    (ident,) = ridge_cv(onehot, y[:, :1], g, alpha=1e-6)
    assert ident.r2 < 0.1


def test_dual_form_equals_primal() -> None:
    rng, y, g = _episodes(n_ep=10, per=3)
    x = rng.normal(size=(len(y), 20))
    wide = np.concatenate([x, np.zeros((len(y), 200))], axis=1)  # F > N: the dual is used
    (p,) = ridge_cv(x, y[:, :1], g, alpha=0.5)
    (d,) = ridge_cv(wide, y[:, :1], g, alpha=0.5)
    assert d.r2 == pytest.approx(p.r2, abs=1e-6)


def test_folds_keep_episodes_whole() -> None:
    g = np.repeat(np.arange(7), 4)
    f = group_folds(g, 3, seed=1)
    for e in range(7):
        assert len(set(f[g == e])) == 1
    assert sorted(np.bincount(f[::4])) == [2, 2, 3]
    with pytest.raises(DataError, match="2 groups"):
        group_folds(np.zeros(5, int), 5)
