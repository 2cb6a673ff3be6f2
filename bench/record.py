"""Benchmark: recording the paper rig's full data rate live, from dry-run sources, on one core.

Workload: the recording loop of ``mitas record --rig`` (source threads, bounded queues, one
writer, 15 Hz control loop with the simulated arm and its expert) fed by dry-run sources at the
paper rig's sizes and rates: wrist 640×480 RGB at 25 Hz (video file, JPEG q90 in the episode),
GelSight 320×240 at 25 Hz (raw 456×344 image folder, 15 % border crop), Evetac events on a
640×480 grid at ``--event-rates`` (default 1 M and 5 M events/s, uniform random) in 1 ms packets
plus 200 Hz integrated frames at 160×120 (downsample 4). The sources, the control loop and
the writer run in their own threads as in ``mitas record``; ``--pin`` puts them all on one CPU
(then the sources themselves may not keep up at high event rates, which the coverage shows).

Figures per event rate:
- coverage: per stream, samples written / samples the full rate gives in the recorded time (and
  for events, events written / events due): below 1 the sources did not deliver the full rate;
- writer CPU: the writer thread's CPU time (``time.thread_time``) per second of *full-rate data
  written* (the input bytes written over the full rate's input bytes per second), and headroom
  = 1 / that: how many times the paper rig's rate the writer sustains on one core;
- process CPU per second of recording (sources + writer + control together);
- queue headroom: 1 / the highest fill of any source's bounded queue (2 s deep); drops.

Run: ``PYTHONPATH=. .venv/bin/python bench/record.py [--duration S] [--event-rates 1e6,5e6]``.
The last line is ``writer_headroom_min: X`` (target ≥ 5).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import _camera_frame, _gel_frame, pin_one_core

from mitas_data.episode import EVENT_DTYPE, EpisodeReader
from mitas_data.rig import load_rig_config, record_rig

#: The paper rig's input per stream: (samples/s, input bytes per sample).
FULL_RATE = {
    "wrist": (25.0, 640 * 480 * 3),
    "gelsight": (25.0, 320 * 240 * 3),
    "evetac_frames": (200.0, 160 * 120),
}

TARGET = 5.0
MEDIA_S = 2.0


def make_media(root: Path, event_rate: float, seed: int = 0) -> Path:
    """Dry-run media at the paper rig's sizes, and a rig config that plays them."""
    rng = np.random.default_rng(seed)
    video = cv2.VideoWriter(
        str(root / "wrist.avi"), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (640, 480)
    )
    for k in range(int(MEDIA_S * 25)):
        video.write(_camera_frame(rng, 480, 640, k))
    video.release()
    (root / "gel").mkdir()
    for k in range(int(MEDIA_S * 25)):
        raw = np.full((344, 456, 3), 20, np.uint8)
        raw[52:292, 68:388] = _gel_frame(rng, 240, 320, k)
        cv2.imwrite(str(root / "gel" / f"{k:03d}.png"), raw)
    n = int(event_rate * MEDIA_S)
    t = np.sort(rng.integers(0, int(MEDIA_S * 1e6), n))
    np.savez(
        root / "ev.npz",
        x=rng.integers(0, 640, n).astype(np.uint16),
        y=rng.integers(0, 480, n).astype(np.uint16),
        t=t,
        p=rng.integers(0, 2, n).astype(np.uint8),
        width=np.int64(640),
        height=np.int64(480),
    )
    rig = root / "paper-dry.toml"
    rig.write_text(
        f'''name = "paper-rate-dry-run"
task = "key_insertion"
[robot]
kind = "sim"
[teleop]
kind = "expert"
[sources.wrist]
kind = "video"
path = "{root / "wrist.avi"}"
[sources.gelsight]
kind = "images"
path = "{root / "gel"}"
rate_hz = 25.0
crop = 0.15
[sources.evetac]
kind = "event_file"
path = "{root / "ev.npz"}"
frames_hz = 200.0
downsample = 4
'''
    )
    return rig


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=4.0, help="seconds recorded per rate")
    ap.add_argument("--event-rates", default="1e6,5e6", help="events/s, comma separated")
    ap.add_argument("--pin", action="store_true", help="run every thread on one CPU")
    args = ap.parse_args()
    where = f"pinned to CPU {pin_one_core()}" if args.pin else "threads on any CPU"
    print(f"{where}; {args.duration:g} s per event rate")
    worst = float("inf")
    for rate in (float(r) for r in args.event_rates.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            cfg = load_rig_config(make_media(root, rate))
            p0 = time.process_time()
            (ep,) = record_rig(cfg, root / "out", duration_s=args.duration)
            proc = (time.process_time() - p0) / ep.duration_s
            if ep.path is None:
                raise SystemExit("bench/record.py: the recording kept no episode")
            size = ep.path.stat().st_size / 1e6
            with EpisodeReader(ep.path) as reader:
                n_events = len(reader.read_events())
        span = ep.duration_s
        cover = {s: ep.streams[s].written / (r * span) for s, (r, _) in FULL_RATE.items()}
        cover["evetac"] = n_events / (rate * span)
        written = sum(ep.streams[s].written * b for s, (_, b) in FULL_RATE.items())
        written += n_events * EVENT_DTYPE.itemsize
        full_per_s = sum(r * b for r, b in FULL_RATE.values()) + rate * EVENT_DTYPE.itemsize
        data_s = written / full_per_s  # seconds of full-rate data the writer handled
        wcpu = ep.writer_cpu_s / data_s
        head = 1.0 / wcpu if wcpu > 0 else float("inf")
        peak = max(ep.queue_peak.values())
        drops = {k: v.dropped for k, v in ep.streams.items() if v.dropped}
        print(
            f"events {rate / 1e6:.0f} M/s: coverage "
            + " ".join(f"{k} {v:.2f}" for k, v in cover.items())
            + f"\n  writer CPU {wcpu * 1e3:.0f} ms per s of full-rate data (headroom "
            f"{head:.1f}x), process CPU {proc:.0%} of a core, queue peak {peak:.0%} (headroom "
            f"{1 / max(peak, 1e-9):.0f}x), file {size / span:.1f} MB/s, drops {drops or 0}, "
            f"late control steps {ep.late_steps}"
        )
        worst = min(worst, head)
    print(f"target: writer headroom >= {TARGET:g}x -> {'met' if worst >= TARGET else 'MISSED'}")
    print(f"writer_headroom_min: {worst:.1f}")


if __name__ == "__main__":
    main()
