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

from mitas_data.convert.evt3 import encode_evt3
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
    "tf": "/tf",
    "tf_stamped": "/franka/ee_transform",
    "gripper_js": "/franka_gripper/joint_states",
    "gripper_f": "/gripper/width_mm",
    "evt3": "/prophesee/events",
    "marker": "/episode/active",
    "marker_empty": "/episode/start",
}
ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
FINGERS = ("panda_finger_joint1", "panda_finger_joint2")
EVT3_PERIOD_US = 5000  # sensor time per evt3 packet


@dataclass
class Expected:
    """What a fixture bag holds, per topic: bag times, header stamps, payloads."""

    log: dict[str, list[int]] = field(default_factory=dict)
    stamp: dict[str, list[int]] = field(default_factory=dict)
    data: dict[str, list[Any]] = field(default_factory=dict)
    evt3: tuple[np.ndarray, ...] | None = None  # host t ns, x, y, p of every evt3 event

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
    markers: tuple[tuple[float, bool | None], ...] = (),
    gap: tuple[float, float] | None = None,
) -> Expected:
    """Write a bag of ``storage`` ``ros1``, ``sqlite3`` or ``mcap`` at ``path``.

    Rates: images 25 Hz (wrist 64x48 rgb8, jpeg 64x48, gelsight 40x30 bgr8), events 200 Hz
    packets of 0–7 events on a 64x48 sensor, event images 50 Hz 32x24 mono8, poses 30 Hz with
    a yaw sweep, delta actions 15 Hz; tf 30 Hz (panda_link0 → panda_hand on the ee_pose path,
    plus world → panda_link0; every 4th message holds only a camera transform), TransformStamped
    30 Hz, finger joint states 20 Hz (width = 0.02 + 0.05 i/20 m, split over two fingers) and
    Float64 widths in mm 10 Hz, evt3 EventPackets 200 Hz (one encoded stream cut at arbitrary
    words). ``reverse_stamp_at`` swaps the ee_pose header stamps of messages ``i`` and ``i+1``;
    ``markers`` are (s after start, Bool value or None for Empty) on the marker topics; nothing
    is written at times within ``gap`` (s after start).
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
        "tf": 30,
        "tf_stamped": 30,
        "gripper_js": 20,
        "gripper_f": 10,
        "evt3": 200,
    }
    types = {
        "wrist": "sensor_msgs/msg/Image",
        "wrist_jpeg": "sensor_msgs/msg/CompressedImage",
        "gelsight": "sensor_msgs/msg/Image",
        "evetac": "dvs_msgs/msg/EventArray",
        "evetac_frames": "sensor_msgs/msg/Image",
        "ee_pose": "geometry_msgs/msg/PoseStamped",
        "action": "geometry_msgs/msg/TwistStamped",
        "tf": "tf2_msgs/msg/TFMessage",
        "tf_stamped": "geometry_msgs/msg/TransformStamped",
        "gripper_js": "sensor_msgs/msg/JointState",
        "gripper_f": "std_msgs/msg/Float64",
        "evt3": "event_camera_msgs/msg/EventPacket",
        "marker": "std_msgs/msg/Bool",
        "marker_empty": "std_msgs/msg/Empty",
    }
    schedule: list[tuple[int, str, int]] = []
    for key in topics:
        period = 1_000_000_000 // rates[key]
        n = int(duration_s * rates[key])
        # a small per-topic phase so no two topics share a bag time
        schedule += [(T0 + i * period + 1000 * (1 + len(schedule) % 7), key, i) for i in range(n)]
    if gap is not None:
        lo, hi = T0 + int(gap[0] * 1e9), T0 + int(gap[1] * 1e9)
        schedule = [e for e in schedule if not lo <= e[0] < hi]
    for k, (at, value) in enumerate(markers):
        schedule.append(
            (T0 + int(at * 1e9) + 1, "marker" if value is not None else "marker_empty", k)
        )
    schedule.sort()
    evt3_words: list[np.ndarray] = []
    if "evt3" in topics:
        n_pk = int(duration_s * rates["evt3"])
        ts_, xs_, ys_, ps_ = [], [], [], []
        t_first = 3_000_000  # sensor µs of the first event
        for i in range(n_pk):
            for _b in range(int(rng.integers(1, 4))):  # bursts on one row: vector words
                n = int(rng.integers(1, 6))
                t = t_first + i * EVT3_PERIOD_US + int(rng.integers(0, EVT3_PERIOD_US))
                x0 = int(rng.integers(0, 50))
                ts_ += [t] * n
                xs_ += sorted((x0 + rng.choice(14, n, replace=False)).tolist())
                ys_ += [int(rng.integers(0, 48))] * n
                ps_ += [int(rng.integers(0, 2))] * n
        order = np.argsort(np.array(ts_), kind="stable")
        ev = [np.array(a)[order] for a in (ts_, xs_, ys_, ps_)]
        ev[0][0] = t_first  # the first packet starts with the first event
        words = encode_evt3(ev[0], ev[1], ev[2], ev[3])
        cuts = np.sort(rng.choice(np.arange(8, len(words)), n_pk - 1, replace=False))
        evt3_words = np.split(words, cuts)
        stamp0 = next(e[0] for e in schedule if e[1] == "evt3") - STAMP_LAG
        exp.evt3 = ((ev[0] - t_first) * 1000 + stamp0, ev[1], ev[2], ev[3])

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
        elif key in ("tf", "tf_stamped"):
            yaw = 0.3 * i / 30
            pos = np.array([0.4 + 0.01 * i / 30, -0.1, 0.2 - 0.02 * i / 30])
            V = T["geometry_msgs/msg/Vector3"]
            Q = T["geometry_msgs/msg/Quaternion"]

            def tf(parent: str, child: str, p: Any, yaw: float) -> Any:
                h = _stamp(ts, stamp, ros2)
                h.frame_id = parent
                rot = Q(x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2)))
                tr = T["geometry_msgs/msg/Transform"](
                    translation=V(x=float(p[0]), y=float(p[1]), z=float(p[2])), rotation=rot
                )
                return T["geometry_msgs/msg/TransformStamped"](
                    header=h, child_frame_id=child, transform=tr
                )

            hand = tf("panda_link0" if ros2 else "/panda_link0", "panda_hand", pos, yaw)
            if key == "tf_stamped":
                msg = hand
                exp.add(TOPICS[key], log, stamp, (pos, yaw))
            elif i % 4 == 3:
                msg = T["tf2_msgs/msg/TFMessage"](
                    transforms=[tf("panda_hand", "camera", [0.0, 0.0, 0.05], 0.0)]
                )
            else:
                base = tf("world", "panda_link0", [0.0, 0.0, 0.0], 0.0)
                msg = T["tf2_msgs/msg/TFMessage"](transforms=[base, hand])
                exp.add(TOPICS[key], log, stamp, (pos, yaw))
        elif key == "gripper_js":
            width = 0.02 + 0.05 * i / 20
            names = [*ARM_JOINTS, *FINGERS]
            pos = np.array([0.1] * 7 + [width / 2, width / 2])
            msg = T["sensor_msgs/msg/JointState"](
                header=hdr, name=names, position=pos, velocity=np.zeros(9), effort=np.zeros(9)
            )
            exp.add(TOPICS[key], log, stamp, width)
        elif key == "gripper_f":
            width_mm = 80.0 - 6.0 * i
            msg = T["std_msgs/msg/Float64"](data=width_mm)
            exp.add(TOPICS[key], log, log, width_mm / 1000)
        elif key == "evt3":
            data = evt3_words[i].astype("<u2").view(np.uint8)
            msg = T["event_camera_msgs/msg/EventPacket"](
                header=hdr,
                height=48,
                width=64,
                seq=i,
                time_base=0,
                encoding="evt3",
                is_bigendian=False,
                events=data,
            )
            exp.add(TOPICS[key], log, stamp, None)
        elif key == "marker":
            msg = T["std_msgs/msg/Bool"](data=bool(markers[i][1]))
            exp.add(TOPICS[key], log, log, markers[i][1])
        elif key == "marker_empty":
            msg = T["std_msgs/msg/Empty"]()
            exp.add(TOPICS[key], log, log, None)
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
        keys = {e[1] for e in schedule}
        conns = {k: writer.add_connection(TOPICS[k], types[k], typestore=ts) for k in sorted(keys)}
        for log, key, i in schedule:
            writer.write(conns[key], log, ser(make(key, i, log), types[key]))
    return exp
