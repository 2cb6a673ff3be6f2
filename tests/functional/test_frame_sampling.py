"""Frame sampling at sensor rates against the control rate, resizing and value mapping."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.errors import DataError
from mitas_data.functional import (
    event_frames_to_signed,
    latest_at_or_before,
    resize_frames,
    sample_times,
    stack_unit,
)

MS = 1_000_000


def brute_latest(frame_ns, q):
    best = -1
    for i, f in enumerate(frame_ns):
        if f <= q:
            best = i
    return best


def test_sample_times_span_the_closed_window():
    st = sample_times([100 * MS, 500 * MS], window_ns=60 * MS, n=2)
    np.testing.assert_array_equal(st, [[40 * MS, 100 * MS], [440 * MS, 500 * MS]])
    st16 = sample_times([60 * MS], window_ns=60 * MS, n=16)[0]
    assert st16[0] == 0 and st16[-1] == 60 * MS and np.all(np.diff(st16) == 4 * MS)
    np.testing.assert_array_equal(sample_times([7], window_ns=60 * MS, n=1), [[7]])


def test_25hz_frames_against_15hz_control():
    t0 = 1_700_000_000 * 10**9  # an absolute epoch, like real recordings
    frames = t0 + 3 * MS + np.arange(100, dtype=np.int64) * 40 * MS  # 25 Hz, 3 ms phase
    obs = t0 + (np.arange(40, dtype=np.int64) * 10**9) // 15 + 70 * MS  # 15 Hz control
    st = sample_times(obs, window_ns=60 * MS, n=2)
    idx = latest_at_or_before(frames, st)
    for i in range(obs.size):
        for k in range(2):
            assert idx[i, k] == brute_latest(frames, st[i, k])
            assert frames[idx[i, k]] <= st[i, k] < frames[idx[i, k]] + 40 * MS
    # 60 ms apart at 25 Hz: the two samples never pick the same frame
    assert np.all(idx[:, 1] > idx[:, 0])
    # one case by hand: obs at t0+270 ms samples t0+210 and t0+270 → frames at 203 and 243 ms
    i = int(np.flatnonzero(obs == t0 + 270 * MS)[0])  # k = 3: 3/15 s + 70 ms
    np.testing.assert_array_equal(frames[idx[i]] - t0, [203 * MS, 243 * MS])


def test_frame_stamped_exactly_at_sample_time_is_taken():
    frames = np.array([0, 40, 80], np.int64) * MS
    assert latest_at_or_before(frames, [80 * MS])[0] == 2
    assert latest_at_or_before(frames, [80 * MS - 1])[0] == 1


def test_before_first_frame_policy():
    frames = np.array([100, 140], np.int64) * MS
    q = np.array([[40, 100]], np.int64) * MS
    np.testing.assert_array_equal(latest_at_or_before(frames, q), [[0, 0]])
    with pytest.raises(DataError, match="before the stream's first frame"):
        latest_at_or_before(frames, q, before_first="error")
    with pytest.raises(DataError, match="no frames"):
        latest_at_or_before(np.zeros(0, np.int64), q)
    with pytest.raises(DataError, match="not sorted"):
        latest_at_or_before(np.array([5, 3], np.int64), q)


def test_resize_frames():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (3, 120, 160, 3), dtype=np.uint8)
    out = resize_frames(rgb, (128, 128))
    assert out.shape == (3, 128, 128, 3) and out.dtype == np.uint8
    assert resize_frames(rgb, (120, 160)) is rgb
    flat = np.full((2, 480, 640), 77, np.uint8)
    small = resize_frames(flat, (120, 160))
    assert small.shape == (2, 120, 160) and (small == 77).all()
    # area downsample by 4 is the block mean
    block = rng.integers(0, 256, (1, 8, 8), dtype=np.uint8)
    got = resize_frames(block, (2, 2))[0].astype(float)
    want = block[0].reshape(2, 4, 2, 4).mean(axis=(1, 3))
    assert np.abs(got - want).max() <= 0.5 + 1e-9


def test_stack_unit_channel_order_and_range():
    f = np.zeros((2, 4, 5, 3), np.uint8)
    f[0, ..., 0] = 255  # frame 0 red
    f[1, ..., 2] = 51  # frame 1 blue
    out = stack_unit(f)
    assert out.shape == (6, 4, 5) and out.dtype == np.float32
    assert (out[0] == 1.0).all() and (out[1:5] == 0).all()
    np.testing.assert_allclose(out[5], 0.2, rtol=1e-6)


def test_event_frames_map_127_to_zero():
    v = np.array([[127, 142, 112, 0, 255]], np.uint8)
    out = event_frames_to_signed(v)[0]
    np.testing.assert_allclose(out, [0.0, 15 / 255, -15 / 255, -127 / 255, 0.5], rtol=1e-6)
    assert out.min() >= -0.5 and out.max() <= 0.5
