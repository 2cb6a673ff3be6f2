"""Prophesee EVT 3.0 (16-bit words) → events, vectorised with numpy; and an encoder for fixtures.

EVT 3.0 sends state changes, not events: the 4 high bits of a word give its type, the 12 low bits
its payload (`docs.prophesee.ai/stable/data/encoding_formats/evt3.html`):

=============  ====  ============================================================================
EVT_ADDR_Y     0x0   y (bits 0–10) of later events; bit 11 is the system type (ignored)
EVT_ADDR_X     0x2   one event at x (bits 0–10), polarity bit 11, the current y and time
VECT_BASE_X    0x3   base x (bits 0–10) and polarity (bit 11) of later vector words
VECT_12        0x4   events at base x + i for each set bit i of 12; base x += 12
VECT_8         0x5   events at base x + i for each set bit i of 8; base x += 8
EVT_TIME_LOW   0x6   low 12 bits of the 24-bit µs time
EVT_TIME_HIGH  0x8   high 12 bits of the 24-bit µs time (resets the low part); a drop of the
                     high part by ≥ 4085 is a wrap of the 24-bit clock (every 16.78 s)
EXT_TRIGGER    0xA   external trigger (skipped here, as are 0x7, 0xE, 0xF and reserved types)
=============  ====  ============================================================================

As in Prophesee's reference decoder, events before the first EVT_TIME_HIGH (or before a y or base
x is known) are dropped. :class:`Evt3State` carries the decoder state from one chunk of words to
the next (ROS ``EventPacket`` messages and file chunks split the stream anywhere).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import DataError

EVT_ADDR_Y = 0x0
EVT_ADDR_X = 0x2
VECT_BASE_X = 0x3
VECT_12 = 0x4
VECT_8 = 0x5
EVT_TIME_LOW = 0x6
CONTINUED_4 = 0x7
EVT_TIME_HIGH = 0x8
EXT_TRIGGER = 0xA
OTHERS = 0xE
CONTINUED_12 = 0xF

#: Span of the 24-bit µs clock.
TIME_LOOP_US = 1 << 24
#: A drop of the high 12 bits by at least this much is a clock wrap (Prophesee's threshold).
_LOOP_DROP = 4095 - 10
_BITS = np.arange(12, dtype=np.uint16)


@dataclass(slots=True)
class Evt3State:
    """Decoder state between chunks; -1 = not seen yet.

    Attributes:
        y: current y, px.
        base_x: current vector base x, px.
        polarity: polarity of vector words (0/1).
        time_high: last EVT_TIME_HIGH payload.
        time_low: low 12 bits since that EVT_TIME_HIGH (0 if none).
        loops: 24-bit clock wraps seen so far.
    """

    y: int = -1
    base_x: int = -1
    polarity: int = 0
    time_high: int = -1
    time_low: int = 0
    loops: int = 0

    def time_us(self) -> int | None:
        """The decoder's current time, µs since the first loop (None before any TIME_HIGH)."""
        if self.time_high < 0:
            return None
        return self.loops * TIME_LOOP_US + (self.time_high << 12) + self.time_low


def _last(mask: NDArray[np.bool_], ar: NDArray[np.int64]) -> NDArray[np.int64]:
    """Index of the last position ≤ i where ``mask`` holds, -1 where none."""
    idx = np.where(mask, ar, -1)
    np.maximum.accumulate(idx, out=idx)
    return idx


def _pick(idx: NDArray[np.int64], values: NDArray[np.int64], init: int) -> NDArray[np.int64]:
    """``values[idx]``, ``init`` where ``idx`` is -1."""
    return np.where(idx >= 0, values[np.maximum(idx, 0)], init)


