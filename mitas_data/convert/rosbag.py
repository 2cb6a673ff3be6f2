"""ROS 1 ``.bag`` and ROS 2 (sqlite3, mcap) bags → mitas episodes: one per bag, or split.

No ROS install needed (rosbags). Log time = bag receive time, publish time = header stamp.
Two passes over the bag: the first reads log times (counts and rates per episode, the first
message per stream for sizes, so ``mitas.sensors`` can be written up front; tf and joint-state
messages are parsed to see whether they hold the chosen frames or joints), the second converts
message by message, so memory is bounded by the largest message, not the bag. Any failure
removes every output of the bag (the writer's ``.partial`` file included).

Streams: images (``Image``, ``CompressedImage``), poses (``PoseStamped``, ``TransformStamped``,
tf by parent/child frame), events (``dvs_msgs/EventArray`` parsed with numpy,
``event_camera_msgs/EventPacket`` evt3 decoded by :mod:`.evt3`), delta actions
(``TwistStamped``, or derived from the poses at the control rate), gripper widths
(``JointState`` finger positions, ``Float32``/``Float64``). Episode splitting: :mod:`.split`.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from mitas_data.episode import EpisodeInfo, EpisodeWriter, SensorInfo
from mitas_data.episode.codec import bounded_log_time
from mitas_data.episode.reader import read_header
from mitas_data.episode.spec import PROFILE, STREAMS
from mitas_data.episode.validate import validate_episode
from mitas_data.episode.writer import partial_path
from mitas_data.errors import (
    DataError,
    MitasError,
    NotAnEpisodeError,
    OutputExistsError,
)

from . import messages as m
from .events import (
    DVS_EVENT_ARRAY_MSG,
    DVS_EVENT_MSG,
    EVENT_PACKET_MSG,
    EventPacketDecoder,
    parse_event_array_cdr,
    parse_event_array_ros1,
)
from .split import SegmentTracker, episode_paths
from .topicmap import StreamOptions, TopicMap

#: Message types each stream accepts.
ACCEPTED: Mapping[str, tuple[str, ...]] = {
    "wrist": (m.IMAGE, m.COMPRESSED_IMAGE),
    "gelsight": (m.IMAGE, m.COMPRESSED_IMAGE),
    "evetac_frames": (m.IMAGE, m.COMPRESSED_IMAGE),
    "evetac": (m.EVENT_ARRAY, m.EVENT_PACKET),
    "ee_pose": (m.POSE_STAMPED, m.TRANSFORM_STAMPED, m.TF_MESSAGE),
    "action": (m.TWIST_STAMPED,),
    "gripper": (m.JOINT_STATE, m.FLOAT32, m.FLOAT64),
}
#: Message types of a ``--split-topic``.
MARKER_TYPES = (m.BOOL, m.EMPTY)
#: Types whose messages are picked one by one (a frame pair, finger joints): counted as picked.
_SELECTIVE = (m.TF_MESSAGE, m.TRANSFORM_STAMPED, m.JOINT_STATE)


def typestore(*, ros2: bool) -> Typestore:
    """The default typestore (Noetic or Humble) with ``dvs_msgs``, ``event_camera_msgs`` and
    (ROS 1) ``tf2_msgs`` registered."""
    ts = get_typestore(Stores.ROS2_HUMBLE if ros2 else Stores.ROS1_NOETIC)
    types = dict(get_types_from_msg(DVS_EVENT_MSG, "dvs_msgs/msg/Event"))
    types.update(get_types_from_msg(DVS_EVENT_ARRAY_MSG, "dvs_msgs/msg/EventArray"))
    types.update(get_types_from_msg(EVENT_PACKET_MSG, m.EVENT_PACKET))
    if m.TF_MESSAGE not in ts.types:
        types.update(get_types_from_msg(m.TF_MESSAGE_MSG, m.TF_MESSAGE))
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


def _mcap_profile(path: Path) -> str | None:
    """The profile of an MCAP file's header, or None for anything else (the bag reader then
    says what it is)."""
    try:
        with open(path, "rb") as f:
            return str(read_header(path, f).profile)
    except (NotAnEpisodeError, OSError):
        return None


def open_bag(bag: Path) -> AnyReader:
    """An opened AnyReader; missing or corrupt bags raise :class:`DataError`."""
    path = _bag_path(Path(bag))
    if not path.exists():
        raise DataError("no such bag", path=bag)
    if path.is_file() and _mcap_profile(path) == PROFILE:
        raise DataError(
            "is a mitas episode already; nothing to convert", path=bag, hint="mitas info FILE"
        )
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
            if conn.topic not in raw0:
                raw0[conn.topic] = bytes(raw)
    except Exception as err:
        raise DataError(f"corrupt bag: {err}", path=bag) from err
    stats = {
        tp: TopicStats(tp, types[tp], count.get(tp, 0), first.get(tp, 0), last.get(tp, 0))
        for tp in types
    }
    return stats, raw0


@dataclass(frozen=True, slots=True)
class BagInspection:
    """What ``--inspect`` shows: every topic, and a suggested map (stream → topic, per-stream
    options such as tf frames, and comments)."""

    topics: list[TopicStats]
    suggestion: dict[str, str]
    options: dict[str, dict[str, str]] = field(default_factory=dict)
    comments: dict[str, str] = field(default_factory=dict)


#: Child-frame words that suggest the end effector, best first.
_EE_WORDS = ("hand", "ee", "tcp", "flange", "gripper")


def _tf_pairs(reader: AnyReader, conn: Connection, *, limit: int = 100) -> list[tuple[str, str]]:
    """Frame pairs (parent, child) in the first ``limit`` messages of a tf topic."""
    pairs: dict[tuple[str, str], None] = {}
    for k, (_, _, raw) in enumerate(reader.messages(connections=[conn])):
        msg: Any = reader.deserialize(raw, conn.msgtype)
        for tf in msg.transforms:
            pairs[(m.frame(tf.header.frame_id), m.frame(tf.child_frame_id))] = None
        if k + 1 >= limit:
            break
    return list(pairs)


def inspect_bag(bag: Path) -> BagInspection:
    """Every topic of a bag with its type, count and rate, and a suggested map."""
    reader = open_bag(bag)
    try:
        stats, raw0 = _scan(reader, list(reader.connections), Path(bag))
        encodings = {}
        for tp, s in stats.items():
            if s.msgtype == m.IMAGE and tp in raw0:
                first: Any = reader.deserialize(raw0[tp], s.msgtype)
                encodings[tp] = str(first.encoding)
        topics = sorted(stats.values(), key=lambda s: s.topic)
        suggestion = suggest_map(topics, encodings)
        options: dict[str, dict[str, str]] = {}
        comments: dict[str, str] = {}
        tf = [c for c in reader.connections if c.msgtype == m.TF_MESSAGE and c.topic == "/tf"]
        if "ee_pose" not in suggestion and tf:
            pairs = _tf_pairs(reader, tf[0])
            ranked = sorted(
                (p for p in pairs if any(w in p[1].lower() for w in _EE_WORDS)),
                key=lambda p: min(i for i, w in enumerate(_EE_WORDS) if w in p[1].lower()),
            )
            if ranked:
                suggestion["ee_pose"] = tf[0].topic
                options["ee_pose"] = {"parent": ranked[0][0], "child": ranked[0][1]}
                seen = ", ".join(f"{a} -> {b}" for a, b in pairs[:8])
                comments["ee_pose"] = f"tf pairs seen: {seen}"
    finally:
        reader.close()
    return BagInspection(topics, suggestion, options, comments)


def inspect(bag: Path) -> tuple[list[TopicStats], dict[str, str]]:
    """Every topic of a bag with its type, count and rate, and a suggested stream → topic map."""
    found = inspect_bag(bag)
    return found.topics, found.suggestion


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
    events = [s for s in topics if s.msgtype in (m.EVENT_ARRAY, m.EVENT_PACKET)]
    take("evetac", events, "evetac", "event", "dvs")
    take("evetac_frames", mono_event)
    take("gelsight", images, "gelsight", "tactile", "gs_")
    take("wrist", images, "wrist", "color", "rgb", "camera")
    take("ee_pose", [s for s in topics if s.msgtype == m.POSE_STAMPED], "ee", "pose")
    take("ee_pose", [s for s in topics if s.msgtype == m.TRANSFORM_STAMPED], "ee", "hand")
    take("gripper", [s for s in topics if s.msgtype == m.JOINT_STATE], "gripper", "finger")
    take("gripper", [s for s in topics if s.msgtype in (m.FLOAT32, m.FLOAT64)], "gripper")
    take("action", [s for s in topics if s.msgtype == m.TWIST_STAMPED], "action", "delta")
    return out


@dataclass(frozen=True, slots=True)
class ConvertOptions:
    """Options of :func:`convert_bag` and :func:`convert_bag_episodes`.

    Attributes:
        episode_index: ``episode_index`` written into the record (of the first episode; split
            episodes count on from it).
        control_rate_hz: rate of derived actions, Hz (None: the map's or 15).
        overwrite: replace existing output files.
        jpeg_quality: wrist JPEG quality, 1–100.
        split_topic: a ``std_msgs/Bool`` or ``Empty`` topic marking episode starts (and, Bool
            false, ends); None: no marker split.
        split_gap_s: start a new episode where every mapped stream pauses longer than this, s.
    """

    episode_index: int = 0
    control_rate_hz: float | None = None
    overwrite: bool = False
    jpeg_quality: int = 90
    split_topic: str | None = None
    split_gap_s: float | None = None

    @property
    def splits(self) -> bool:
        """Whether episodes are split (outputs are then named ``STEM_000.mcap``, ...)."""
        return self.split_topic is not None or self.split_gap_s is not None


@dataclass(frozen=True, slots=True)
class ConvertResult:
    """What a conversion did: the file, messages in/out per stream, events, problems.

    ``bag_counts`` are the source's messages per stream within this episode (for tf and joint
    states: the messages holding the chosen transform or joints); ``bytes_in`` and ``seconds``
    are for the whole source file; ``segment`` is the episode's number within a split source.
    """

    bag: Path
    path: Path
    bag_counts: dict[str, int]
    counts: dict[str, int]
    events: int
    bytes_in: int
    seconds: float
    problems: list[str] = field(default_factory=list)
    segment: int | None = None
    source_events: int | None = None


def _bag_bytes(bag: Path) -> int:
    p = _bag_path(bag)
    return (
        sum(f.stat().st_size for f in p.rglob("*") if f.is_file())
        if p.is_dir()
        else p.stat().st_size
    )


@dataclass
class _SegmentStats:
    """Per episode and topic: counts and log-time spans, from the first pass."""

    first: dict[str, int] = field(default_factory=dict)
    last: dict[str, int] = field(default_factory=dict)
    count: dict[str, int] = field(default_factory=dict)

    def add(self, topic: str, t: int) -> None:
        self.first.setdefault(topic, t)
        self.last[topic] = t
        self.count[topic] = self.count.get(topic, 0) + 1

    def stats(self, topic: str, msgtype: str) -> TopicStats:
        return TopicStats(
            topic,
            msgtype,
            self.count.get(topic, 0),
            self.first.get(topic, 0),
            self.last.get(topic, 0),
        )


class _Conversion:
    """One bag's conversion state: streams, pickers, per-stream time checks, decoders."""

    def __init__(self, bag: Path, reader: AnyReader, tmap: TopicMap, opts: ConvertOptions) -> None:
        self.bag, self.reader, self.map, self.opts = bag, reader, tmap, opts
        by_topic = {c.topic: c for c in reader.connections}
        hint = "topics: " + ", ".join(sorted(by_topic))
        self.conns: dict[str, Connection] = {}
        for stream, so in tmap.streams.items():
            conn = by_topic.get(so.topic)
            if conn is None:
                raise DataError(
                    f"mapped topic {so.topic} is not in the bag", path=bag, stream=stream, hint=hint
                )
            if conn.msgtype not in ACCEPTED.get(stream, ()):
                raise DataError(
                    f"topic {so.topic} has type {conn.msgtype}; stream {stream} takes "
                    + (", ".join(ACCEPTED.get(stream, ())) or "no bag type yet"),
                    path=bag,
                    stream=stream,
                )
            self.conns[stream] = conn
        self.marker: Connection | None = None
        if opts.split_topic is not None:
            self.marker = by_topic.get(opts.split_topic)
            if self.marker is None:
                raise DataError(
                    f"split topic {opts.split_topic} is not in the bag", path=bag, hint=hint
                )
            if self.marker.msgtype not in MARKER_TYPES:
                raise DataError(
                    f"split topic {opts.split_topic} has type {self.marker.msgtype}; "
                    f"it must be {' or '.join(MARKER_TYPES)}",
                    path=bag,
                )
        self.stream_of = {c.topic: s for s, c in self.conns.items()}
        rate = opts.control_rate_hz or float(tmap.episode.get("control_rate_hz", 15.0))
        self.control_rate_hz = rate
        self.derive_actions = "action" not in self.conns and "ee_pose" in self.conns
        self.last_pub: dict[str, int] = {}
        self.packets = EventPacketDecoder()
        self.frame_pairs: set[tuple[str, str]] = set()

    def connections(self) -> list[Connection]:
        conns = list(self.conns.values())
        return conns + ([self.marker] if self.marker is not None else [])

    def tracker(self) -> SegmentTracker:
        gap = self.opts.split_gap_s
        return SegmentTracker(
            by_marker=self.marker is not None,
            gap_ns=round(gap * 1e9) if gap is not None else None,
        )

    def is_start(self, marker: Connection, raw: bytes) -> bool:
        """A marker message: Empty and Bool true start an episode, Bool false ends it."""
        if marker.msgtype == m.EMPTY:
            return True
        msg: Any = self.reader.deserialize(raw, marker.msgtype)
        return bool(msg.data)

    def pick(self, stream: str, raw: bytes) -> Any | None:
        """The deserialised message (or the chosen transform) of a selective stream, or None
        when this message does not hold it; plain streams return the raw payload unparsed."""
        conn = self.conns[stream]
        if conn.msgtype not in _SELECTIVE:
            return raw
        msg: Any = self.reader.deserialize(raw, conn.msgtype)
        so = self.map.streams[stream]
        if conn.msgtype == m.JOINT_STATE:
            return msg if m.gripper_width(msg, so.joints) is not None else None
        tfs = list(msg.transforms) if conn.msgtype == m.TF_MESSAGE else [msg]
        if len(self.frame_pairs) < 64:
            self.frame_pairs.update(
                (m.frame(t.header.frame_id), m.frame(t.child_frame_id)) for t in tfs
            )
        if conn.msgtype == m.TF_MESSAGE and (so.parent is None or so.child is None):
            raise DataError(
                f"topic {conn.topic} is tf: set parent and child frames in the map",
                path=self.bag,
                stream=stream,
                hint=self.pairs_hint(),
            )
        return m.pick_transform(tfs, parent=so.parent, child=so.child)

    def pairs_hint(self) -> str:
        pairs = sorted(self.frame_pairs)
        return "frame pairs (parent -> child) seen: " + (
            ", ".join(f"{a} -> {b}" for a, b in pairs) or "none"
        )

    def scan(self) -> tuple[list[_SegmentStats], dict[str, Any]]:
        """First pass: per-episode counts and spans, and the first picked message per stream."""
        segments: list[_SegmentStats] = []
        first: dict[str, Any] = {}
        tracker = self.tracker()
        t: int | None = None
        try:
            for conn, t, raw in self.reader.messages(connections=self.connections()):
                if self.marker is not None and conn.topic == self.marker.topic:
                    tracker.marker(self.is_start(self.marker, raw))
                    continue
                stream = self.stream_of[conn.topic]
                picked = self.pick(stream, raw)
                if picked is None:
                    continue
                seg = tracker.message(t)
                if seg is None:
                    continue
                while len(segments) <= seg:
                    segments.append(_SegmentStats())
                segments[seg].add(conn.topic, t)
                if stream not in first:
                    first[stream] = bytes(picked) if isinstance(picked, memoryview) else picked
        except MitasError:
            raise
        except Exception as err:
            raise DataError(f"corrupt bag: {err}", path=self.bag, time_ns=t) from err
        for stream, conn in self.conns.items():
            if stream not in first:
                what = (
                    "no message with the chosen frames/joints"
                    if conn.msgtype in _SELECTIVE
                    else "no messages"
                )
                raise DataError(
                    f"topic {conn.topic} has {what}",
                    path=self.bag,
                    stream=stream,
                    hint=self.pairs_hint() if conn.msgtype != m.JOINT_STATE else None,
                )
        return segments, first

    def sensors(self, seg: _SegmentStats, first: Mapping[str, Any]) -> dict[str, SensorInfo]:
        """``mitas.sensors`` of one episode: sizes from each stream's first message."""
        out = {}
        for stream, conn in self.conns.items():
            st = seg.stats(conn.topic, conn.msgtype)
            if st.count == 0:
                continue
            so = self.map.streams[stream]
            w = h = 0
            if STREAMS[stream].kind == "image":
                img = self.image(stream, self.reader.deserialize(first[stream], conn.msgtype))
                h, w = img.shape[:2]
            elif stream == "evetac":
                if conn.msgtype == m.EVENT_ARRAY:
                    pk = self.events(first[stream])
                    size = (pk.width, pk.height)
                else:
                    msg: Any = self.reader.deserialize(first[stream], conn.msgtype)
                    size = (int(msg.width), int(msg.height))
                w, h = so.sensor_size or size
                if not (w > 0 and h > 0):
                    raise DataError(
                        f"topic {conn.topic} gives no sensor size; set sensor_size in the map",
                        path=self.bag,
                        stream=stream,
                    )
            rate = so.rate_hz or st.rate_hz
            out[stream] = SensorInfo(so.model, so.serial, w, h, rate if rate > 0 else 1.0)
        if self.derive_actions and "ee_pose" in out:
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

    def skip(self, stream: str, raw: bytes) -> None:
        """A message between episodes: evt3 packets are still decoded (their state runs on)."""
        if self.conns[stream].msgtype == m.EVENT_PACKET:
            packet: Any = self.reader.deserialize(raw, m.EVENT_PACKET)
            self.packets.decode(packet, m.stamp_ns(packet))

    def write(
        self, w: EpisodeWriter, stream: str, log: int, picked: Any, actions: m.ActionDeriver | None
    ) -> int:
        """Write one message (raw payload, or the picked message); returns events written."""
        conn = self.conns[stream]
        if stream == "evetac":
            if conn.msgtype == m.EVENT_ARRAY:
                pk = self.events(picked)
                ev = pk.events
                pub = int(ev["t"][0]) if len(ev) and ev["t"][0] < pk.stamp_ns else pk.stamp_ns
            else:
                packet: Any = self.reader.deserialize(picked, conn.msgtype)
                pk = self.packets.decode(packet, m.stamp_ns(packet))
                ev, pub = pk.events, pk.stamp_ns
            self.check_pub(stream, pub, log)
            w.write_events(bounded_log_time(log, pub), ev, publish_ns=pub)
            return len(ev)
        if conn.msgtype in (m.FLOAT32, m.FLOAT64):
            so = self.map.streams[stream]
            number: Any = self.reader.deserialize(picked, conn.msgtype)
            value = float(number.data) * so.scale
            self.check_pub(stream, log, log)
            w.write_gripper(log, width_m=value, closed=value < so.closed_below, publish_ns=log)
            return 0
        msg: Any = (
            picked if conn.msgtype in _SELECTIVE else self.reader.deserialize(picked, conn.msgtype)
        )
        pub = m.stamp_ns(msg)
        self.check_pub(stream, pub, log)
        if STREAMS[stream].kind == "image":
            w.write_image(stream, log, self.image(stream, msg), publish_ns=pub)
        elif stream == "ee_pose":
            pos, q = (
                m.transform_arrays(msg) if conn.msgtype != m.POSE_STAMPED else m.pose_arrays(msg)
            )
            w.write_pose(log, position_m=pos, orientation_xyzw=q, publish_ns=pub)
            if actions is not None:
                yaw = float(m.quaternion_yaw(q))
                for tick, delta in actions.feed(pub, pos, yaw):
                    w.write_action(tick, delta)
        elif stream == "action":
            lin, ang = msg.twist.linear, msg.twist.angular
            w.write_action(log, (lin.x, lin.y, lin.z, ang.z), publish_ns=pub)
        elif stream == "gripper":
            so = self.map.streams[stream]
            width = float(m.gripper_width(msg, so.joints) or 0.0) * so.scale
            w.write_gripper(log, width_m=width, closed=width < so.closed_below, publish_ns=pub)
        return 0

    def info(self, index: int, segment: int | None) -> EpisodeInfo:
        ep = self.map.episode
        extra = {
            "source": self.bag.name,
            "source_format": "rosbag2" if self.reader.is2 else "rosbag1",
        }
        if segment is not None:
            extra["source_segment"] = str(segment)
        return EpisodeInfo(
            task=str(ep.get("task", "unknown")),
            episode_index=index,
            operator=str(ep.get("operator", "unknown")),
            robot=str(ep.get("robot", "unknown")),
            rig=str(ep.get("rig", "rosbag")),
            control_rate_hz=self.control_rate_hz,
            extra=extra,
        )


