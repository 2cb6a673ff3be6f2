"""Array-in/array-out kernels behind ``mitas viz`` and ``mitas attention-report`` (numpy + cv2).

* **Evetac activation** (the paper's appendix): the L1 distance of each integrated event image to
  the base image (127 everywhere = no event), as the mean absolute grey-level difference per
  pixel (grey levels, 0 for a silent sensor, 15 per pixel holding one event). From raw events
  instead: the number of events per bin.
* **Contact phases**: intervals where the activation, smoothed by a running maximum, exceeds a
  threshold set from its own quiet level; labelled ``reach`` (before the first contact),
  ``contact`` and ``free`` (between and after contacts).
* GelSight difference images and event binning for display.

All times are int nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL
from mitas_data.errors import ConfigError, DataError

PHASES: tuple[str, ...] = ("reach", "contact", "free")


def frame_activation(
    frames: NDArray[np.uint8], base: NDArray[np.uint8] | int = EVENT_FRAME_NEUTRAL
) -> NDArray[np.float32]:
    """Evetac activation (N,) float32: mean |frame − base| over the pixels of each frame
    (N, H, W), grey levels. ``base`` is the no-event image (default: 127 everywhere)."""
    if frames.ndim != 3:
        raise DataError(f"event frames must be (N, H, W), got shape {frames.shape}")
    n = len(frames)
    if n == 0:
        return np.zeros(0, np.float32)
    flat = np.ascontiguousarray(frames).reshape(n, -1)
    if isinstance(base, int | np.integer):
        diff = cv2.absdiff(flat, float(base))  # type: ignore[call-overload]  # scalar, 1 channel
    else:
        if base.shape != frames.shape[1:]:
            raise DataError(f"base image is {base.shape}, frames are {frames.shape[1:]}")
        diff = cv2.absdiff(flat, np.broadcast_to(base.reshape(1, -1), flat.shape).copy())
    sums = cv2.reduce(diff, 1, cv2.REDUCE_SUM, dtype=cv2.CV_32S).reshape(n)
    return (sums / np.float64(flat.shape[1])).astype(np.float32)


def event_counts(t_ns: NDArray[np.int64], edges_ns: NDArray[np.int64]) -> NDArray[np.int64]:
    """Number of events per bin ``[edges[i], edges[i+1])``, (len(edges) − 1,); ``t_ns`` sorted."""
    if len(edges_ns) < 2:
        return np.zeros(0, np.int64)
    idx = np.searchsorted(t_ns, edges_ns, side="left")
    return np.diff(idx).astype(np.int64)


def period_edges(start_ns: int, end_ns: int, period_ns: int) -> NDArray[np.int64]:
    """Edges ``start, start + p, ...`` covering ``[start, end]`` (the last edge ≥ ``end``)."""
    if period_ns <= 0:
        raise ConfigError(f"must be > 0, got {period_ns}", field="event_bin_ns")
    n = max(1, -(-(int(end_ns) - int(start_ns)) // int(period_ns)))
    return np.int64(start_ns) + np.arange(n + 1, dtype=np.int64) * np.int64(period_ns)


def gelsight_difference(
    frames: NDArray[np.uint8], reference: NDArray[np.uint8], *, gain: float = 2.0
) -> NDArray[np.uint8]:
    """GelSight minus its no-contact reference for display: ``clip(128 + gain·(f − ref))``,
    uint8 of the frames' shape (N, H, W, 3); grey 128 = unchanged."""
    if frames.shape[1:] != reference.shape:
        raise DataError(f"reference is {reference.shape}, frames are {frames.shape[1:]}")
    out = np.empty_like(frames)
    for i, f in enumerate(frames):  # saturating, rounded: 128 + gain·f − gain·ref
        cv2.addWeighted(f, float(gain), reference, -float(gain), 128.0, dst=out[i])
    return out


@dataclass(frozen=True, kw_only=True, slots=True)
class PhaseConfig:
    """How contact phases are cut from the Evetac activation."""

    smooth_ns: int = 300_000_000  # running-maximum window, ns (bridges the gaps between bursts)
    quiet_quantile: float = 0.2  # the quiet level is this quantile of the activation
    spread_k: float = 6.0  # threshold = quiet + k · median absolute deviation ...
    min_fraction: float = 0.1  # ... and at least quiet + this share of (peak − quiet)
    min_contact_ns: int = 50_000_000  # shorter contact intervals are dropped, ns


