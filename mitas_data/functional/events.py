"""Event stacking: raw Evetac events → fixed-edge, polarity-signed time bins at output resolution.

Conventions (all times int nanoseconds):

* A window starting at ``s`` with length ``L`` covers ``[s, s + L)`` (half-open, like every time
  range in mitas). It is cut into ``n_bins`` bins with fixed edges taken from the window only,
  never from the events: bin ``b`` covers ``[s + ceil(b·L/n), s + ceil((b+1)·L/n))``. Every event
  with ``s <= t < s + L`` lands in exactly one bin; an event exactly on an inner edge belongs to
  the later bin, one at ``s + L`` to no bin of this window. When ``L`` is a multiple of ``n`` (the
  default 60 ms / 16 = 3.75 ms) the edges are simply ``s + b·L/n``.
* Events are binned straight from sensor pixels to output pixels: ``out_x = floor(x·W_out/W_in)``,
  ``out_y = floor(y·H_out/H_in)`` (an area-sum downsample; no full-resolution frame is built).
* Each cell holds ``ON − OFF`` event counts; frames are ``clip(scale·count, −½, ½)``, so 0 means
  "no event" and the default scale ``15/255`` matches one step of the Evetac integrated image.

Input events are four contiguous columns ``t`` (int64, sorted ascending), ``x``, ``y`` (uint16),
``p`` (uint8, 1 = ON, 0 = OFF); :func:`split_events` turns an ``EVENT_DTYPE`` array into them.
Unsorted or out-of-range input raises :class:`~mitas_data.errors.DataError`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mitas_data.episode.spec import EVENT_DTYPE, EVENT_FRAME_STEP
from mitas_data.errors import ConfigError, DataError

#: Default contribution of one event to a stacked frame: one grey step of the Evetac image.
DEFAULT_EVENT_SCALE: float = EVENT_FRAME_STEP / 255.0
#: Events processed per inner step; keeps temporaries (≈ 0.7 MB) in cache.
_CHUNK = 1 << 16

Columns = tuple[NDArray[np.int64], NDArray[np.uint16], NDArray[np.uint16], NDArray[np.uint8]]


def split_events(events: NDArray[np.void]) -> Columns:
    """Split an ``EVENT_DTYPE`` structured array into contiguous ``(t, x, y, p)`` columns."""
    if events.dtype != EVENT_DTYPE:
        raise DataError(f"events must have dtype {EVENT_DTYPE}, got {events.dtype}")
    return (
        np.ascontiguousarray(events["t"]),
        np.ascontiguousarray(events["x"]),
        np.ascontiguousarray(events["y"]),
        np.ascontiguousarray(events["p"]),
    )


def bin_edges(start_ns: int, *, window_ns: int, n_bins: int) -> NDArray[np.int64]:
    """Fixed bin edges of ``[start_ns, start_ns + window_ns)``, int64 ``[n_bins + 1]``."""
    _check_bins(window_ns, n_bins)
    b = np.arange(n_bins + 1, dtype=np.int64)
    return np.int64(start_ns) + (-((-b * window_ns) // n_bins))  # ceil(b·L/n)


def check_sorted(t: NDArray[np.int64], *, what: str = "event timestamps") -> None:
    """Raise :class:`DataError` unless ``t`` is non-decreasing (checked in cache-sized chunks)."""
    n = t.shape[0]
    for s in range(0, max(n - 1, 0), 1 << 20):
        e = min(n, s + (1 << 20) + 1)
        bad = np.flatnonzero(t[s + 1 : e] < t[s : e - 1])
        if bad.size:
            i = s + int(bad[0]) + 1
            raise DataError(
                f"{what} are not sorted: index {i} ({int(t[i])} ns) comes after {int(t[i - 1])} ns",
                time_ns=int(t[i]),
                hint="sort events by t (stable) before stacking",
            )


def signed_event_counts(
    t: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    p: ArrayLike,
    *,
    starts_ns: ArrayLike,
    window_ns: int,
    n_bins: int,
    sensor_hw: tuple[int, int],
    out_hw: tuple[int, int],
) -> NDArray[np.int32]:
    """ON − OFF event counts per bin and output pixel.

    Args:
        t, x, y, p: event columns (see module docstring); ``t`` sorted ascending, int ns.
        starts_ns: window start times, int ns, shape ``[K]`` (windows may overlap).
        window_ns: window length ``L``, int ns.
        n_bins: bins per window.
        sensor_hw: sensor (height, width) in pixels; every ``x < width``, ``y < height``.
        out_hw: output (height, width) in pixels.

    Returns:
        int32 ``[K, n_bins, H_out, W_out]``.
    """
    tc, xc, yc, pc = _columns(t, x, y, p)
    starts = np.asarray(starts_ns, dtype=np.int64).reshape(-1)
    _check_bins(window_ns, n_bins)
    h_in, w_in = _check_hw(sensor_hw, "sensor_hw")
    h_out, w_out = _check_hw(out_hw, "out_hw")
    check_sorted(tc)

    k = starts.shape[0]
    hw = h_out * w_out
    out = np.zeros((k, n_bins, hw), dtype=np.int32)
    if k == 0 or tc.shape[0] == 0:
        return out.reshape(k, n_bins, h_out, w_out)
    off = -((-np.arange(n_bins + 1, dtype=np.int64) * window_ns) // n_bins)
    edge_idx = np.searchsorted(tc, starts[:, None] + off[None, :])  # [K, n_bins + 1]
    lo, hi = int(edge_idx[:, 0].min()), int(edge_idx[:, -1].max())
    if hi > lo:
        _check_range(xc[lo:hi], w_in, "x")
        _check_range(yc[lo:hi], h_in, "y")
        if int(pc[lo:hi].max()) > 1:
            raise DataError("event polarity must be 0 (OFF) or 1 (ON)")

    fx = w_in // w_out if w_in % w_out == 0 else 0  # integer factor → one divide
    fy = h_in // h_out if h_in % h_out == 0 else 0
    buf_o = np.empty(_CHUNK, dtype=np.int64)
    buf_a = np.empty(_CHUNK, dtype=np.uint32)
    buf_c = np.empty(_CHUNK, dtype=np.uint32)

    def flat_hist(s: int, e: int) -> NDArray[np.int64]:
        """Counts per (output pixel, polarity) of events ``s:e``, int64 ``[2·H·W]``."""
        n = e - s
        o, a, c = buf_o[:n], buf_a[:n], buf_c[:n]
        # a = out_y · 2·W_out ; c = 2·out_x + p ; o = a + c  (flat index, polarity fastest)
        _scale_coord(yc[s:e], h_out, h_in, fy, a)
        np.multiply(a, np.uint32(2 * w_out), out=a)
        _scale_coord(xc[s:e], w_out, w_in, fx, c)
        np.left_shift(c, np.uint32(1), out=c)
        np.add(c, pc[s:e], out=c)
        np.add(a, c, out=o, casting="unsafe")
        return np.bincount(o, minlength=2 * hw)

    for w in range(k):
        for b in range(n_bins):
            i0, i1 = int(edge_idx[w, b]), int(edge_idx[w, b + 1])
            if i1 <= i0:
                continue
            hist = flat_hist(i0, min(i1, i0 + _CHUNK))
            for s in range(i0 + _CHUNK, i1, _CHUNK):
                hist += flat_hist(s, min(i1, s + _CHUNK))
            np.subtract(hist[1::2], hist[0::2], out=out[w, b], casting="unsafe")
    return out.reshape(k, n_bins, h_out, w_out)


def counts_to_frames(counts: NDArray[np.integer], *, scale: float) -> NDArray[np.float32]:
    """Signed counts → float32 frames ``clip(scale·count, −½, ½)`` (same shape)."""
    f = counts.astype(np.float32)
    f *= np.float32(scale)
    np.clip(f, -0.5, 0.5, out=f)
    return f


def stack_events(
    t: ArrayLike,
    x: ArrayLike,
    y: ArrayLike,
    p: ArrayLike,
    *,
    starts_ns: ArrayLike,
    window_ns: int,
    n_bins: int = 16,
    sensor_hw: tuple[int, int],
    out_hw: tuple[int, int] = (120, 160),
    scale: float = DEFAULT_EVENT_SCALE,
) -> NDArray[np.float32]:
    """Stacked event frames in ``[−½, ½]``, float32 ``[K, n_bins, H_out, W_out]``.

    See :func:`signed_event_counts` for the arguments; ``scale`` is the value one event adds
    (ON) or subtracts (OFF) before clipping.
    """
    counts = signed_event_counts(
        t,
        x,
        y,
        p,
        starts_ns=starts_ns,
        window_ns=window_ns,
        n_bins=n_bins,
        sensor_hw=sensor_hw,
        out_hw=out_hw,
    )
    return counts_to_frames(counts, scale=scale)


# --- helpers ------------------------------------------------------------------------------------


def integrate_frames(
    events: np.ndarray, edges: np.ndarray, width: int, height: int, *, step: int, neutral: int
) -> np.ndarray:
    """Evetac-style event images: per window ``[edges[i], edges[i+1])``, ``neutral +- step`` per
    ON/OFF event, wrapping modulo 256 like the Evetac software's uint8 image. (n, H, W) uint8."""
    n_win = len(edges) - 1
    p = width * height
    if n_win <= 0:
        return np.empty((0, height, width), np.uint8)
    win = np.searchsorted(edges, events["t"], side="right") - 1
    keep = (win >= 0) & (win < n_win)
    ev, win = events[keep], win[keep]
    frames = np.full(n_win * p, neutral, np.uint8)
    if len(ev):
        idx = win * p + ev["y"].astype(np.int64) * width + ev["x"].astype(np.int64)
        net = np.zeros(n_win * p, np.int64)
        np.add.at(net, idx, np.where(ev["p"] > 0, 1, -1))
        frames[idx] = ((neutral + step * net[idx]) % 256).astype(np.uint8)
    return frames.reshape(n_win, height, width)


