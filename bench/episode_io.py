"""Benchmark: writing and reading episode files at the real rig's data rates, on one core.

Workload: ``--duration`` s (default 20) of the paper's rig (``bench/_common.py``): wrist RGB
640×480 25 Hz (JPEG q90), GelSight 320×240 RGB 25 Hz (RawImage), Evetac 1 kHz packets at
``--event-rate`` events/s mean (default 500 k; bursty), event frames 160×120 200 Hz, and
ee_pose / action / gripper 15 Hz. Timing runs pinned to one CPU, best of ``--repeat``, warm page
cache for every read (the episode and the references were just written). The default clock is
this process's CPU time (user + sys), so other jobs on a shared machine do not distort the
figures; it leaves out waiting for the disk (fsync), which ``--clock wall`` includes.

Figures:
- writer: input MB/s (raw pixels + EVENT_DTYPE events handed to ``EpisodeWriter``), file MB/s,
  and headroom = seconds of data / seconds to write them (close and fsync included);
  a flat-file write of the same input bytes is the reference.
- reader, lossless streams (gelsight, evetac_frames, evetac): decoded MB/s against
  ``np.fromfile`` of a flat binary file holding exactly the decoded bytes, in the same run.
  The target (≥ 0.5 of the reference) is for the streams stored uncompressed (gelsight and
  evetac; ``evetac_frames`` is lz4 by default): ``read_vs_raw`` is the worst of them; the raw
  Evetac events have their own target (≥ 0.8, ``evetac_read_vs_raw``).
- reader, JPEG stream: decoded frames/s, × real time, and vs ``cv2.imdecode`` of the same bytes.
- a breakdown of where write and read time goes (per second of data), to locate a missed target.

Run: ``PYTHONPATH=. .venv/bin/python bench/episode_io.py [--duration S] [--repeat N] [--json]``.
The last lines are ``write_headroom: X``, ``read_vs_raw: R``, ``evetac_read_vs_raw: E`` and
``jpeg_read_x_realtime: J``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from functools import partial
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import (
    RATES_HZ,
    RigData,
    best_of,
    make_rig_data,
    now,
    pin_one_core,
    sensors,
    set_clock,
)
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from mitas_data.episode import EpisodeInfo, EpisodeReader, EpisodeWriter, codec
from mitas_data.episode import index as index_module
from mitas_data.episode.writer import DEFAULT_COMPRESSION

MB = 1e6
TARGET_HEADROOM = 10.0
TARGET_READ_VS_RAW = 0.5
TARGET_EVENTS_VS_RAW = 0.8  # issue 18: raw Evetac event reads
LOSSLESS = ("gelsight", "evetac_frames", "evetac")


def write_episode(data: RigData, path: Path) -> float:
    """Write ``data`` as one episode; returns the seconds spent in ``close()`` (fsync incl.)."""
    rng = np.random.default_rng(1)
    n_ctrl = int(data.duration_s * RATES_HZ["action"]) + 1
    pos, yaw = rng.normal(0, 0.1, (n_ctrl, 3)), rng.uniform(-3, 3, n_ctrl)
    act = rng.normal(0, 0.01, (n_ctrl, 4))
    info = EpisodeInfo(
        task="bench_io", episode_index=0, operator="bench", robot="bench", rig="bench"
    )
    w = EpisodeWriter(path, info=info, sensors=sensors(), overwrite=True)
    for t, s, i in data.plan:
        if s == "evetac":
            w.write_events(t, data.packets[i])
        elif s in data.images:
            w.write_image(s, t, data.images[s][i])
        elif s == "ee_pose":
            w.write_pose(t, position_m=pos[i], yaw_rad=float(yaw[i]))
        elif s == "action":
            w.write_action(t, act[i])
        else:
            w.write_gripper(t, width_m=0.02, force_n=5.0, closed=True)
    t0 = now()
    w.close()
    return now() - t0


def write_flat(data: RigData, path: Path) -> None:
    """Reference writer: the same input bytes appended to one flat file, then fsync."""
    with open(path, "wb") as f:
        for _, s, i in data.plan:
            if s == "evetac":
                f.write(data.packets[i].tobytes())
            elif s in data.images:
                f.write(data.images[s][i].tobytes())
        f.flush()
        os.fsync(f.fileno())


def writer_breakdown(data: RigData, seconds: float) -> dict[str, float]:
    """CPU seconds per second of data: each stream's encoding, then MCAP framing + zstd."""
    plan = [p for p in data.plan if p[0] < data.plan[0][0] + int(seconds * 1e9)]
    out: dict[str, float] = {}
    encoded: list[tuple[str, int, bytes]] = []
    for stream in ("wrist", "gelsight", "evetac_frames", "evetac"):
        t0 = now()
        for t, s, i in plan:
            if s != stream:
                continue
            if s == "wrist":
                msg = codec.encode_jpeg(t, data.images[s][i], frame_id="w", quality=90)
            elif s == "evetac":
                msg = codec.encode_events(t, data.packets[i], frame_id="evetac")
            else:
                msg = codec.encode_raw(t, data.images[s][i], frame_id=s)
            encoded.append((s, t, msg))
        out[f"encode.{stream}"] = (now() - t0) / seconds
    encoded.sort(key=lambda e: e[1])
    for name, comp in (("mcap.framing", CompressionType.NONE), ("mcap.zstd", CompressionType.ZSTD)):
        with tempfile.TemporaryFile() as f:
            t0 = now()
            mw = McapWriter(f, chunk_size=4 * 1024 * 1024, compression=comp)
            mw.start(profile="mitas", library="bench")
            sid = mw.register_schema("x", "protobuf", b"")
            cids = {s: mw.register_channel(f"/{s}", "protobuf", sid) for s in RATES_HZ}
            last = encoded[0][1]
            for s, t, msg in encoded:
                mw.add_message(cids[s], t, msg, t)
                if t - last >= 1_000_000_000:
                    mw.flush()
                    last = t
            mw.finish()
            out[name] = (now() - t0) / seconds
    out["mcap.zstd"] -= out["mcap.framing"]  # compression alone
    return out


