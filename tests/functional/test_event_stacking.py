"""Event stacking against a loop reference, tonic's ToFrame, and edge cases."""

from __future__ import annotations

import numpy as np
import pytest

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.errors import ConfigError, DataError
from mitas_data.functional import (
    DEFAULT_EVENT_SCALE,
    bin_edges,
    signed_event_counts,
    split_events,
    stack_events,
)


def reference_counts(t, x, y, p, starts, window_ns, n_bins, sensor_hw, out_hw):
    """Straightforward loops: for each window, each event, find its bin by scanning the edges."""
    h_in, w_in = sensor_hw
    h_out, w_out = out_hw
    out = np.zeros((len(starts), n_bins, h_out, w_out), dtype=np.int64)
    for k, s in enumerate(starts):
        edges = [s + -((-b * window_ns) // n_bins) for b in range(n_bins + 1)]
        for i in range(len(t)):
            for b in range(n_bins):
                if edges[b] <= t[i] < edges[b + 1]:
                    oy = int(y[i]) * h_out // h_in
                    ox = int(x[i]) * w_out // w_in
                    out[k, b, oy, ox] += 1 if p[i] else -1
    return out


def random_events(rng, n, t_max, sensor_hw):
    t = np.sort(rng.integers(0, t_max, n)).astype(np.int64)
    x = rng.integers(0, sensor_hw[1], n).astype(np.uint16)
    y = rng.integers(0, sensor_hw[0], n).astype(np.uint16)
    p = rng.integers(0, 2, n).astype(np.uint8)
    return t, x, y, p


@pytest.mark.parametrize(
    ("window_ns", "n_bins", "sensor_hw", "out_hw"),
    [
        (3000, 16, (48, 64), (12, 16)),  # divisible window, integer factor
        (1000, 7, (23, 37), (5, 7)),  # ceil edges, non-integer factor
        (640, 4, (10, 10), (10, 10)),  # full resolution
        (500, 3, (9, 13), (20, 30)),  # output finer than sensor
    ],
)
def test_matches_loop_reference(window_ns, n_bins, sensor_hw, out_hw):
    rng = np.random.default_rng(window_ns + n_bins)
    t, x, y, p = random_events(rng, 3000, 6000, sensor_hw)
    # overlapping, disjoint, partly outside the events
    starts = np.array([-400, 0, 1000, 1000 + window_ns // 2, 5500], dtype=np.int64)
    got = signed_event_counts(
        t, x, y, p, starts_ns=starts, window_ns=window_ns, n_bins=n_bins,
        sensor_hw=sensor_hw, out_hw=out_hw,
    )  # fmt: skip
    ref = reference_counts(t, x, y, p, starts, window_ns, n_bins, sensor_hw, out_hw)
    np.testing.assert_array_equal(got, ref)
    frames = stack_events(
        t, x, y, p, starts_ns=starts, window_ns=window_ns, n_bins=n_bins,
        sensor_hw=sensor_hw, out_hw=out_hw, scale=0.1,
    )  # fmt: skip
    np.testing.assert_allclose(frames, np.clip(0.1 * ref, -0.5, 0.5), rtol=1e-6, atol=1e-7)
    assert frames.dtype == np.float32


def test_events_on_bin_edges_go_to_the_later_bin():
    window_ns, n_bins, start = 60_000_000, 16, 1_000_000_000
    edges = bin_edges(start, window_ns=window_ns, n_bins=n_bins)
    assert np.all(np.diff(edges) == 3_750_000)
    t = edges.copy()  # one ON event exactly on every edge, including the window end
    n = t.size
    x = np.arange(n, dtype=np.uint16)
    y = np.zeros(n, dtype=np.uint16)
    p = np.ones(n, dtype=np.uint8)
    c = signed_event_counts(
        t, x, y, p, starts_ns=[start], window_ns=window_ns, n_bins=n_bins,
        sensor_hw=(1, n), out_hw=(1, n),
    )[0]  # fmt: skip
    for b in range(n_bins):  # the event on edge b sits in bin b and nowhere else
        assert c[b, 0, b] == 1
        assert c[b].sum() == 1
    assert c[:, 0, n_bins].sum() == 0  # the event at start + L belongs to the next window
    nxt = signed_event_counts(
        t, x, y, p, starts_ns=[int(edges[-1])], window_ns=window_ns, n_bins=n_bins,
        sensor_hw=(1, n), out_hw=(1, n),
    )[0]  # fmt: skip
    assert nxt[0, 0, n_bins] == 1


def test_every_event_in_exactly_one_bin():
    rng = np.random.default_rng(3)
    t, x, y, _ = random_events(rng, 5000, 10_000, (30, 40))
    p = np.ones_like(x, dtype=np.uint8)
    for window_ns, n_bins in [(999, 16), (1000, 16), (7, 7), (10_000, 1)]:
        c = signed_event_counts(
            t, x, y, p, starts_ns=[0, 2500], window_ns=window_ns, n_bins=n_bins,
            sensor_hw=(30, 40), out_hw=(3, 4),
        )  # fmt: skip
        for k, s in enumerate([0, 2500]):
            inside = int(np.count_nonzero((t >= s) & (t < s + window_ns)))
            assert int(c[k].sum()) == inside


def test_empty_windows_and_empty_input():
    rng = np.random.default_rng(4)
    t, x, y, p = random_events(rng, 100, 1000, (8, 8))
    kw = dict(window_ns=100, n_bins=4, sensor_hw=(8, 8), out_hw=(4, 4))
    out = stack_events(t, x, y, p, starts_ns=[5000, -5000], **kw)
    assert out.shape == (2, 4, 4, 4)
    assert not out.any()
    empty = np.zeros(0, np.int64), np.zeros(0, np.uint16), np.zeros(0, np.uint16), np.zeros(0)
    out = stack_events(*empty, starts_ns=[0], **kw)
    assert out.shape == (1, 4, 4, 4) and not out.any()
    assert stack_events(t, x, y, p, starts_ns=np.zeros(0, np.int64), **kw).shape == (0, 4, 4, 4)


@pytest.mark.parametrize("polarity", [0, 1])
def test_single_event(polarity):
    t = np.array([1234], np.int64)
    x, y = np.array([639], np.uint16), np.array([0], np.uint16)
    p = np.array([polarity], np.uint8)
    out = stack_events(
        t, x, y, p, starts_ns=[1000], window_ns=1600, n_bins=16, sensor_hw=(480, 640)
    )[0]
    assert out.shape == (16, 120, 160)
    sign = 1.0 if polarity else -1.0
    assert out[2, 0, 159] == pytest.approx(sign * DEFAULT_EVENT_SCALE)  # (1234-1000)//100 = 2
    assert np.count_nonzero(out) == 1


def test_result_is_clipped_and_signed():
    n = 50
    t = np.arange(n, dtype=np.int64)
    x = np.zeros(n, np.uint16)
    y = np.zeros(n, np.uint16)
    on = stack_events(t, x, y, np.ones(n, np.uint8), starts_ns=[0], window_ns=n, n_bins=1,
                      sensor_hw=(2, 2), out_hw=(2, 2))  # fmt: skip
    off = stack_events(t, x, y, np.zeros(n, np.uint8), starts_ns=[0], window_ns=n, n_bins=1,
                       sensor_hw=(2, 2), out_hw=(2, 2))  # fmt: skip
    assert on[0, 0, 0, 0] == 0.5 and off[0, 0, 0, 0] == -0.5
    mixed = np.array([1, 0] * (n // 2), np.uint8)
    zero = stack_events(t, x, y, mixed, starts_ns=[0], window_ns=n, n_bins=1,
                        sensor_hw=(2, 2), out_hw=(2, 2))  # fmt: skip
    assert not zero.any()


def test_unsorted_and_malformed_input_rejected():
    t = np.array([0, 5, 3, 9], np.int64)
    xy = np.zeros(4, np.uint16)
    p = np.ones(4, np.uint8)
    kw = dict(starts_ns=[0], window_ns=16, n_bins=16, sensor_hw=(4, 4), out_hw=(4, 4))
    with pytest.raises(DataError, match=r"not sorted.*index 2"):
        stack_events(t, xy, xy, p, **kw)
    ts = np.sort(t)
    with pytest.raises(DataError, match="x = 4 outside"):
        stack_events(ts, np.full(4, 4, np.uint16), xy, p, **kw)
    with pytest.raises(DataError, match="y = 9 outside"):
        stack_events(ts, xy, np.full(4, 9, np.uint16), p, **kw)
    with pytest.raises(DataError, match="polarity"):
        stack_events(ts, xy, xy, np.full(4, 2, np.uint8), **kw)
    with pytest.raises(DataError, match="equal length"):
        stack_events(ts, xy[:3], xy, p, **kw)
    with pytest.raises(ConfigError, match="n_bins"):
        stack_events(ts, xy, xy, p, **{**kw, "n_bins": 0})
    with pytest.raises(DataError, match="dtype"):
        split_events(np.zeros(3, dtype=[("t", "<i8")]))


def test_split_events_gives_contiguous_columns():
    ev = np.zeros(5, dtype=EVENT_DTYPE)
    ev["t"] = np.arange(5)
    ev["x"] = 7
    t, x, y, p = split_events(ev)
    assert all(a.flags.c_contiguous for a in (t, x, y, p))
    assert t.dtype == np.int64 and x.dtype == np.uint16 and p.dtype == np.uint8
    assert (x == 7).all()


@pytest.mark.parametrize(("sensor_hw", "out_hw"), [((48, 64), (48, 64)), ((48, 64), (12, 16))])
def test_equals_tonic_to_frame_with_fixed_time_windows(sensor_hw, out_hw):
    tonic = pytest.importorskip("tonic")
    rng = np.random.default_rng(11)
    t, x, y, p = random_events(rng, 20_000, 1_000_000, sensor_hw)
    window_ns, n_bins = 60_000, 16
    starts = np.array([0, 60_000, 333_333, 940_000], np.int64)
    ours = signed_event_counts(
        t, x, y, p, starts_ns=starts, window_ns=window_ns, n_bins=n_bins,
        sensor_hw=sensor_hw, out_hw=out_hw,
    )  # fmt: skip
    # tonic bins at the resolution it is given: hand it the events already at output pixels.
    ev = np.zeros(t.size, dtype=[("t", "<i8"), ("x", "<i8"), ("y", "<i8"), ("p", "<i8")])
    ev["t"] = t
    ev["x"] = x.astype(np.int64) * out_hw[1] // sensor_hw[1]
    ev["y"] = y.astype(np.int64) * out_hw[0] // sensor_hw[0]
    ev["p"] = p
    for k, s in enumerate(starts):
        to_frame = tonic.transforms.ToFrame(
            sensor_size=(out_hw[1], out_hw[0], 2),
            time_window=window_ns // n_bins,
            start_time=int(s),
            end_time=int(s) + window_ns,
        )
        frames = to_frame(ev.copy())  # [n_bins, 2, H, W], channel 1 = ON
        assert frames.shape == (n_bins, 2, *out_hw)
        ref = frames[:, 1].astype(np.int64) - frames[:, 0].astype(np.int64)
        np.testing.assert_array_equal(ours[k], ref)


def test_polarity_counts_windows_polarity_and_saturation() -> None:
    """Half-open windows, ON in channel 0 and OFF in 1, counts saturate at 255, events outside
    every window are not counted."""
    from mitas_data.functional import polarity_counts

    ev = np.zeros(300 + 4, EVENT_DTYPE)
    ev["t"] = [5] + [10] * 300 + [19, 20, 30]  # 5: before; 30: at the last edge (excluded)
    ev["x"], ev["y"] = 2, 1
    ev["p"] = [1] + [1] * 300 + [0, 0, 1]
    out = polarity_counts(ev, np.array([10, 20, 30], np.int64), 4, 3)
    assert out.shape == (2, 2, 3, 4) and out.dtype == np.uint8
    assert out[0, 0, 1, 2] == 255 and out[0, 1, 1, 2] == 1  # 300 ON saturate; one OFF at 19
    assert out[1, 1, 1, 2] == 1 and out[1, 0].sum() == 0  # OFF at 20 opens window 1
    assert int(out.astype(int).sum()) == 255 + 1 + 1