def _scale_coord(
    v: NDArray[np.uint16], n_out: int, n_in: int, factor: int, out: NDArray[np.uint32]
) -> None:
    """``out = floor(v · n_out / n_in)`` in uint32."""
    if factor:
        np.floor_divide(v, np.uint32(factor), out=out)
    else:
        np.multiply(v, np.uint32(n_out), out=out)
        np.floor_divide(out, np.uint32(n_in), out=out)


def _columns(t: ArrayLike, x: ArrayLike, y: ArrayLike, p: ArrayLike) -> Columns:
    tc = np.ascontiguousarray(t, dtype=np.int64)
    xc = np.ascontiguousarray(x, dtype=np.uint16)
    yc = np.ascontiguousarray(y, dtype=np.uint16)
    pc = np.ascontiguousarray(p, dtype=np.uint8)
    if tc.ndim != 1 or not (tc.shape == xc.shape == yc.shape == pc.shape):
        raise DataError(
            "event columns t, x, y, p must be 1-D and of equal length, got shapes "
            f"{tc.shape}, {xc.shape}, {yc.shape}, {pc.shape}"
        )
    return tc, xc, yc, pc


def _check_range(v: NDArray[np.uint16], limit: int, name: str) -> None:
    m = int(v.max())
    if m >= limit:
        raise DataError(f"event {name} = {m} outside the sensor (size {limit})")


