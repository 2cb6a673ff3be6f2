"""Benchmark: ``mitas viz`` of a 60 s sim episode on one core, and the .rrd size.

Workload: one simulated ``key_insertion`` episode (~4.3 s, the sim's rates and sizes: wrist JPEG
160×120 25 Hz, GelSight RGB 160×120 25 Hz lossless, Evetac 1 kHz event packets, event frames
160×120 200 Hz, ee_pose / action / gripper 15 Hz) is tiled in time with the episode writer into
``--duration`` s (default 60), so the content stays the sim's. Then, pinned to one CPU, best
of ``--repeat``:

- ``viz``: :func:`mitas_data.viz.visualize` to a ``.rrd`` (everything the command logs:
  images, GelSight difference JPEGs, event frames, raw events, activation, poses, actions);
- reference: decoding every stream of the episode with ``EpisodeReader`` (what any viewer must
  at least do), in the same run;
- ``rerun mcap convert`` of the same file (Rerun's own MCAP importer), when the CLI is there.

The default clock is this process's CPU time (all threads, so Rerun's encoder and file sink
count), which other jobs on a shared machine do not inflate; ``--clock wall`` for wall time.

Run: ``PYTHONPATH=. .venv/bin/python bench/viz.py [--duration S] [--repeat N]``.
The last lines are ``viz_s_per_60s: T`` (target ≤ 5) and ``rrd_over_episode: R`` (target ≤ 1.5).
"""

from __future__ import annotations

import argparse
import heapq
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_of, pin_one_core, set_clock

from mitas_data.episode import (
    EpisodeReader,
    EpisodeWriter,
    codec,
)


def _messages(ep: EpisodeReader, offset: int) -> list[tuple[int, str, int, Any]]:
    """Every message of ``ep`` decoded, shifted by ``offset`` ns: (log, stream, publish, data)."""
    out: list[tuple[int, str, int, Any]] = []
    for stream in ep.streams:
        if stream in ("wrist", "gelsight", "evetac_frames"):
            for m in ep.iter_messages(stream):
                out.append(
                    (
                        m.log_time + offset,
                        stream,
                        m.publish_time + offset,
                        ep._frame(stream, m, None),
                    )
                )
        elif stream == "evetac":
            for raw in ep.iter_raw("evetac"):
                _, ev = codec.decode_events(raw.data)
                ev = ev.copy()
                ev["t"] += offset
                out.append((raw.log_time + offset, stream, raw.publish_time + offset, ev))
        else:
            fn = {"ee_pose": codec.decode_pose, "action": codec.decode_action,
                  "gripper": codec.decode_gripper}[stream]  # fmt: skip
            for raw in ep.iter_raw(stream):
                out.append((raw.log_time + offset, stream, raw.publish_time + offset, fn(raw.data)))
    out.sort(key=lambda r: (r[0], r[1]))
    return out


def tile_episode(src: Path, dst: Path, duration_s: float) -> Path:
    """Write ``dst``: ``src`` repeated back to back until ``duration_s`` of data."""
    with EpisodeReader(src) as ep:
        span = ep.end_ns - ep.start_ns + 10_000_000
        tiles = -(-int(duration_s * 1e9) // span)
        ref_g, ref_e = ep.reference("gelsight"), ep.reference("evetac")
        with EpisodeWriter(
            dst, info=ep.info, sensors=ep.sensors, calibration=ep.calibration, overwrite=True
        ) as w:
            if ref_g is not None:
                w.add_reference("gelsight", ref_g)
            if ref_e is not None:
                w.add_reference("evetac", ref_e)
            msgs = heapq.merge(*(_messages(ep, k * span) for k in range(tiles)))
            for log, stream, pub, data in msgs:
                if stream in ("wrist", "gelsight", "evetac_frames"):
                    w.write_image(stream, log, data, publish_ns=pub)
                elif stream == "evetac":
                    w.write_events(log, data, publish_ns=pub)
                elif stream == "ee_pose":
                    w.write_pose(log, position_m=data[1], orientation_xyzw=data[2], publish_ns=pub)
                elif stream == "action":
                    w.write_action(log, data[1], publish_ns=pub)
                else:
                    w.write_gripper(log, width_m=data[1], force_n=data[2], closed=data[3],
                                    publish_ns=pub)  # fmt: skip
            w.set_outcome(success=ep.success)
    return dst


def decode_all(path: Path) -> int:
    """Decode every stream (the reference); returns the number of frames + events."""
    n = 0
    with EpisodeReader(path) as ep:
        for s in ("wrist", "gelsight", "evetac_frames"):
            for _ in ep.iter_images(s):
                n += 1
        n += len(ep.read_events())
        ep.read_poses(), ep.read_actions(), ep.read_gripper()
    return n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds of episode")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    args = ap.parse_args()
    set_clock(args.clock)
    cpu = pin_one_core()
    import rerun  # noqa: F401  (import cost is not the command's work per episode)

    from mitas_data.sim import record_sim
    from mitas_data.viz import visualize

    with tempfile.TemporaryDirectory(prefix="bench-viz-") as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        (one,) = record_sim(d / "sim", episodes=1, seed=0)
        ep = tile_episode(one.path, d / "long.mcap", args.duration)
        with EpisodeReader(ep) as r:
            dur = (r.end_ns - r.start_ns) / 1e9
            counts = {s: v.count for s, v in r.streams.items()}
            n_events = len(r.read_events())
        size = ep.stat().st_size
        print(f"episode: {dur:.1f} s, {size / 1e6:.1f} MB, {n_events} events, counts {counts}")
        print(
            f"  (made in {time.perf_counter() - t0:.1f} s; pinned to CPU {cpu}, {args.clock} clock)"
        )
        rrd = d / "long.rrd"
        t_viz, _ = best_of(args.repeat, lambda: visualize([ep], save=rrd, overwrite=True))
        rrd_size = rrd.stat().st_size
        t_ref, _ = best_of(args.repeat, lambda: decode_all(ep))
        print(f"viz:            {t_viz:6.2f} s   ({dur / t_viz:5.1f}x real time)")
        print(f"decode all:     {t_ref:6.2f} s   (reference; viz / decode = {t_viz / t_ref:.2f})")
        rerun_cli = Path(sys.executable).with_name("rerun")
        if rerun_cli.exists() and shutil.which("taskset"):
            conv = d / "convert.rrd"
            t1 = time.perf_counter()
            cmd = [str(rerun_cli), "mcap", "convert", str(ep), "-o", str(conv)]
            proc = subprocess.run(
                ["taskset", "-c", str(cpu), *cmd], capture_output=True, text=True, timeout=600
            )
            wall = time.perf_counter() - t1
            if proc.returncode == 0 and conv.exists():
                print(f"rerun mcap convert: {wall:6.2f} s wall, {conv.stat().st_size / 1e6:.1f} MB "
                      f"({conv.stat().st_size / size:.2f}x episode)")  # fmt: skip
            else:
                print(f"rerun mcap convert failed: {proc.stderr.strip()[-300:]}")
        print(f"rrd: {rrd_size / 1e6:.1f} MB for a {size / 1e6:.1f} MB episode")
        print(f"viz_s_per_60s: {t_viz * 60.0 / dur:.2f}")
        print(f"rrd_over_episode: {rrd_size / size:.3f}")


if __name__ == "__main__":
    main()
