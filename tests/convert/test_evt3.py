"""EVT 3.0: the vectorised decoder against a per-word reference, and encoder round trips."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.convert.evt3 import (
    EVT_ADDR_X,
    EVT_ADDR_Y,
    EVT_TIME_HIGH,
    EVT_TIME_LOW,
    EXT_TRIGGER,
    TIME_LOOP_US,
    VECT_8,
    VECT_12,
    VECT_BASE_X,
    Evt3State,
    decode_evt3,
    encode_evt3,
)
from mitas_data.errors import DataError


def reference_decode(words: np.ndarray) -> list[tuple[int, int, int, int]]:
    """Word by word, after Prophesee's sample decoder (time base with loop detection)."""
    out = []
    y = base_x = -1
    pol = 0
    time_base = -1
    cur_time = 0
    loops = 0
    for wd in words.tolist():
        typ, pay = wd >> 12, wd & 0xFFF
        if typ == EVT_ADDR_Y:
            y = pay & 0x7FF
        elif typ == EVT_ADDR_X:
            if time_base >= 0 and y >= 0:
                out.append((cur_time, pay & 0x7FF, y, pay >> 11))
        elif typ == VECT_BASE_X:
            base_x, pol = pay & 0x7FF, pay >> 11
        elif typ in (VECT_12, VECT_8):
            nbits = 12 if typ == VECT_12 else 8
            if time_base >= 0 and y >= 0 and base_x >= 0:
                for i in range(nbits):
                    if pay >> i & 1:
                        out.append((cur_time, base_x + i, y, pol))
            if base_x >= 0:
                base_x += nbits
        elif typ == EVT_TIME_HIGH:
            new = (pay << 12) + loops * TIME_LOOP_US
            if time_base > new and time_base - new >= (4095 << 12) - (10 << 12):
                new += TIME_LOOP_US
                loops += 1
            time_base = cur_time = new
        elif typ == EVT_TIME_LOW and time_base >= 0:
            cur_time = time_base + pay
    return out


def random_events(rng: np.random.Generator, n: int, span_us: int) -> tuple[np.ndarray, ...]:
    """Bursty events: runs of neighbouring x on one row and time (so vectors occur)."""
    t = np.sort(rng.integers(5_000, 5_000 + span_us, n))
    t = np.repeat(t[: n // 4], 4)[:n]  # several events per µs
    t = np.sort(t)
    y = np.repeat(rng.integers(0, 720, n // 4 + 1), 4)[:n]
    x0 = np.repeat(rng.integers(0, 1200, n // 4 + 1), 4)[:n]
    x = x0 + np.tile([0, 1, 5, 11], n // 4 + 1)[:n] + rng.integers(0, 2, n) * 13
    p = np.repeat(rng.integers(0, 2, n // 4 + 1), 4)[:n]
    return t, x, y, p


def as_tuples(*arrays: np.ndarray) -> list[tuple[int, ...]]:
    return list(zip(*(a.tolist() for a in arrays), strict=True))


@pytest.mark.parametrize("vectors", [True, False])
def test_round_trip_over_a_clock_wrap(vectors: bool) -> None:
    rng = np.random.default_rng(3)
    t, x, y, p = random_events(rng, 4000, span_us=40_000_000)  # 40 s: two 24-bit wraps
    words = encode_evt3(t, x, y, p, vectors=vectors)
    kinds = set((words >> 12).tolist())
    assert (VECT_12 in kinds and VECT_8 in kinds and VECT_BASE_X in kinds) == vectors
    dt, dx, dy, dp = decode_evt3(words)
    assert dt.dtype == np.int64 and dx.dtype == np.uint16 and dp.dtype == np.uint8
    np.testing.assert_array_equal(dt, t)
    np.testing.assert_array_equal(dx, x)
    np.testing.assert_array_equal(dy, y)
    np.testing.assert_array_equal(dp, p)
    assert as_tuples(dt, dx, dy, dp) == reference_decode(words)


def test_random_words_match_the_reference() -> None:
    """Arbitrary word soup (every type, events before any state, empty vectors, triggers)."""
    rng = np.random.default_rng(7)
    types = np.array([0x0, 0x2, 0x3, 0x4, 0x5, 0x6, 0x7, 0x8, 0xA, 0xE, 0xF, 0x1])
    for trial in range(20):
        n = int(rng.integers(1, 3000))
        typ = rng.choice(
            types, n, p=[0.1, 0.2, 0.1, 0.15, 0.1, 0.15, 0.02, 0.1, 0.03, 0.02, 0.02, 0.01]
        )
        pay = rng.integers(0, 4096, n)
        # TIME_HIGH values mostly increase, sometimes wrap
        highs = (np.cumsum(rng.integers(0, 3, n)) * (1 + trial % 3) * 97) % 4096
        pay = np.where(typ == EVT_TIME_HIGH, highs, pay)
        words = ((typ << 12) | pay).astype(np.uint16)
        got = as_tuples(*decode_evt3(words, time_base_us=0))
        assert got == reference_decode(words), trial


def test_state_carries_across_chunks() -> None:
    rng = np.random.default_rng(5)
    t, x, y, p = random_events(rng, 3000, span_us=20_000_000)
    words = encode_evt3(t, x, y, p)
    whole = as_tuples(*decode_evt3(words))
    state = Evt3State()
    parts: list[tuple[int, ...]] = []
    cuts = np.sort(rng.integers(0, len(words), 30))
    for chunk in np.split(words, cuts):
        parts += as_tuples(*decode_evt3(chunk, state=state))
    assert parts == whole
    assert state.time_us() == t[-1]


def test_time_base_and_skipped_words() -> None:
    words = np.array(
        [
            (EVT_ADDR_X << 12) | 5,  # before any time: dropped
            (EVT_TIME_HIGH << 12) | 2,
            (EVT_ADDR_X << 12) | 5,  # no y yet: dropped
            (EVT_ADDR_Y << 12) | 0x800 | 9,  # system-type bit is not part of y
            (EXT_TRIGGER << 12) | 0x101,
            (EVT_TIME_LOW << 12) | 7,
            (EVT_ADDR_X << 12) | 0x800 | 33,
            (VECT_BASE_X << 12) | 100,
            (VECT_8 << 12) | 0xF01,  # bits above 8 ignored
            (VECT_12 << 12) | 0x800,
        ],
        np.uint16,
    )
    t, x, y, p = decode_evt3(words, time_base_us=10 * TIME_LOOP_US)
    base = 10 * TIME_LOOP_US + (2 << 12) + 7
    assert as_tuples(t, x, y, p) == [(base, 33, 9, 1), (base, 100, 9, 0), (base, 119, 9, 0)]


def test_encoder_rejects_bad_events() -> None:
    with pytest.raises(DataError):
        encode_evt3(np.array([5, 3]), np.array([1, 1]), np.array([1, 1]), np.array([0, 0]))
    with pytest.raises(DataError):
        encode_evt3(np.array([5]), np.array([4096]), np.array([1]), np.array([0]))
    with pytest.raises(DataError):
        decode_evt3(np.zeros((2, 2), np.uint16))
