"""Linear probes: how well features determine a quantity, on held-out groups (pure numpy).

Ridge regression with K-fold cross-validation over *groups* (episodes): every window of an
episode is predicted by a model fitted on the other folds' episodes, so a quantity that is
constant over an episode (the in-hand pose of a grasp) cannot be memorised from its own windows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import DataError


@dataclass(frozen=True, slots=True)
class ProbeScore:
    """Held-out fit of one target.

    Attributes:
        r2: coefficient of determination of the held-out predictions (1 = exact, 0 = no better
            than the training folds' mean, < 0 = worse).
        rms: root-mean-square held-out error, in the target's units.
        std: standard deviation of the target over all windows, same units.
    """

    r2: float
    rms: float
    std: float


def group_folds(groups: NDArray[np.integer], folds: int, *, seed: int = 0) -> NDArray[np.int64]:
    """Fold number (0..folds-1) of every row: whole groups per fold, groups shuffled by
    ``seed``, fold sizes within one group of each other."""
    ids = np.unique(groups)
    if len(ids) < 2:
        raise DataError(f"a group-wise probe needs at least 2 groups (episodes), got {len(ids)}")
    k = min(folds, len(ids))
    order = np.random.default_rng(seed).permutation(len(ids))
    fold_of = np.empty(len(ids), np.int64)
    fold_of[order] = np.arange(len(ids)) % k
    return fold_of[np.searchsorted(ids, groups)]


def ridge_cv(
    x: NDArray[np.floating],
    y: NDArray[np.floating],
    groups: NDArray[np.integer],
    *,
    alpha: float = 1.0,
    folds: int = 5,
    seed: int = 0,
) -> list[ProbeScore]:
    """Held-out ridge fit of each column of ``y`` (N, T) from ``x`` (N, F), folds by group.

    Features are standardised on the training folds; ``alpha`` is the ridge penalty relative to
    the number of training rows (scale-free). Solved in the dual when F > N.
    """
    if x.ndim != 2 or y.ndim != 2 or len(x) != len(y) or len(x) != len(groups):
        raise DataError(f"probe shapes disagree: x {x.shape}, y {y.shape}, groups {groups.shape}")
    fold = group_folds(groups, folds, seed=seed)
    pred = np.zeros_like(y, dtype=np.float64)
    for f in np.unique(fold):
        tr, te = fold != f, fold == f
        xt = x[tr].astype(np.float64)
        mu, sd = xt.mean(0), xt.std(0) + 1e-8
        xt = (xt - mu) / sd
        xe = (x[te].astype(np.float64) - mu) / sd
        ym = y[tr].mean(0)
        yt = y[tr] - ym
        lam = alpha * len(xt)
        if xt.shape[1] <= xt.shape[0]:
            w = np.linalg.solve(xt.T @ xt + lam * np.eye(xt.shape[1]), xt.T @ yt)
            pred[te] = xe @ w + ym
        else:  # dual: w = X^T (X X^T + lam I)^-1 y
            a = np.linalg.solve(xt @ xt.T + lam * np.eye(len(xt)), yt)
            pred[te] = (xe @ xt.T) @ a + ym
    out = []
    for j in range(y.shape[1]):
        err = pred[:, j] - y[:, j]
        var = float(np.var(y[:, j]))
        mse = float(np.mean(err**2))
        out.append(ProbeScore(1.0 - mse / var if var > 0 else 0.0, mse**0.5, var**0.5))
    return out
