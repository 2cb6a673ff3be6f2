"""Fixture bags written with rosbags' own writers (ROS 1, ROS 2 sqlite3 and mcap)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from mitas_data.convert.rosbag import typestore

T0 = 1_700_000_000_000_000_000  # bag start, ns
STAMP_LAG = 2_000_000  # header stamps are 2 ms before the bag time

TOPICS = {
    "wrist": "/camera/color/image_raw",
    "wrist_jpeg": "/camera/color/image_raw/compressed",
    "gelsight": "/gelsight/image",
    "evetac": "/dvs/events",
    "evetac_frames": "/evetac/event_image",
    "ee_pose": "/franka/ee_pose",
    "action": "/teleop/delta",
}


@dataclass
class Expected:
    """What a fixture bag holds, per topic: bag times, header stamps, payloads."""

    log: dict[str, list[int]] = field(default_factory=dict)
    stamp: dict[str, list[int]] = field(default_factory=dict)
    data: dict[str, list[Any]] = field(default_factory=dict)

    def add(self, topic: str, log: int, stamp: int, data: Any) -> None:
        self.log.setdefault(topic, []).append(log)
        self.stamp.setdefault(topic, []).append(stamp)
        self.data.setdefault(topic, []).append(data)


def _stamp(ts: Any, t: int, ros2: bool) -> Any:
    time = ts.types["builtin_interfaces/msg/Time"](
        sec=t // 1_000_000_000, nanosec=t % 1_000_000_000
    )
    hdr = ts.types["std_msgs/msg/Header"]
    return hdr(stamp=time, frame_id="f") if ros2 else hdr(seq=0, stamp=time, frame_id="f")


def write_bag(
    path: Path,
    storage: str,
    *,
    duration_s: float = 1.0,
    seed: int = 0,
    topics: tuple[str, ...] = (
        "wrist",
        "wrist_jpeg",
        "gelsight",
        "evetac",
        "evetac_frames",
        "ee_pose",
    ),
    reverse_stamp_at: int | None = None,
) -> Expected:
    """Write a bag of ``storage`` ``ros1``, ``sqlite3`` or ``mcap`` at ``path``.

    Rates: images 25 Hz (wrist 64x48 rgb8, jpeg 64x48, gelsight 40x30 bgr8), events 200 Hz
    packets of 0–7 events on a 64x48 sensor, event images 50 Hz 32x24 mono8, poses 30 Hz with
    a yaw sweep, delta actions 15 Hz. ``reverse_stamp_at`` swaps the ee_pose header stamps of
    messages ``i`` and ``i+1``.
    """
    rng = np.random.default_rng(seed)
    ros2 = storage != "ros1"
    ts = typestore(ros2=ros2)
    T = ts.types
    exp = Expected()
    rates = {
        "wrist": 25,
        "wrist_jpeg": 25,
        "gelsight": 25,
        "evetac": 200,
        "evetac_frames": 50,
        "ee_pose": 30,
        "action": 15,
    }
    types = {
        "wrist": "sensor_msgs/msg/Image",
        "wrist_jpeg": "sensor_msgs/msg/CompressedImage",
        "gelsight": "sensor_msgs/msg/Image",
        "evetac": "dvs_msgs/msg/EventArray",
        "evetac_frames": "sensor_msgs/msg/Image",
        "ee_pose": "geometry_msgs/msg/PoseStamped",
        "action": "geometry_msgs/msg/TwistStamped",
    }
    schedule: list[tuple[int, str, int]] = []
    for key in topics:
        period = 1_000_000_000 // rates[key]
        n = int(duration_s * rates[key])
        # a small per-topic phase so no two topics share a bag time
        schedule += [(T0 + i * period + 1000 * (1 + len(schedule) % 7), key, i) for i in range(n)]
    schedule.sort()

    def make(key: str, i: int, log: int) -> Any:
        stamp = log - STAMP_LAG
        if (
            key == "ee_pose"
            and reverse_stamp_at is not None
            and i in (reverse_stamp_at, reverse_stamp_at + 1)
        ):
            stamp += (1 if i == reverse_stamp_at else -1) * 40_000_000
        hdr = _stamp(ts, stamp, ros2)
        if key in ("wrist", "gelsight", "evetac_frames"):
            shape = {"wrist": (48, 64, 3), "gelsight": (30, 40, 3), "evetac_frames": (24, 32)}[key]
            if key == "evetac_frames":
                img = np.full(shape, 127, np.uint8)
                idx = rng.integers(0, img.size, 10)
                img.flat[idx] = rng.choice([112, 142], 10).astype(np.uint8)
            elif key == "gelsight":
                img = rng.integers(0, 256, shape, dtype=np.uint8)  # lossless: noise is fine
            else:  # a smooth gradient per frame, so JPEG keeps it close
                yy, xx = np.mgrid[0 : shape[0], 0 : shape[1]]
                img = np.stack([2 * xx + i, 3 * yy, np.full_like(xx, 200 - 3 * i)], 2).astype(
                    np.uint8
                )
            enc = {"wrist": "rgb8", "gelsight": "bgr8", "evetac_frames": "mono8"}[key]
            step = shape[1] * (3 if img.ndim == 3 else 1)
            msg = T["sensor_msgs/msg/Image"](
                header=hdr,
                height=shape[0],
                width=shape[1],
                encoding=enc,
                is_bigendian=0,
                step=step,
                data=img.reshape(-1),
            )
            rgb = img[..., ::-1] if enc == "bgr8" else img
            exp.add(TOPICS[key], log, stamp, rgb)
        elif key == "wrist_jpeg":
            img = np.zeros((48, 64, 3), np.uint8)
            img[:, :, 0] = 40 + 4 * i  # a flat colour per frame survives JPEG
            img[:, :, 2] = 200
            _ok, buf = cv2.imencode(".jpg", img[..., ::-1])
            msg = T["sensor_msgs/msg/CompressedImage"](
                header=hdr, format="jpeg", data=buf.reshape(-1)
            )
            exp.add(TOPICS[key], log, stamp, img)
        elif key == "evetac":
            n = int(rng.integers(0, 8))
            times = np.sort(stamp + 1000 * rng.integers(0, 4000, n))  # whole µs after the stamp
            xs, ys, ps = rng.integers(0, 64, n), rng.integers(0, 48, n), rng.integers(0, 2, n)
            Time = T["builtin_interfaces/msg/Time"]
            evs = [
                T["dvs_msgs/msg/Event"](
                    x=int(x),
                    y=int(y),
                    polarity=bool(p),
                    ts=Time(sec=int(t) // 10**9, nanosec=int(t) % 10**9),
                )
                for x, y, p, t in zip(xs, ys, ps, times, strict=True)
            ]
            msg = T["dvs_msgs/msg/EventArray"](header=hdr, height=48, width=64, events=evs)
            exp.add(TOPICS[key], log, stamp, (times, xs, ys, ps))
        elif key == "ee_pose":
            yaw = 0.3 * i / 30
            pos = np.array([0.4 + 0.01 * i / 30, -0.1, 0.2 - 0.02 * i / 30])
            q = T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
            )
            p = T["geometry_msgs/msg/Point"](x=pos[0], y=pos[1], z=pos[2])
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=hdr, pose=T["geometry_msgs/msg/Pose"](position=p, orientation=q)
            )
            exp.add(TOPICS[key], log, stamp, (pos, yaw))
        else:
            V = T["geometry_msgs/msg/Vector3"]
            d = rng.normal(0, 0.01, 4)
            tw = T["geometry_msgs/msg/Twist"](
                linear=V(x=d[0], y=d[1], z=d[2]), angular=V(x=0.0, y=0.0, z=d[3])
            )
            msg = T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=tw)
            exp.add(TOPICS[key], log, stamp, d)
        return msg

    if ros2:
        plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        writer: Any = Writer2(path, version=9, storage_plugin=plugin)
        ser: Any = ts.serialize_cdr
    else:
        writer = Writer1(path)
        ser = ts.serialize_ros1
    with writer:
        conns = {k: writer.add_connection(TOPICS[k], types[k], typestore=ts) for k in topics}
        for log, key, i in schedule:
            writer.write(conns[key], log, ser(make(key, i, log), types[key]))
    return exp