def decode_evt3(
    words: NDArray[np.uint16], *, time_base_us: int = 0, state: Evt3State | None = None
) -> tuple[NDArray[np.int64], NDArray[np.uint16], NDArray[np.uint16], NDArray[np.uint8]]:
    """Decode EVT 3.0 words (native-order uint16) into CD events.

    Args:
        words: the 16-bit words, already in native byte order.
        time_base_us: added to every time, µs (the start of the 24-bit clock loop the words
            begin in, when known).
        state: carried decoder state, updated in place; None decodes from a blank state.

    Returns:
        ``(t_us int64, x uint16, y uint16, p uint8)`` in stream order; ``p`` is 1 for ON.
    """
    st = state if state is not None else Evt3State()
    w = np.asarray(words, np.uint16)
    if w.ndim != 1:
        raise DataError(f"EVT 3.0 words must be 1-D, got shape {w.shape}")
    n = len(w)
    if n == 0:
        empty = np.empty(0, np.int64)
        return empty, np.empty(0, np.uint16), np.empty(0, np.uint16), np.empty(0, np.uint8)
    typ = w >> 12
    pay = (w & 0xFFF).astype(np.int64)
    ar = np.arange(n, dtype=np.int64)

    # time: TIME_HIGH words set the base (with wraps), TIME_LOW the low bits until the next HIGH
    is_high = typ == EVT_TIME_HIGH
    is_tlow = is_high | (typ == EVT_TIME_LOW)
    highs = pay[is_high]
    prev = np.concatenate([[st.time_high], highs[:-1]]) if len(highs) else highs
    wraps = (prev >= 0) & (prev - highs >= _LOOP_DROP)
    loops = st.loops + np.cumsum(wraps)
    base_vals = np.zeros(n, np.int64)
    base_vals[is_high] = loops * TIME_LOOP_US + (highs << 12)
    init_base = -1 if st.time_high < 0 else st.loops * TIME_LOOP_US + (st.time_high << 12)
    low_vals = np.where(is_high, 0, pay)
    last_high, last_tlow = _last(is_high, ar), _last(is_tlow, ar)

    # rows and vector bases (x advances 12 or 8 per vector word after its VECT_BASE_X)
    is_ax, is_v12, is_v8 = typ == EVT_ADDR_X, typ == VECT_12, typ == VECT_8
    last_y, last_vb = _last(typ == EVT_ADDR_Y, ar), _last(typ == VECT_BASE_X, ar)
    inc = 12 * is_v12.astype(np.int64) + 8 * is_v8
    cum_excl = np.cumsum(inc) - inc

    # events: one row of up to 12 bits per emitting word, read out row-major (stream order)
    emit = np.flatnonzero(is_ax | is_v12 | is_v8)
    e_pay, ax, iv = pay[emit], is_ax[emit], last_vb[emit]
    base = _pick(last_high[emit], base_vals, init_base)
    low = _pick(last_tlow[emit], low_vals, st.time_low)
    y_at = _pick(last_y[emit], pay & 0x7FF, st.y)
    vb_start = _pick(iv, pay & 0x7FF, st.base_x)
    vb_cum = np.where(iv >= 0, cum_excl[np.maximum(iv, 0)], 0)
    base_x = np.where(vb_start >= 0, vb_start + cum_excl[emit] - vb_cum, -1)
    vpol = _pick(iv, pay >> 11, st.polarity)
    bits = np.where(ax, 1, np.where(is_v8[emit], e_pay & 0xFF, e_pay)).astype(np.uint16)
    mask = ((bits[:, None] >> _BITS) & 1).astype(bool)
    x0 = np.where(ax, e_pay & 0x7FF, base_x)
    ok = (base >= 0) & (y_at >= 0) & (x0 >= 0)
    rows, cols = np.nonzero(mask & ok[:, None])
    t = base[rows] + low[rows] + int(time_base_us)
    x = (x0[rows] + cols).astype(np.uint16)
    y = y_at[rows].astype(np.uint16)
    p = np.where(ax[rows], e_pay[rows] >> 11, vpol[rows]).astype(np.uint8)

    # carry the state
    if last_y[-1] >= 0:
        st.y = int(pay[last_y[-1]] & 0x7FF)
    if last_vb[-1] >= 0:
        iv_end = int(last_vb[-1])
        st.base_x = int((pay[iv_end] & 0x7FF) + cum_excl[-1] + inc[-1] - cum_excl[iv_end])
        st.polarity = int(pay[iv_end] >> 11)
    elif st.base_x >= 0:
        st.base_x += int(cum_excl[-1] + inc[-1])
    if len(highs):
        st.time_high, st.loops = int(highs[-1]), int(loops[-1])
    if last_tlow[-1] >= 0:
        st.time_low = int(low_vals[last_tlow[-1]])
    return t.astype(np.int64), x, y, p


def encode_evt3(
    t_us: NDArray[np.int64],
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    p: NDArray[np.integer],
    *,
    vectors: bool = True,
) -> NDArray[np.uint16]:
    """Encode CD events (sorted by time) as EVT 3.0 words, as a sensor would (for fixtures).

    Consecutive events of one time, row and polarity with increasing x less than 12 px apart
    become one VECT_BASE_X and VECT_12/VECT_8 words (``vectors=False``: EVT_ADDR_X only). A
    TIME_HIGH word is sent for every 4096 µs step, so clock wraps decode. Decoding the
    result with ``time_base_us = t_us[0] - t_us[0] % TIME_LOOP_US`` gives the events back.
    """
    t = np.asarray(t_us, np.int64)
    xs, ys, ps = (np.asarray(a, np.int64) for a in (x, y, p))
    n = len(t)
    if not (len(xs) == len(ys) == len(ps) == n):
        raise DataError("t, x, y, p must have equal lengths")
    if n and (t.min() < 0 or np.any(np.diff(t) < 0)):
        raise DataError("event times must be >= 0 and sorted")
    if n and (xs.min() < 0 or ys.min() < 0 or xs.max() > 2047 or ys.max() > 2047):
        raise DataError("EVT 3.0 coordinates must lie in 0..2047")
    out: list[int] = []
    high = low = cur_y = -1
    i = 0
    while i < n:
        ti, yi, pi = int(t[i]), int(ys[i]), int(ps[i] != 0)
        h, lo = ti >> 12, ti & 0xFFF
        if h != high:
            # every high step, as the sensor sends them: wraps are seen as drops of ~4095
            for step in range(high + 1 if high >= 0 else h, h + 1):
                out.append((EVT_TIME_HIGH << 12) | (step & 0xFFF))
            high, low = h, 0
            if lo != 0:
                out.append((EVT_TIME_LOW << 12) | lo)
                low = lo
        elif lo != low:
            out.append((EVT_TIME_LOW << 12) | lo)
            low = lo
        if yi != cur_y:
            out.append((EVT_ADDR_Y << 12) | yi)
            cur_y = yi
        j = i + 1  # the run i..j-1: same t, y, p, x increasing by 1..12
        while (
            vectors
            and j < n
            and t[j] == ti
            and ys[j] == yi
            and int(ps[j] != 0) == pi
            and 0 < xs[j] - xs[j - 1] <= 12
        ):
            j += 1
        if j - i == 1:
            out.append((EVT_ADDR_X << 12) | (pi << 11) | int(xs[i]))
        else:
            bx = int(xs[i])
            out.append((VECT_BASE_X << 12) | (pi << 11) | bx)
            run = xs[i:j]
            k = 0
            while k < len(run):
                span = 8 if run[-1] < bx + 8 else 12
                bits = 0
                while k < len(run) and run[k] < bx + span:
                    bits |= 1 << int(run[k] - bx)
                    k += 1
                out.append(((VECT_8 if span == 8 else VECT_12) << 12) | bits)
                bx += span
        i = j
    return np.array(out, np.uint16)
