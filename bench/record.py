"""Benchmark: recording the paper rig's full data rate live, from dry-run sources, on one core.

Workload: the recording loop of ``mitas record --rig`` (source threads, bounded queues, one
writer, 15 Hz control loop with the simulated arm and its expert) fed by dry-run sources at the
paper rig's sizes and rates: wrist 640×480 RGB at 25 Hz (video file, JPEG q90 in the episode),
GelSight 320×240 at 25 Hz (raw 456×344 image folder, 15 % border crop), Evetac events on a
640×480 grid at ``--event-rates`` (default 1 M and 5 M events/s, uniform random) in 1 ms packets
plus 200 Hz integrated frames at 160×120 (downsample 4). The process is pinned to one CPU.

Figures per event rate:
- writer CPU: the writer thread's CPU time (``time.thread_time``) per second of data, and
  headroom = 1 / that (how many times real time the writer could sustain on its core);
- process CPU per second of data (sources + writer + control together);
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

from mitas_data.rig import load_rig_config, record_rig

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
    args = ap.parse_args()
    cpu = pin_one_core()
    print(f"pinned to CPU {cpu}; {args.duration:g} s per event rate")
    worst = float("inf")
    for rate in (float(r) for r in args.event_rates.split(",")):
        with tempfile.TemporaryDirectory() as tmp:
            root = Path(tmp)
            cfg = load_rig_config(make_media(root, rate))
            p0 = time.process_time()
            (ep,) = record_rig(cfg, root / "out", duration_s=args.duration)
            proc = (time.process_time() - p0) / ep.duration_s
            size = ep.path.stat().st_size / 1e6 if ep.path else 0.0
        wcpu = ep.writer_cpu_s / ep.duration_s
        head = 1.0 / wcpu if wcpu > 0 else float("inf")
        peak = max(ep.queue_peak.values())
        drops = {k: v.dropped for k, v in ep.streams.items() if v.dropped}
        events = ep.streams["evetac"]
        print(
            f"events {rate / 1e6:.0f} M/s: writer CPU {wcpu * 1e3:.0f} ms per s of data "
            f"(headroom {head:.1f}x), process CPU {proc:.0%} of the core, "
            f"queue peak {peak:.0%} (headroom {1 / max(peak, 1e-9):.0f}x), "
            f"file {size / ep.duration_s:.1f} MB/s, packets {events.written}, drops {drops or 0}, "
            f"late control steps {ep.late_steps}"
        )
        worst = min(worst, head)
    print(f"target: writer headroom >= {TARGET:g}x -> {'met' if worst >= TARGET else 'MISSED'}")
    print(f"writer_headroom_min: {worst:.1f}")


if __name__ == "__main__":
    main()