def _wrap(
    err: Exception, conn: Connection, stream: str, log: int, bag: Path, out: Path
) -> MitasError:
    """An error while converting one message, as a DataError naming bag, topic and time."""
    if isinstance(err, MitasError):
        if err.path is None or err.path == bag or err.path.name.startswith(out.stem):
            prefix = f"topic {conn.topic}: "
            return DataError(
                prefix + err.message.removeprefix(prefix),
                path=bag,
                stream=stream,
                time_ns=log,
                hint=err.hint,
            )
        return err
    return DataError(
        f"topic {conn.topic}: cannot convert message: {err}", path=bag, stream=stream, time_ns=log
    )


def convert_bag_episodes(
    bag: Path,
    out: Path,
    tmap: TopicMap,
    *,
    options: ConvertOptions | None = None,
    on_message: Callable[[int, int], None] | None = None,
) -> list[ConvertResult]:
    """Convert one bag into one episode ``out``, or, when splitting, ``STEM_000.mcap``, ...

    Two passes: the first counts messages per episode and keeps each stream's first message
    (``mitas.sensors`` is written up front), the second streams messages into the writer one by
    one, so memory is bounded by the largest message. Each file is validated afterwards.
    ``on_message(done, total)`` is called every 256 messages of the second pass. Raises a
    :class:`MitasError` naming topic and time on bad input; no output of this bag is left then.
    """
    opts = options or ConvertOptions()
    bag, out = Path(bag), Path(out)
    if not tmap.streams:
        raise DataError("no streams mapped", path=bag, hint="give --topic STREAM=TOPIC or --map")
    t0 = time.perf_counter()
    reader = open_bag(bag)
    written: list[Path] = []
    writer: EpisodeWriter | None = None
    try:
        conv = _Conversion(bag, reader, tmap, opts)
        segments, first = conv.scan()
        live = [i for i, sg in enumerate(segments) if sg.count]
        ordinal = {seg: k for k, seg in enumerate(live)}
        paths = episode_paths(out, len(live), split=opts.splits)
        if not live:
            raise DataError("no messages fall inside an episode", path=bag, hint="check the split")
        for target in (q for p in paths for q in (p, partial_path(p))):
            if target.exists() and not opts.overwrite:
                raise OutputExistsError(
                    "file exists", path=target, hint="pass --overwrite to replace it"
                )
        total = sum(sum(sg.count.values()) for sg in segments)
        done = events = 0
        results: list[ConvertResult] = []
        seg_events = 0
        current: int | None = None
        actions: m.ActionDeriver | None = None
        problems: list[str] = []

        def finish(writer: EpisodeWriter, current: int) -> None:
            if conv.derive_actions and (actions is None or actions.count == 0):
                problems.append("cannot derive actions: the poses span less than two control ticks")
            writer.set_outcome(success=None)
            writer.close()
            written.append(writer.path)
            sg = segments[current]
            results.append(
                ConvertResult(
                    bag=bag,
                    path=writer.path,
                    bag_counts={s: sg.count.get(c.topic, 0) for s, c in conv.conns.items()},
                    counts=dict(writer.counts),
                    events=seg_events,
                    bytes_in=0,
                    seconds=0.0,
                    problems=list(problems),
                    segment=ordinal[current] if opts.splits else None,
                )
            )

        tracker = conv.tracker()
        log: int | None = None
        try:
            for conn, log, raw in reader.messages(connections=conv.connections()):
                if conv.marker is not None and conn.topic == conv.marker.topic:
                    tracker.marker(conv.is_start(conv.marker, raw))
                    continue
                stream = conv.stream_of[conn.topic]
                try:
                    picked = conv.pick(stream, raw)
                    if picked is None:
                        continue
                    seg = tracker.message(log)
                    if seg is None:
                        conv.skip(stream, picked)
                        continue
                    if seg != current or writer is None:
                        if writer is not None and current is not None:
                            finish(writer, current)
                        current, seg_events, problems = seg, 0, []
                        writer = None
                        k = ordinal[seg]
                        writer = EpisodeWriter(
                            paths[k],
                            info=conv.info(opts.episode_index + k, k if opts.splits else None),
                            sensors=conv.sensors(segments[seg], first),
                            overwrite=opts.overwrite,
                            jpeg_quality=opts.jpeg_quality,
                        )
                        rate = conv.control_rate_hz
                        actions = m.ActionDeriver(rate_hz=rate) if conv.derive_actions else None
                    n = conv.write(writer, stream, log, picked, actions)
                    seg_events += n
                    events += n
                except Exception as err:
                    raise _wrap(err, conn, stream, log, bag, out) from err
                done += 1
                if on_message is not None and done % 256 == 0:
                    on_message(done, total)
        except MitasError:
            raise
        except Exception as err:
            raise DataError(f"corrupt bag: {err}", path=bag, time_ns=log) from err
        if writer is not None and current is not None:
            finish(writer, current)
            writer = None
        if on_message is not None:
            on_message(total, total)
    except BaseException as err:
        if writer is not None:
            writer.abort(reason=str(err))
            writer.partial.unlink(missing_ok=True)
        for p in written:
            p.unlink(missing_ok=True)
        raise
    finally:
        reader.close()
    seconds = time.perf_counter() - t0
    size = _bag_bytes(bag)
    return [
        replace(
            r,
            bytes_in=size,
            seconds=seconds,
            problems=r.problems + [p.render() for p in validate_episode(r.path)],
            source_events=events,
        )
        for r in results
    ]


def convert_bag(
    bag: Path,
    out: Path,
    tmap: TopicMap,
    *,
    options: ConvertOptions | None = None,
    on_message: Callable[[int, int], None] | None = None,
) -> ConvertResult:
    """Convert one bag into the single episode ``out`` (see :func:`convert_bag_episodes`)."""
    opts = options or ConvertOptions()
    if opts.splits:
        raise DataError("convert_bag writes one episode; use convert_bag_episodes to split")
    return convert_bag_episodes(bag, out, tmap, options=opts, on_message=on_message)[0]