def read_lossless(ep: EpisodeReader, stream: str) -> np.ndarray:
    if stream == "evetac":
        return ep.read_events()
    return ep.read_images(stream).frames


def read_fresh(path: Path, stream: str) -> np.ndarray:
    """Open the file and read one lossless stream whole, as a user's first read does."""
    with EpisodeReader(path) as ep:
        return read_lossless(ep, stream)


def read_unverified(path: Path, stream: str) -> np.ndarray:
    """:func:`read_fresh` with the per-chunk verification (CRC-32 of the records, message
    indexes against them) switched off: the difference is what verification costs."""
    saved = getattr(index_module, "check_records", None)
    prefetch = getattr(index_module.ChunkAccess, "prefetch", None)
    index_module.check_records = lambda *a, **k: None  # type: ignore[assignment]
    index_module.ChunkAccess.prefetch = lambda *a, **k: None  # type: ignore[method-assign]
    try:
        return read_fresh(path, stream)
    finally:
        index_module.check_records = saved  # type: ignore[assignment]
        if prefetch is not None:
            index_module.ChunkAccess.prefetch = prefetch  # type: ignore[method-assign]


def reader_breakdown(ep: EpisodeReader, stream: str) -> dict[str, float]:
    """Seconds to read one lossless stream: MCAP iteration (I/O + zstd + filtering) vs decode."""
    t0 = now()
    raws = [m.data for m in ep.iter_raw(stream)]
    t1 = now()
    if stream == "evetac":
        parts = [codec.decode_events(d)[1] for d in raws]
    else:
        schema = ep.schema_of(stream)
        parts = [codec.decode_image(schema, d)[1] for d in raws]
    t2 = now()
    np.concatenate(parts) if stream == "evetac" else np.stack(parts)
    t3 = now()
    return {"mcap_iter_s": t1 - t0, "decode_s": t2 - t1, "concat_s": t3 - t2}


def read_amplification(path: Path) -> dict[str, dict[str, float]]:
    """Per stream: its share of the uncompressed chunk bytes, and how many chunk bytes a reader
    must decompress to get one byte of it (chunks are shared, so reading one stream reads all
    the chunks it appears in)."""
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
        assert summary is not None
        with EpisodeReader(path) as ep:
            own = {s: sum(len(m.data) for m in ep.iter_raw(s)) for s in ep.streams}
            ids = {ep.streams[s].topic: s for s in ep.streams}
        by_id = {cid: ids[c.topic] for cid, c in summary.channels.items() if c.topic in ids}
        touched = dict.fromkeys(own, 0)
        for chunk in summary.chunk_indexes:
            for cid in chunk.message_index_offsets:
                if cid in by_id:
                    touched[by_id[cid]] += chunk.uncompressed_size
    total = sum(own.values()) or 1
    return {s: {"share": own[s] / total, "amplification": touched[s] / max(1, own[s])} for s in own}


