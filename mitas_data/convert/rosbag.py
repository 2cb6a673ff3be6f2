"""ROS 1 ``.bag`` and ROS 2 (sqlite3, mcap) bags → mitas episodes, one bag = one episode.

No ROS install needed (rosbags). Log time = bag receive time, publish time = header stamp.
Two passes over the bag: the first reads only log times (counts, rates, first message per
topic for sizes, so ``mitas.sensors`` can be written up front), the second converts message by
message, so memory is bounded by the largest message. Any failure removes the partial output.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mitas_data.episode import EpisodeInfo, EpisodeWriter, SensorInfo
from mitas_data.episode.spec import STREAMS
from mitas_data.episode.validate import validate_episode
from mitas_data.errors import DataError, MitasError

from . import messages as m
from .events import (
    DVS_EVENT_ARRAY_MSG,
    DVS_EVENT_MSG,
    parse_event_array_cdr,
    parse_event_array_ros1,
)
from .topicmap import StreamOptions, TopicMap

#: Message types each stream accepts.
ACCEPTED: Mapping[str, tuple[str, ...]] = {
    "wrist": (m.IMAGE, m.COMPRESSED_IMAGE),
    "gelsight": (m.IMAGE, m.COMPRESSED_IMAGE),
    "evetac_frames": (m.IMAGE, m.COMPRESSED_IMAGE),
    "evetac": (m.EVENT_ARRAY,),
    "ee_pose": (m.POSE_STAMPED,),
    "action": (m.TWIST_STAMPED,),
}


def typestore(*, ros2: bool) -> Typestore:
    """The default typestore (Noetic or Humble) with ``dvs_msgs`` registered."""
    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types = dict(get_types_from_msg(DVS_EVENT_MSG, "dvs_msgs/msg/Event"))
    types.update(get_types_from_msg(DVS_EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"))
    ts.register(types)
    return ts


def _bag_path(bag: Path) -> Path:
    """ROS 2 bags are folders; a ``.db3``/``.mcap`` file inside one stands for its folder."""
    if (
        bag.is_file()
        and bag.suffix in (".db3", ".mcap")
        and (bag.parent / "metadata.yaml").exists()
    ):
        return bag.parent
    return bag


def open_bag(bag: Path) -> AnyReader:
    """An opened AnyReader; missing or corrupt bags raise :class:`DataError`."""
    path = _bag_path(Path(bag))
    if not path.exists():
        raise DataError("no such bag", path=bag)
    try:
        reader = AnyReader([path], default_typestore=typestore(ros2=path.suffix != ".bag"))
        reader.open()
    except Exception as err:  # rosbags raises several unrelated types for bad files
        raise DataError(f"cannot read bag: {err}", path=bag, hint="is it a complete bag?") from err
    return reader


@dataclass(frozen=True, slots=True)
class TopicStats:
    """One topic of a bag: type, message count, log-time span (int ns) and rate (Hz)."""

    topic: str
    msgtype: str
    count: int
    first_ns: int
    last_ns: int

    @property
    def rate_hz(self) -> float:
        span = self.last_ns - self.first_ns
        return (self.count - 1) / (span / 1e9) if self.count > 1 and span > 0 else 0.0


def _scan(
    reader: AnyReader, conns: list[Connection], bag: Path
) -> tuple[dict[str, TopicStats], dict[str, bytes]]:
    first: dict[str, int] = {}
    last: dict[str, int] = {}
    count: dict[str, int] = {}
    raw0: dict[str, bytes] = {}
    types = {c.topic: c.msgtype for c in conns}
    try:
        for conn, t, raw in reader.messages(connections=conns):
            first.setdefault(conn.topic, t)
            last[conn.topic] = t
            count[conn.topic] = count.get(conn.topic, 0) + 1
            raw0.setdefault(conn.topic, bytes(raw))
    except Exception as err:
        raise DataError(f"corrupt bag: {err}", path=bag) from err
    stats = {
        tp: TopicStats(tp, types[tp], count.get(tp, 0), first.get(tp, 0), last.get(tp, 0))
        for tp in types
    }
    return stats, raw0


def inspect(bag: Path) -> tuple[list[TopicStats], dict[str, str]]:
    """Every topic of a bag with its type, count and rate, and a suggested stream → topic map."""
    reader = open_bag(bag)
    try:
        stats, raw0 = _scan(reader, list(reader.connections), Path(bag))
        encodings = {}
        for tp, s in stats.items():
            if s.msgtype == m.IMAGE and tp in raw0:
                first: Any = reader.deserialize(raw0[tp], s.msgtype)
                encodings[tp] = str(first.encoding)
    finally:
        reader.close()
    topics = sorted(stats.values(), key=lambda s: s.topic)
    return topics, suggest_map(topics, encodings)


def suggest_map(topics: list[TopicStats], encodings: Mapping[str, str]) -> dict[str, str]:
    """Guess stream → topic from message types, image encodings and topic names."""
    out: dict[str, str] = {}

    def take(stream: str, candidates: list[TopicStats], *words: str) -> None:
        free = [s for s in candidates if s.topic not in out.values()]
        named = [s for s in free if any(w in s.topic.lower() for w in words)]
        pick = (named or free)[:1]
        if pick and stream not in out:
            out[stream] = pick[0].topic

    images = [s for s in topics if s.msgtype in (m.IMAGE, m.COMPRESSED_IMAGE)]
    mono_event = [
        s for s in images if encodings.get(s.topic) in ("mono8", "8UC1") and "evetac" in s.topic
    ]
    take("evetac", [s for s in topics if s.msgtype == m.EVENT_ARRAY], "evetac", "event", "dvs")
    take("evetac_frames", mono_event)
    take("gelsight", images, "gelsight", "tactile", "gs_")
    take("wrist", images, "wrist", "color", "rgb", "camera")
    take("ee_pose", [s for s in topics if s.msgtype == m.POSE_STAMPED], "ee", "pose")
    take("action", [s for s in topics if s.msgtype == m.TWIST_STAMPED], "action", "delta")
    return out


@dataclass(frozen=True, slots=True)
class ConvertOptions:
    """Options of :func:`convert_bag`.

    Attributes:
        episode_index: ``episode_index`` written into the record.
        control_rate_hz: rate of derived actions, Hz (None: the map's or 15).
        overwrite: replace an existing output file.
        jpeg_quality: wrist JPEG quality, 1–100.
    """

    episode_index: int = 0
    control_rate_hz: float | None = None
    overwrite: bool = False
    jpeg_quality: int = 90


@dataclass(frozen=True, slots=True)
class ConvertResult:
    """What a conversion did: the file, messages in/out per stream, events, problems."""

    bag: Path
    path: Path
    bag_counts: dict[str, int]
    counts: dict[str, int]
    events: int
    bytes_in: int
    seconds: float
    problems: list[str] = field(default_factory=list)


def _bag_bytes(bag: Path) -> int:
    p = _bag_path(bag)
    return (
        sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
        if p.is_dir()
        else p.stat().st_size
    )


class _Conversion:
    def __init__(self, bag: Path, reader: AnyReader, tmap: TopicMap, opts: ConvertOptions) -> None:
        self.bag, self.reader, self.map, self.opts = bag, reader, tmap, opts
        by_topic = {c.topic: c for c in reader.connections}
        self.conns: dict[str, Connection] = {}
        for stream, so in tmap.streams.items():
            conn = by_topic.get(so.topic)
            if conn is None:
                raise DataError(
                    f"mapped topic {so.topic} is not in the bag",
                    path=bag,
                    stream=stream,
                    hint="topics: " + ", ".join(sorted(by_topic)),
                )
            if conn.msgtype not in ACCEPTED.get(stream, ()):
                raise DataError(
                    f"topic {so.topic} has type {conn.msgtype}; stream {stream} takes "
                    + (", ".join(ACCEPTED.get(stream, ())) or "no bag type yet"),
                    path=bag,
                    stream=stream,
                )
            self.conns[stream] = conn
        self.stream_of = {c.topic: s for s, c in self.conns.items()}
        rate = opts.control_rate_hz or float(tmap.episode.get("control_rate_hz", 15.0))
        self.control_rate_hz = rate
        self.derive_actions = "action" not in self.conns and "ee_pose" in self.conns
        self.last_pub: dict[str, int] = {}
        self.poses: list[tuple[int, np.ndarray, np.ndarray]] = []

    def sensors(
        self, stats: Mapping[str, TopicStats], raw0: Mapping[str, bytes]
    ) -> dict[str, SensorInfo]:
        out = {}
        for stream, conn in self.conns.items():
            so = self.map.streams[stream]
            st = stats[conn.topic]
            if st.count == 0:
                raise DataError(f"topic {conn.topic} has no messages", path=self.bag, stream=stream)
            w = h = 0
            if STREAMS[stream].kind == "image":
                img = self.image(stream, self.reader.deserialize(raw0[conn.topic], conn.msgtype))
                h, w = img.shape[:2]
            elif stream == "evetac":
                pk = self.events(raw0[conn.topic])
                w, h = so.sensor_size or (pk.width, pk.height)
                if not (w > 0 and h > 0):
                    raise DataError(
                        "EventArray gives no sensor size; set sensor_size in the map",
                        path=self.bag,
                        stream=stream,
                    )
            rate = so.rate_hz or st.rate_hz
            out[stream] = SensorInfo(so.model, so.serial, w, h, rate if rate > 0 else 1.0)
        if self.derive_actions:
            out["action"] = SensorInfo("derived:ee_pose", "", 0, 0, self.control_rate_hz)
        return out

    def image(self, stream: str, msg: Any) -> np.ndarray:
        so: StreamOptions = self.map.streams[stream]
        msgtype = self.conns[stream].msgtype
        img = m.image_array(msg, msgtype)
        order = so.colour or m.source_order(msg, msgtype)
        return m.to_stream_image(img, order, mono=stream == "evetac_frames", resize=so.resize)

    def events(self, raw: bytes | memoryview) -> Any:
        return parse_event_array_cdr(raw) if self.reader.is2 else parse_event_array_ros1(raw)

    def check_pub(self, stream: str, pub: int, log: int) -> None:
        prev = self.last_pub.get(stream)
        if prev is not None and pub <= prev:
            raise DataError(
                f"topic {self.conns[stream].topic}: header stamp {pub} ns is not after the "
                f"previous one ({prev} ns)",
                path=self.bag,
                stream=stream,
                time_ns=log,
            )
        self.last_pub[stream] = pub

    def write(self, w: EpisodeWriter, stream: str, log: int, raw: bytes) -> int:
        """Write one message; returns the number of events written."""
        conn = self.conns[stream]
        if stream == "evetac":
            pk = self.events(raw)
            ev = pk.events
            pub = int(ev["t"][0]) if len(ev) and ev["t"][0] < pk.stamp_ns else pk.stamp_ns
            self.check_pub(stream, pub, log)
            w.write_events(log, ev, publish_ns=pub)
            return len(ev)
        msg: Any = self.reader.deserialize(raw, conn.msgtype)
        pub = m.stamp_ns(msg)
        self.check_pub(stream, pub, log)
        if STREAMS[stream].kind == "image":
            w.write_image(stream, log, self.image(stream, msg), publish_ns=pub)
        elif stream == "ee_pose":
            pos, q = m.pose_arrays(msg)
            w.write_pose(log, position_m=pos, orientation_xyzw=q, publish_ns=pub)
            if self.derive_actions:
                self.poses.append((pub, pos, q))
        elif stream == "action":
            lin, ang = msg.twist.linear, msg.twist.angular
            w.write_action(log, (lin.x, lin.y, lin.z, ang.z), publish_ns=pub)
        return 0

    def write_derived_actions(self, w: EpisodeWriter) -> None:
        t = np.array([p[0] for p in self.poses], np.int64)
        pos = np.stack([p[1] for p in self.poses])
        yaw = m.quaternion_yaw(np.stack([p[2] for p in self.poses]))
        try:
            ticks, acts = m.actions_from_poses(t, pos, yaw, rate_hz=self.control_rate_hz)
        except DataError as err:
            raise DataError(
                f"cannot derive actions: {err.message}", path=self.bag, stream="action"
            ) from err
        for tk, a in zip(ticks, acts, strict=True):
            w.write_action(int(tk), a)


def convert_bag(
    bag: Path,
    out: Path,
    tmap: TopicMap,
    *,
    options: ConvertOptions | None = None,
    on_message: Callable[[int, int], None] | None = None,
) -> ConvertResult:
    """Convert one bag into the episode ``out``; the file is validated afterwards.

    ``on_message(done, total)`` is called every 256 messages of the second pass. Raises a
    :class:`MitasError` naming topic and time on bad input; nothing is left at ``out`` then.
    """
    opts = options or ConvertOptions()
    bag, out = Path(bag), Path(out)
    if not tmap.streams:
        raise DataError("no streams mapped", path=bag, hint="give --topic STREAM=TOPIC or --map")
    t0 = time.perf_counter()
    reader = open_bag(bag)
    writer: EpisodeWriter | None = None
    try:
        conv = _Conversion(bag, reader, tmap, opts)
        stats, raw0 = _scan(reader, list(conv.conns.values()), bag)
        sensors = conv.sensors(stats, raw0)
        ep = tmap.episode
        info = EpisodeInfo(
            task=str(ep.get("task", "unknown")),
            episode_index=opts.episode_index,
            operator=str(ep.get("operator", "unknown")),
            robot=str(ep.get("robot", "unknown")),
            rig=str(ep.get("rig", "rosbag")),
            control_rate_hz=conv.control_rate_hz,
            extra={"source": bag.name, "source_format": "rosbag2" if reader.is2 else "rosbag1"},
        )
        writer = EpisodeWriter(
            out,
            info=info,
            sensors=sensors,
            overwrite=opts.overwrite,
            jpeg_quality=opts.jpeg_quality,
        )
        total = sum(s.count for s in stats.values())
        done = events = 0
        try:
            for conn, log, raw in reader.messages(connections=list(conv.conns.values())):
                stream = conv.stream_of[conn.topic]
                try:
                    events += conv.write(writer, stream, log, raw)
                except MitasError as err:
                    if err.path == bag or err.path == writer.path:
                        raise DataError(
                            f"topic {conn.topic}: {err.message}",
                            path=bag,
                            stream=stream,
                            time_ns=log,
                            hint=err.hint,
                        ) from err
                    raise
                except Exception as err:
                    raise DataError(
                        f"topic {conn.topic}: cannot convert message: {err}",
                        path=bag,
                        stream=stream,
                        time_ns=log,
                    ) from err
                done += 1
                if on_message is not None and done % 256 == 0:
                    on_message(done, total)
        except MitasError:
            raise
        except Exception as err:
            raise DataError(f"corrupt bag: {err}", path=bag) from err
        if conv.derive_actions:
            conv.write_derived_actions(writer)
        writer.set_outcome(success=None)
        writer.close()
        if on_message is not None:
            on_message(total, total)
    except BaseException as err:
        if writer is not None:
            writer.abort(reason=str(err))
            writer.partial.unlink(missing_ok=True)
        raise
    finally:
        reader.close()
    problems = [p.render() for p in validate_episode(out)]
    return ConvertResult(
        bag=bag,
        path=out,
        bag_counts={s: stats[c.topic].count for s, c in conv.conns.items()},
        counts=dict(writer.counts),
        events=events,
        bytes_in=_bag_bytes(bag),
        seconds=time.perf_counter() - t0,
        problems=problems,
    )
