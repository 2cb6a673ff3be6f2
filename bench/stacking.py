"""Benchmark: stacking 20 M Evetac events into 16-bin windows, against tonic's ToFrame.

Workload (issue 3): 20 M events on a 640×480 sensor, sorted timestamps over 1 s, 60 ms windows
(17 of them, back to back) of 16 fixed bins of 3.75 ms, output 16×120×160 per window. tonic's
``ToFrame`` with fixed time windows runs on the same events in the same process; it bins at
sensor resolution (its only option), and its frames are block-summed afterwards (untimed) to
check that both saw exactly the same events. Single core: both are single-threaded numpy.

Run: ``PYTHONPATH=. .venv/bin/python bench/stacking.py [--events N] [--repeat R]``.
The last line is ``vs_tonic: R`` (tonic time / mitas time, best of the repeats).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mitas_data.functional import signed_event_counts, stack_events

SENSOR_HW = (480, 640)
OUT_HW = (120, 160)
WINDOW_NS = 60_000_000
N_BINS = 16
DURATION_NS = 1_000_000_000


def make_events(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Uniformly random events, sorted by time, as contiguous columns."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.integers(0, DURATION_NS, n, dtype=np.int64))
    x = rng.integers(0, SENSOR_HW[1], n, dtype=np.uint16)
    y = rng.integers(0, SENSOR_HW[0], n, dtype=np.uint16)
    p = rng.integers(0, 2, n, dtype=np.uint8)
    return t, x, y, p


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--events", type=int, default=20_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    import tonic  # bench/test-only dependency

    t, x, y, p = make_events(args.events, args.seed)
    starts = np.arange(0, DURATION_NS, WINDOW_NS, dtype=np.int64)
    out = f"{N_BINS}x{OUT_HW[0]}x{OUT_HW[1]}"
    print(f"events: {t.size:,}  sensor: {SENSOR_HW[1]}x{SENSOR_HW[0]}  windows: {starts.size} "
          f"x {N_BINS} bins of {WINDOW_NS / N_BINS / 1e6:.2f} ms  out: {out}")  # fmt: skip

    best = float("inf")
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        ours = stack_events(
            t, x, y, p, starts_ns=starts, window_ns=WINDOW_NS, n_bins=N_BINS,
            sensor_hw=SENSOR_HW, out_hw=OUT_HW,
        )  # fmt: skip
        best = min(best, time.perf_counter() - t0)
    n_in = int(np.count_nonzero(t < starts[-1] + WINDOW_NS))
    print(f"mitas stack_events: {best * 1e3:8.1f} ms  {n_in / best / 1e6:7.1f} Mev/s  "
          f"out {ours.shape} {ours.dtype}")  # fmt: skip

    # tonic: same events (structured array), one ToFrame per window with fixed edges.
    ev = np.empty(t.size, dtype=[("x", "<i8"), ("y", "<i8"), ("t", "<i8"), ("p", "<i8")])
    ev["t"], ev["x"], ev["y"], ev["p"] = t, x, y, p
    bounds = np.searchsorted(t, np.stack([starts, starts + WINDOW_NS], axis=1))
    slices = [ev[a:b] for a, b in bounds]
    transforms = [
        tonic.transforms.ToFrame(
            sensor_size=(SENSOR_HW[1], SENSOR_HW[0], 2),
            time_window=WINDOW_NS // N_BINS,
            start_time=int(s),
            end_time=int(s) + WINDOW_NS,
        )
        for s in starts
    ]
    best_tonic = float("inf")
    frames: list[np.ndarray] = []
    for _ in range(max(1, min(args.repeat, 2))):
        t0 = time.perf_counter()
        frames = [tf(sl) for tf, sl in zip(transforms, slices, strict=True)]
        best_tonic = min(best_tonic, time.perf_counter() - t0)
    print(f"tonic ToFrame:      {best_tonic * 1e3:8.1f} ms  {n_in / best_tonic / 1e6:7.1f} Mev/s  "
          f"out {len(frames)}x{frames[0].shape} {frames[0].dtype}")  # fmt: skip

    # Same events, same bins: block-sum tonic's full-resolution ON − OFF frames and compare.
    counts = signed_event_counts(
        t, x, y, p, starts_ns=starts, window_ns=WINDOW_NS, n_bins=N_BINS,
        sensor_hw=SENSOR_HW, out_hw=OUT_HW,
    )  # fmt: skip
    fy, fx = SENSOR_HW[0] // OUT_HW[0], SENSOR_HW[1] // OUT_HW[1]
    for k, f in enumerate(frames):
        signed = f[:, 1].astype(np.int64) - f[:, 0].astype(np.int64)
        ref = signed.reshape(N_BINS, OUT_HW[0], fy, OUT_HW[1], fx).sum(axis=(2, 4))
        if not np.array_equal(ref, counts[k]):
            raise SystemExit(f"mismatch with tonic in window {k}")
    print("check: counts equal tonic's block-summed frames in every window")
    print(f"vs_tonic: {best_tonic / best:.1f}")


if __name__ == "__main__":
    main()