def what_if(data: RigData, root: Path, repeat: int) -> dict[str, dict[str, float]]:
    """The same encoded messages written with the plain mcap Writer in two layouts, and the
    GelSight stream read back into a preallocated array: (a) today's layout, every stream in
    shared zstd chunks closed each second; (b) one uncompressed chunk per stream per second."""
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap.reader import SeekingReader

    enc = []
    for t, s, i in data.plan:
        if s == "wrist":
            enc.append((t, s, codec.encode_jpeg(t, data.images[s][i], frame_id="w", quality=90)))
        elif s == "evetac":
            enc.append((t, s, codec.encode_events(t, data.packets[i], frame_id="evetac")))
        elif s in data.images:
            enc.append((t, s, codec.encode_raw(t, data.images[s][i], frame_id=s)))
    want = np.stack(data.images["gelsight"])
    out: dict[str, dict[str, float]] = {}

    def write(path: Path, per_stream: bool) -> None:
        comp = CompressionType.NONE if per_stream else CompressionType.ZSTD
        with open(path, "wb") as f:
            mw = McapWriter(f, chunk_size=(64 if per_stream else 4) << 20, compression=comp)
            mw.start(profile="mitas", library="bench")
            sid = mw.register_schema("foxglove.RawImage", "protobuf", b"")
            cids = {s: mw.register_channel(f"/{s}", "protobuf", sid) for s in RATES_HZ}
            pending: dict[str, list[tuple[int, bytes]]] = {s: [] for s in RATES_HZ}
            last = enc[0][0]
            for t, s, msg in enc:
                if per_stream:
                    pending[s].append((t, msg))
                else:
                    mw.add_message(cids[s], t, msg, t)
                if t - last >= 1_000_000_000:
                    for name, items in pending.items():
                        for tt, m in items:
                            mw.add_message(cids[name], tt, m, tt)
                        items.clear()
                        mw.flush()
                    mw.flush()
                    last = t
            for name, items in pending.items():
                for tt, m in items:
                    mw.add_message(cids[name], tt, m, tt)
                mw.flush()
            mw.finish()

    def read(path: Path) -> np.ndarray:
        frames = np.empty_like(want)
        with open(path, "rb") as f:
            for k, (_, _, m) in enumerate(SeekingReader(f).iter_messages(topics=["/gelsight"])):
                frames[k] = np.frombuffer(RawImage.FromString(m.data).data, np.uint8).reshape(
                    want.shape[1:]
                )
        return frames

    flat = root / "whatif_gelsight.bin"
    want.tofile(flat)
    t_raw, _ = best_of(repeat, lambda: np.fromfile(flat, np.uint8))
    for name, per_stream in (("shared_zstd", False), ("per_stream_none", True)):
        path = root / f"whatif_{name}.mcap"
        t_w, _ = best_of(repeat, partial(write, path, per_stream))
        t_r, frames = best_of(repeat, partial(read, path))
        assert np.array_equal(frames, want)
        out[name] = {
            "mcap_write_x_realtime": data.duration_s / t_w,
            "file_MB": path.stat().st_size / MB,
            "gelsight_read_vs_raw": t_raw / t_r,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="seconds of rig data")
    ap.add_argument("--event-rate", type=float, default=500_000.0, help="mean events/s")
    ap.add_argument("--repeat", type=int, default=3, help="best of N")
    ap.add_argument("--dir", type=Path, default=None, help="scratch folder (default: a temp dir)")
    ap.add_argument(
        "--clock",
        choices=("cpu", "wall"),
        default="cpu",
        help="cpu: process CPU time, robust to other jobs on a shared machine (default)",
    )
    ap.add_argument(
        "--no-pin",
        action="store_true",
        help="use every core (with --clock wall: shows the CRC thread running beside decoding)",
    )
    ap.add_argument("--json", action="store_true", help="print one JSON object instead")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--what-if", action="store_true", help="also time other chunk layouts (plain mcap)"
    )
    args = ap.parse_args()
    say = (lambda *a: None) if args.json else print

    cpu = None if args.no_pin else pin_one_core()
    set_clock(args.clock)
    data = make_rig_data(args.duration, mean_event_rate=args.event_rate, seed=args.seed)
    inp = data.input_bytes()
    in_total = sum(inp.values())
    mean, quiet, contact = data.event_rate_hz
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    say(
        f"pinned to cpu {cpu}; {args.duration:g} s of rig data; best of {args.repeat}; "
        f"{args.clock} clock; warm page cache; load average {load:.1f}"
    )
    say(
        "mix: wrist 640x480 RGB 25 Hz -> JPEG q90 | gelsight 320x240 RGB 25 Hz raw | "
        "evetac_frames 160x120 mono 200 Hz raw | ee_pose/action/gripper 15 Hz"
    )
    say(
        f"     evetac 1 kHz packets, {mean / 1e3:.0f} k ev/s mean ({quiet / 1e3:.0f} k free "
        f"space, {contact / 1e3:.0f} k contact)"
    )
    say(
        f"input: {in_total / MB / args.duration:.1f} MB/s real time ("
        + ", ".join(f"{s} {n / MB / args.duration:.2f}" for s, n in inp.items())
        + ")"
    )

    scratch = tempfile.TemporaryDirectory(dir=args.dir)
    root = Path(scratch.name)
    ep_path = root / "ep.mcap"

    # --- write -------------------------------------------------------------------------------
    closes: list[float] = []
    t_write, _ = best_of(args.repeat, lambda: closes.append(write_episode(data, ep_path)))
    file_bytes = ep_path.stat().st_size
    t_flat, _ = best_of(args.repeat, lambda: write_flat(data, root / "flat.bin"))
    headroom = args.duration / t_write
    write = {
        "seconds": t_write,
        "close_seconds": min(closes),
        "input_MBps": in_total / MB / t_write,
        "file_MBps": file_bytes / MB / t_write,
        "file_MB": file_bytes / MB,
        "headroom": headroom,
        "flat_write_MBps": in_total / MB / t_flat,
    }
    say(
        f"\nwrite: {t_write:.2f} s for {args.duration:g} s of data  -> headroom {headroom:.1f}x "
        f"(target >= {TARGET_HEADROOM:g}x); close+fsync {min(closes):.2f} s"
    )
    say(
        f"       input {write['input_MBps']:.0f} MB/s, file {write['file_MBps']:.0f} MB/s "
        f"({file_bytes / MB:.0f} MB); flat-file write of the input: "
        f"{write['flat_write_MBps']:.0f} MB/s"
    )

    # --- read: lossless streams vs flat files of the same bytes -------------------------------
    read: dict[str, dict[str, float]] = {}
    sum_ep = sum_raw = 0.0
    plain = [s for s in LOSSLESS if s not in DEFAULT_COMPRESSION]  # stored uncompressed
    with EpisodeReader(ep_path) as ep:
        for stream in LOSSLESS:
            arr = read_lossless(ep, stream)
            want = (
                np.concatenate(data.packets)
                if stream == "evetac"
                else np.stack(data.images[stream])
            )
            if not np.array_equal(arr, want):
                raise SystemExit(f"bench/episode_io.py: {stream} did not read back bit-exact")
            flat = root / f"{stream}.bin"
            arr.tofile(flat)
            dtype, nbytes = arr.dtype, arr.nbytes
            # a fresh reader each time: opening and verifying (CRCs, indexes) are part of a read
            t_ep, _ = best_of(args.repeat, partial(read_fresh, ep_path, stream))
            t_raw, _ = best_of(args.repeat, partial(np.fromfile, flat, dtype))
            t_bare, _ = best_of(args.repeat, partial(read_unverified, ep_path, stream))
            if stream in plain:
                sum_ep, sum_raw = sum_ep + t_ep, sum_raw + t_raw
            read[stream] = {
                "MB": nbytes / MB,
                "MBps": nbytes / MB / t_ep,
                "raw_MBps": nbytes / MB / t_raw,
                "vs_raw": t_raw / t_ep,
                "verify_share": max(0.0, 1 - t_bare / t_ep),
                **reader_breakdown(ep, stream),
            }
        together = sum_raw / sum_ep
        read_vs_raw = min(read[s]["vs_raw"] for s in plain)
        for stream, r in read.items():
            say(
                f"read {stream:14s} {r['MBps']:7.0f} MB/s  raw file {r['raw_MBps']:7.0f} MB/s  "
                f"-> {r['vs_raw']:.2f} of raw  (mcap iter {r['mcap_iter_s']:.2f} s, decode "
                f"{r['decode_s']:.2f} s, stack {r['concat_s']:.2f} s); verification "
                f"{r['verify_share']:.0%} of it"
            )
        say(
            f"read uncompressed streams ({', '.join(plain)}): worst {read_vs_raw:.2f}, together "
            f"{together:.2f} of the raw reference (target >= {TARGET_READ_VS_RAW:g}); "
            + ", ".join(f"{s} {DEFAULT_COMPRESSION[s]}" for s in LOSSLESS if s not in plain)
            + " (compressed, no target)"
        )

        # --- read: JPEG stream ------------------------------------------------------------------
        from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

        jpegs = [CompressedImage.FromString(m.data).data for m in ep.iter_raw("wrist")]
        n_wrist = len(jpegs)
        t_jpeg, _ = best_of(args.repeat, lambda: ep.read_images("wrist"))
        t_dec, _ = best_of(
            args.repeat,
            lambda: [cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_COLOR) for b in jpegs],
        )
    fps = n_wrist / t_jpeg
    jpeg = {
        "frames": n_wrist,
        "fps": fps,
        "x_realtime": fps / RATES_HZ["wrist"],
        "vs_imdecode": t_dec / t_jpeg,
        "mean_jpeg_KB": sum(map(len, jpegs)) / max(1, n_wrist) / 1e3,
    }
    say(
        f"read wrist (JPEG)  {fps:7.0f} frames/s = {jpeg['x_realtime']:.0f}x real time; "
        f"{jpeg['vs_imdecode']:.2f} of bare cv2.imdecode; {jpeg['mean_jpeg_KB']:.0f} KB/frame"
    )

    # --- where the write time goes -------------------------------------------------------------
    parts = [writer_breakdown(data, min(5.0, args.duration)) for _ in range(args.repeat)]
    breakdown = {k: min(p[k] for p in parts) for k in parts[0]}
    amp = read_amplification(ep_path)
    say("\nwrite cost per second of data (CPU s/s; 1/sum = headroom ceiling):")
    for k, v in breakdown.items():
        say(f"  {k:22s} {v:6.3f}")
    total_cost = sum(breakdown.values())
    say(f"  {'sum':22s} {total_cost:6.3f} -> ceiling {1 / total_cost:.1f}x")
    say("read amplification (chunk bytes decompressed per byte of the stream; share of chunks):")
    for s, a in sorted(amp.items(), key=lambda kv: -kv[1]["share"]):
        say(f"  {s:14s} {a['amplification']:6.1f}x   {a['share']:5.1%}")
    whatif = what_if(data, root, args.repeat) if args.what_if else {}
    if whatif:
        say("what-if, plain mcap Writer, same messages (encoding excluded):")
        for name, w in whatif.items():
            say(
                f"  {name:16s} write {w['mcap_write_x_realtime']:6.1f}x real time, "
                f"{w['file_MB']:5.0f} MB, gelsight read {w['gelsight_read_vs_raw']:.2f} of raw"
            )
    scratch.cleanup()

    result: dict[str, Any] = {
        "duration_s": args.duration,
        "cpu": cpu,
        "clock": args.clock,
        "load_average": load,
        "event_rate_mean": mean,
        "input_MBps_realtime": in_total / MB / args.duration,
        "write": write,
        "write_breakdown_s_per_s": breakdown,
        "read": read,
        "read_vs_raw": read_vs_raw,
        "read_uncompressed_together": together,
        "jpeg_read": jpeg,
        "read_amplification": amp,
        "what_if": whatif,
        "targets_met": {
            "write_headroom": headroom >= TARGET_HEADROOM,
            "read_vs_raw": read_vs_raw >= TARGET_READ_VS_RAW,
            "evetac_read_vs_raw": read["evetac"]["vs_raw"] >= TARGET_EVENTS_VS_RAW,
        },
    }
    if args.json:
        print(json.dumps(result, indent=1))
        return
    print(f"\nwrite_headroom: {headroom:.2f}")
    print(f"read_vs_raw: {read_vs_raw:.3f}")
    events = read["evetac"]["vs_raw"]
    print(f"evetac_read_vs_raw: {events:.3f} (target >= {TARGET_EVENTS_VS_RAW:g})")
    print(f"jpeg_read_x_realtime: {jpeg['x_realtime']:.1f}")


if __name__ == "__main__":
    main()