def _check_bins(window_ns: int, n_bins: int) -> None:
    if int(n_bins) < 1:
        raise ConfigError(f"must be >= 1, got {n_bins}", field="n_bins")
    if int(window_ns) < int(n_bins):
        raise ConfigError(f"must be >= n_bins ({n_bins}) ns, got {window_ns}", field="window_ns")


def _check_hw(hw: tuple[int, int], name: str) -> tuple[int, int]:
    h, w = (int(v) for v in hw)
    if h < 1 or w < 1 or h > 65535 or w > 65535:
        raise ConfigError(f"must be two sizes in 1..65535, got {hw}", field=name)
    return h, w


def polarity_counts(
    events: NDArray[np.void], edges: NDArray[np.int64], width: int, height: int
) -> NDArray[np.uint8]:
    """Per window ``[edges[i], edges[i+1])`` and pixel, the number of ON and of OFF events
    (channel 0 = ON, 1 = OFF), saturating at 255. ``(n, 2, H, W)`` uint8; events outside every
    window are not counted."""
    n_win = len(edges) - 1
    if n_win <= 0:
        return np.empty((0, 2, height, width), np.uint8)
    win = np.searchsorted(edges, events["t"], side="right") - 1
    keep = (win >= 0) & (win < n_win)
    ev, win = events[keep], win[keep]
    if len(ev):
        _check_range(ev["x"], width, "x")
        _check_range(ev["y"], height, "y")
    pol = (ev["p"] == 0).astype(np.int64)  # 0 = ON, 1 = OFF
    flat = ((win * 2 + pol) * height + ev["y"].astype(np.int64)) * width + ev["x"].astype(np.int64)
    counts = np.bincount(flat, minlength=n_win * 2 * height * width)
    return np.minimum(counts, 255).astype(np.uint8).reshape(n_win, 2, height, width)
