"""Benchmark: ``mitas convert`` of a ROS bag against rosbags' own deserialisation of it, one core.

Workload: a generated bag of ``--duration`` s (default 10): wrist ``CompressedImage`` JPEG
640×480 25 Hz, GelSight ``Image`` rgb8 320×240 25 Hz, ``dvs_msgs/EventArray`` 1 kHz packets at
``--event-rate`` events/s (default 500 k) on a 640×480 sensor, ``PoseStamped`` 30 Hz (actions
derived at 15 Hz). EventArray payloads are serialised with numpy (building 5 M rosbags event
objects would take minutes); one message is checked against rosbags' deserialiser first.

Figures, best of ``--repeat``, warm page cache, pinned to one CPU:
- convert: :func:`mitas_data.convert.convert_bag` (both passes, JPEG decode + re-encode, the
  episode written, closed and validated): bag MB/s and events/s.
- reference: every message of the same bag read with rosbags' ``AnyReader`` and deserialised
  with its typestore (``deserialize_ros1`` / ``deserialize_cdr``), nothing else: MB/s, events/s.
- ratio = reference time / convert time (> 1: converting is faster than merely deserialising).

Run: ``PYTHONPATH=. .venv/bin/python bench/convert.py [--duration S] [--storage ros1|mcap]
[--json]``. The last line is ``convert_vs_rosbags: R``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import struct
import sys
import tempfile
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from _common import best_of, pin_one_core, set_clock
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from mitas_data.convert import ConvertOptions, convert_bag, parse_pairs
from mitas_data.convert.events import parse_event_array_cdr, parse_event_array_ros1
from mitas_data.convert.rosbag import open_bag, typestore

MB = 1e6
T0 = 1_765_000_000_000_000_000
TOPICS = {
    "wrist": ("/camera/color/image_raw/compressed", "sensor_msgs/msg/CompressedImage", 25),
    "gelsight": ("/gelsight/image_raw", "sensor_msgs/msg/Image", 25),
    "evetac": ("/dvs/events", "dvs_msgs/msg/EventArray", 1000),
    "ee_pose": ("/franka/ee_pose", "geometry_msgs/msg/PoseStamped", 30),
}
_ROS1_EV = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
_CDR_REST = np.dtype(
    {
        "names": ["x", "y", "sec", "nsec", "p"],
        "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
        "offsets": [0, 2, 6, 10, 14],
        "itemsize": 16,
    }
)


def event_array_bytes(
    stamp: int, t: np.ndarray, x: np.ndarray, y: np.ndarray, p: np.ndarray, *, cdr: bool
) -> bytes:
    """A serialised ``dvs_msgs/EventArray`` (640×480, frame_id "dvs") built with numpy."""
    sec, nsec, n = stamp // 10**9, stamp % 10**9, len(t)
    if not cdr:
        head = struct.pack("<III", 0, sec, nsec) + struct.pack("<I", 3) + b"dvs"
        ev = np.empty(n, _ROS1_EV)
        ev["x"], ev["y"], ev["sec"], ev["nsec"], ev["p"] = x, y, t // 10**9, t % 10**9, p
        return head + struct.pack("<III", 480, 640, n) + ev.tobytes()
    body = struct.pack("<iII", sec, nsec, 4) + b"dvs\0"  # 16 bytes: 4-aligned
    body += struct.pack("<III", 480, 640, n)
    if n:
        ev = np.zeros(n, _CDR_REST)
        ev["x"], ev["y"], ev["sec"], ev["nsec"], ev["p"] = x, y, t // 10**9, t % 10**9, p
        first = ev[:1].tobytes()
        # the first event sits at a 4-aligned offset with no pad after y: x y sec nsec p
        body += first[:4] + first[6:15]
        if n > 1:
            body += b"\0" + ev[1:].tobytes()[: 16 * (n - 1) - 1]
    return b"\0\1\0\0" + body


def write_bag(path: Path, duration_s: float, event_rate: float, storage: str, seed: int) -> int:
    """Write the workload bag; returns the number of events."""
    rng = np.random.default_rng(seed)
    cdr = storage != "ros1"
    ts = typestore(ros2=cdr)
    T = ts.types
    ser = ts.serialize_cdr if cdr else ts.serialize_ros1
    yy, xx = np.mgrid[0:480, 0:640]
    frames = []
    for k in range(25):  # a second of distinct camera-like frames
        img = np.stack([60 + xx // 4 + 3 * k, 80 + yy // 3, 120 + (xx + yy) // 8], -1)
        img = np.clip(img + rng.normal(0, 2, img.shape), np.float64(0), np.float64(255)).astype(
            np.uint8
        )
        frames.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].reshape(-1))
    gel = [rng.integers(90, 170, (240, 320, 3), dtype=np.uint8) for _ in range(5)]

    def header(t: int) -> Any:
        stamp = T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        kw = {} if cdr else {"seq": 0}
        return T["std_msgs/msg/Header"](**kw, stamp=stamp, frame_id="f")

    plan = sorted(
        (T0 + j * 10_000 + round(i * 1e9 / rate), stream, i)
        for j, (stream, (_, _, rate)) in enumerate(TOPICS.items())
        for i in range(int(duration_s * rate))
    )
    if cdr:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer: Any = Writer2(path, version=9, storage_plugin=plugin)
    else:
        writer = Writer1(path)
    total = 0
    with writer:
        conns = {
            s: writer.add_connection(topic, msgtype, typestore=ts)
            for s, (topic, msgtype, _) in TOPICS.items()
        }
        for log, stream, i in plan:
            stamp = log - 1_000_000
            msgtype = TOPICS[stream][1]
            if stream == "evetac":
                n = int(rng.poisson(event_rate / 1000))
                t = stamp + np.sort(rng.integers(0, 1000, n)) * 1000
                x, y = rng.integers(0, 640, n), rng.integers(0, 480, n)
                raw = event_array_bytes(stamp, t, x, y, rng.integers(0, 2, n), cdr=cdr)
                total += n
            elif stream == "wrist":
                msg = T[msgtype](header=header(stamp), format="jpeg", data=frames[i % 25])
                raw = bytes(ser(msg, msgtype))
            elif stream == "gelsight":
                msg = T[msgtype](
                    header=header(stamp), height=240, width=320, encoding="rgb8",
                    is_bigendian=0, step=960, data=gel[i % 5].reshape(-1),
                )  # fmt: skip
                raw = bytes(ser(msg, msgtype))
            else:
                yaw = 0.2 * i / 30
                P = T["geometry_msgs/msg/Point"](x=0.4 + 0.01 * i / 30, y=-0.1, z=0.2)
                Q = T["geometry_msgs/msg/Quaternion"](
                    x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
                )
                pose = T["geometry_msgs/msg/Pose"](position=P, orientation=Q)
                raw = bytes(ser(T[msgtype](header=header(stamp), pose=pose), msgtype))
            writer.write(conns[stream], log, raw)
    return total


def check_event_serialisation(path: Path) -> None:
    """The numpy-built EventArray decodes with rosbags to the same events as our fast path."""
    reader = open_bag(path)
    try:
        conn = next(c for c in reader.connections if c.msgtype == "dvs_msgs/msg/EventArray")
        for _, _, raw in reader.messages(connections=[conn]):
            msg: Any = reader.deserialize(raw, conn.msgtype)
            ours = (parse_event_array_cdr if reader.is2 else parse_event_array_ros1)(raw).events
            theirs = [(e.ts.sec * 10**9 + e.ts.nanosec, e.x, e.y, e.polarity) for e in msg.events]
            mine = [(int(e["t"]), int(e["x"]), int(e["y"]), bool(e["p"])) for e in ours]
            if mine != theirs or (msg.width, msg.height) != (640, 480):
                raise SystemExit("numpy-built EventArray does not match rosbags' deserialiser")
            if len(theirs) > 2:
                return
    finally:
        reader.close()


def rosbags_deserialise(path: Path) -> tuple[int, int]:
    """Read and deserialise every message with rosbags; (messages, events)."""
    reader = open_bag(path)
    n = events = 0
    try:
        for conn, _, raw in reader.messages():
            msg: Any = reader.deserialize(raw, conn.msgtype)
            n += 1
            if conn.msgtype == "dvs_msgs/msg/EventArray":
                events += len(msg.events)
    finally:
        reader.close()
    return n, events


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="seconds of recording")
    ap.add_argument("--event-rate", type=float, default=500_000.0, help="events/s")
    ap.add_argument("--storage", choices=("ros1", "mcap", "sqlite3"), default="ros1")
    ap.add_argument("--repeat", type=int, default=2, help="best of N")
    ap.add_argument("--clock", choices=("cpu", "wall"), default="cpu")
    ap.add_argument("--dir", type=Path, default=None, help="scratch folder (default: a temp dir)")
    ap.add_argument("--json", action="store_true", help="print one JSON object instead")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    say = (lambda *a: None) if args.json else print

    cpu = pin_one_core()
    set_clock(args.clock)
    scratch = tempfile.TemporaryDirectory(dir=args.dir)
    root = Path(scratch.name)
    bag = root / ("bench.bag" if args.storage == "ros1" else f"bench_{args.storage}")
    n_events = write_bag(bag, args.duration, args.event_rate, args.storage, args.seed)
    check_event_serialisation(bag)
    size = sum(f.stat().st_size for f in bag.rglob("*")) if bag.is_dir() else bag.stat().st_size
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    say(
        f"pinned to cpu {cpu}; {args.storage} bag of {args.duration:g} s, {size / MB:.0f} MB, "
        f"{n_events / 1e6:.2f} M events; best of {args.repeat}; {args.clock} clock; "
        f"load average {load:.1f}"
    )

    tmap = parse_pairs([f"{s}={topic}" for s, (topic, _, _) in TOPICS.items()])
    out = root / "ep.mcap"
    opts = ConvertOptions(overwrite=True)
    t_conv, result = best_of(args.repeat, lambda: convert_bag(bag, out, tmap, options=opts))
    if result.events != n_events or result.problems:
        raise SystemExit(f"conversion lost events or is invalid: {result}")
    t_ref, (n_msgs, ref_events) = best_of(args.repeat, lambda: rosbags_deserialise(bag))
    if ref_events != n_events:
        raise SystemExit(f"rosbags saw {ref_events} events, expected {n_events}")
    figures = {
        "storage": args.storage,
        "duration_s": args.duration,
        "bag_MB": size / MB,
        "messages": n_msgs,
        "events": n_events,
        "convert_s": t_conv,
        "convert_MBps": size / MB / t_conv,
        "convert_Mev_per_s": n_events / 1e6 / t_conv,
        "convert_x_realtime": args.duration / t_conv,
        "rosbags_s": t_ref,
        "rosbags_MBps": size / MB / t_ref,
        "rosbags_Mev_per_s": n_events / 1e6 / t_ref,
        "convert_vs_rosbags": t_ref / t_conv,
        "episode_MB": out.stat().st_size / MB,
    }
    if args.json:
        print(json.dumps(figures))
        return
    say(
        f"convert:  {t_conv:.2f} s  {figures['convert_MBps']:.0f} MB/s  "
        f"{figures['convert_Mev_per_s']:.2f} M ev/s  ({figures['convert_x_realtime']:.1f}x real "
        f"time; episode {figures['episode_MB']:.0f} MB, valid)"
    )
    say(
        f"rosbags:  {t_ref:.2f} s  {figures['rosbags_MBps']:.0f} MB/s  "
        f"{figures['rosbags_Mev_per_s']:.2f} M ev/s  (AnyReader + typestore deserialise, "
        f"{n_msgs} messages)"
    )
    print(f"convert_vs_rosbags: {figures['convert_vs_rosbags']:.2f}")


if __name__ == "__main__":
    main()
