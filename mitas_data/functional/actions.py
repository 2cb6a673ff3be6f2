"""Action kernels: chunks of future deltas with a padding mask, and min-max normalisation.

An observation at action index ``i`` is paired with the chunk ``a[i], a[i+1], …, a[i+H−1]``
(the action commanded at the observation time first). Steps past the episode end are padding:
filled with ``pad_value`` (default 0, i.e. "hold still" for delta actions) and marked ``False`` in
the mask (``True`` = real action, so the mask multiplies straight into a loss).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mitas_data.errors import ConfigError, DataError

#: Per-dimension ranges narrower than this are treated as constant (normalised to 0).
MIN_RANGE: float = 1e-8


def action_chunks(
    actions: ArrayLike,
    *,
    horizon: int,
    indices: ArrayLike | None = None,
    pad_value: float = 0.0,
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """Chunks of ``horizon`` actions starting at each index, with a validity mask.

    Args:
        actions: ``[N, d]`` actions of one episode, in time order.
        horizon: chunk length ``H``.
        indices: start indices (default: every step ``0 … N−1``).
        pad_value: value written into padding steps.

    Returns:
        ``(chunks float32 [K, H, d], mask bool [K, H])``.
    """
    a = np.asarray(actions, dtype=np.float32)
    if a.ndim != 2:
        raise DataError(f"actions must be [N, d], got shape {a.shape}")
    if int(horizon) < 1:
        raise ConfigError(f"must be >= 1, got {horizon}", field="horizon")
    n, d = a.shape
    idx = np.arange(n, dtype=np.int64) if indices is None else np.asarray(indices, np.int64)
    if idx.size and (int(idx.min()) < 0 or int(idx.max()) >= n):
        raise DataError(f"chunk start indices must lie in 0..{n - 1}")
    steps = idx[:, None] + np.arange(int(horizon), dtype=np.int64)[None, :]
    mask = steps < n
    padded = np.concatenate([a, np.full((1, d), pad_value, dtype=np.float32)], axis=0)
    chunks = padded[np.where(mask, steps, n)]
    return chunks, mask


def _range(lo: NDArray[np.float32], hi: NDArray[np.float32]) -> NDArray[np.float32]:
    if lo.shape != hi.shape:
        raise DataError(f"min and max shapes differ: {lo.shape} vs {hi.shape}")
    if bool(np.any(hi < lo)):
        raise DataError("action max is below min in some dimension")
    return hi - lo


def minmax_normalize(a: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> NDArray[np.float32]:
    """Map ``[lo, hi]`` to ``[−1, 1]`` per last-axis dimension; constant dims map to 0."""
    x = np.asarray(a, dtype=np.float32)
    lo_, hi_ = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    r = _range(lo_, hi_)
    if x.shape[-1:] != lo_.shape:
        raise DataError(f"actions of shape {x.shape} do not match statistics of shape {lo_.shape}")
    const = r < MIN_RANGE
    scale = np.where(const, 0.0, 2.0 / np.where(const, 1.0, r)).astype(np.float32)
    return ((x - lo_) * scale - np.where(const, 0.0, 1.0)).astype(np.float32)


def minmax_unnormalize(a: ArrayLike, lo: ArrayLike, hi: ArrayLike) -> NDArray[np.float32]:
    """Inverse of :func:`minmax_normalize` (constant dims map back to ``lo``)."""
    x = np.asarray(a, dtype=np.float32)
    lo_, hi_ = np.asarray(lo, np.float32), np.asarray(hi, np.float32)
    r = _range(lo_, hi_)
    if x.shape[-1:] != lo_.shape:
        raise DataError(f"actions of shape {x.shape} do not match statistics of shape {lo_.shape}")
    return ((x + 1.0) * 0.5 * r + lo_).astype(np.float32)


#: The paper's per-step limits on commanded deltas: translation per axis, m; yaw, rad.
MAX_STEP_M = 0.075
MAX_STEP_RAD = 0.15


def clip_delta(
    delta: ArrayLike, *, max_m: float = MAX_STEP_M, max_rad: float = MAX_STEP_RAD
) -> tuple[NDArray[np.float64], bool]:
    """Clip (dx, dy, dz) per axis to ±``max_m`` and dyaw to ±``max_rad``; non-finite values
    become 0. Returns (clipped (4,) float64, whether anything changed)."""
    d = np.asarray(delta, np.float64).reshape(-1)
    if d.shape != (4,):
        raise DataError(f"an action has 4 numbers (dx, dy, dz, dyaw), got {d.shape[0]}")
    out = np.where(np.isfinite(d), d, 0.0)
    lim = np.array([max_m, max_m, max_m, max_rad])
    out = np.clip(out, -lim, lim)
    return out, bool(np.any(out != d))