@dataclass(frozen=True, slots=True)
class Phases:
    """Contact phases over a time series: ``label`` (N,) index into :data:`PHASES` per sample,
    ``threshold`` (activation units), the ``intervals`` as (phase, start_ns, end_ns) and the
    running-maximum ``window_ns`` used."""

    label: NDArray[np.int8]
    threshold: float
    intervals: tuple[tuple[str, int, int], ...]
    window_ns: int = 0

    def names(self) -> list[str]:
        return [PHASES[int(i)] for i in self.label]


def running_max(
    values: NDArray[np.floating], times: NDArray[np.int64], window_ns: int
) -> NDArray[np.float64]:
    """Maximum of ``values`` over the centred window ``[t − w/2, t + w/2]`` of each sample."""
    v = np.asarray(values, np.float64)
    n = len(v)
    if n == 0 or window_ns <= 0:
        return v.copy()
    lo = np.searchsorted(times, times - window_ns // 2, side="left")
    hi = np.searchsorted(times, times + window_ns // 2, side="right")
    # sparse table of maxima: O(n log n), exact for arbitrary window lengths
    table = [v]
    k = 1
    while 2 * k <= n:
        prev = table[-1]
        table.append(np.maximum(prev[:-k], prev[k:]))
        k *= 2
    length = np.maximum(hi - lo, 1)
    level = np.floor(np.log2(length)).astype(np.int64)
    out = np.empty(n)
    for j in np.unique(level):
        sel = np.flatnonzero(level == j)
        t = table[int(j)]
        span = 1 << int(j)
        out[sel] = np.maximum(t[lo[sel]], t[np.minimum(hi[sel] - span, len(t) - 1)])
    return out


def contact_phases(
    times: NDArray[np.int64], activation: NDArray[np.floating], config: PhaseConfig | None = None
) -> Phases:
    """Cut ``reach`` / ``contact`` / ``free`` phases from an activation series (N,) at ``times``
    (N,) ns (sorted)."""
    cfg = config or PhaseConfig()
    t = np.asarray(times, np.int64)
    a = np.asarray(activation, np.float64)
    if t.shape != a.shape:
        raise DataError(f"times {t.shape} and activation {a.shape} differ in length")
    if len(a) == 0:
        return Phases(np.zeros(0, np.int8), 0.0, (), cfg.smooth_ns)
    quiet = float(np.quantile(a, cfg.quiet_quantile))
    mad = float(np.median(np.abs(a - np.median(a))))
    peak = float(a.max())
    thr = max(quiet + cfg.spread_k * mad, quiet + cfg.min_fraction * (peak - quiet))
    on = running_max(a, t, cfg.smooth_ns) > thr if peak > quiet else np.zeros(len(a), bool)
    # drop contact runs shorter than min_contact_ns
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.view(np.int8), [0]])))
    for s, e in zip(edges[::2], edges[1::2], strict=True):
        if t[e - 1] - t[s] < cfg.min_contact_ns:
            on[s:e] = False
    label = np.where(on, 1, 2).astype(np.int8)
    first = np.flatnonzero(on)
    label[: first[0] if len(first) else len(a)] = 0
    cuts = np.flatnonzero(np.diff(label)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(a)]])
    intervals = tuple(
        (PHASES[int(label[s])], int(t[s]), int(t[e - 1])) for s, e in zip(starts, ends, strict=True)
    )
    return Phases(label, thr, intervals, cfg.smooth_ns)


def phase_means(
    label: NDArray[np.int8], values: NDArray[np.floating]
) -> dict[str, tuple[int, NDArray[np.float64]]]:
    """Per phase present: (sample count, mean of ``values`` (N, M) over its samples) and
    ``all``."""
    v = np.asarray(values, np.float64)
    out: dict[str, tuple[int, NDArray[np.float64]]] = {}
    for i, name in enumerate(PHASES):
        sel = label == i
        if sel.any():
            out[name] = (int(sel.sum()), v[sel].mean(axis=0))
    if len(v):
        out["all"] = (len(v), v.mean(axis=0))
    return out
