"""Event-camera messages → ``EVENT_DTYPE`` arrays, without per-event decoding.

``dvs_msgs/EventArray`` is parsed from its raw payload (below); ``event_camera_msgs/EventPacket``
with ``evt3`` encoding is decoded by :mod:`.evt3`, its state carried from packet to packet.

ROS 1 serialises ``dvs_msgs/Event`` (``uint16 x, uint16 y, time ts, bool polarity``) packed, a
fixed 13-byte stride after the header. ROS 2 CDR aligns every primitive to its size relative to
the payload start, so the first event is 13 bytes and every later one 16 (2 bytes padding before
``ts``, 1 after ``polarity``, given the array starts 4-aligned). Both parse with ``np.frombuffer``.
"""

from __future__ import annotations

import struct
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.errors import DataError

from .evt3 import Evt3State, decode_evt3

#: Message type names (ROS 1 / ROS 2 spelling) and their definitions, for registering.
EVENT_ARRAY_TYPES = ("dvs_msgs/msg/EventArray", "dvs_msgs/EventArray")
DVS_EVENT_MSG = "uint16 x\nuint16 y\ntime ts\nbool polarity\n"
DVS_EVENT_ARRAY_MSG = (
    "std_msgs/Header header\nuint32 height\nuint32 width\ndvs_msgs/Event[] events\n"
)

EVENT_PACKET_TYPES = ("event_camera_msgs/msg/EventPacket", "event_camera_msgs/EventPacket")
EVENT_PACKET_MSG = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nuint64 seq\nuint64 time_base\n"
    "string encoding\nbool is_bigendian\nuint8[] events\n"
)

_ROS1_EVENT = np.dtype([("x", "<u2"), ("y", "<u2"), ("sec", "<u4"), ("nsec", "<u4"), ("p", "u1")])
_CDR_FIRST = _ROS1_EVENT  # packed 13 bytes at a 4-aligned offset
_CDR_REST = np.dtype(
    {
        "names": ["x", "y", "sec", "nsec", "p"],
        "formats": ["<u2", "<u2", "<i4", "<u4", "u1"],
        "offsets": [0, 2, 6, 10, 14],
        "itemsize": 16,
    }
)


class EventPacket(NamedTuple):
    """One decoded ``EventArray``: header stamp (int ns), sensor size (px), events."""

    stamp_ns: int
    width: int
    height: int
    events: NDArray[np.void]


def _to_events(raw: NDArray[np.void]) -> NDArray[np.void]:
    out = np.empty(len(raw), EVENT_DTYPE)
    out["t"] = raw["sec"].astype(np.int64) * 1_000_000_000 + raw["nsec"].astype(np.int64)
    out["x"] = raw["x"]
    out["y"] = raw["y"]
    out["p"] = raw["p"] != 0
    return out


def parse_event_array_ros1(data: bytes | memoryview) -> EventPacket:
    """Decode a ROS 1 serialised ``dvs_msgs/EventArray``."""
    buf = memoryview(data)
    try:
        _seq, sec, nsec, name_len = struct.unpack_from("<IIII", buf, 0)
        off = 16 + name_len
        height, width, n = struct.unpack_from("<III", buf, off)
        off += 12
        if off + 13 * n != len(buf):
            raise DataError(f"EventArray holds {len(buf) - off} bytes for {n} events (13 each)")
        raw = np.frombuffer(buf, _ROS1_EVENT, count=n, offset=off)
    except (struct.error, ValueError) as err:
        raise DataError(f"truncated EventArray: {err}") from err
    return EventPacket(sec * 1_000_000_000 + nsec, width, height, _to_events(raw))


def parse_event_array_cdr(data: bytes | memoryview) -> EventPacket:
    """Decode a ROS 2 CDR (little-endian) serialised ``dvs_msgs/msg/EventArray``."""
    buf = memoryview(data)
    if len(buf) < 4 or buf[1] != 1:
        raise DataError("EventArray is not little-endian CDR")
    body = buf[4:]
    try:
        sec, nsec, name_len = struct.unpack_from("<iII", body, 0)
        off = 12 + name_len
        off += -off % 4
        height, width, n = struct.unpack_from("<III", body, off)
        off += 12
        parts = [np.frombuffer(body, _CDR_FIRST, count=min(n, 1), offset=off)]
        if n > 1:
            start = off + 13 + 1
            if start + 16 * (n - 2) + 15 > len(body):
                raise DataError(f"EventArray too short for {n} events")
            # the last element has no trailing pad: view n-1 items of 16 over a padded copy
            tail = bytes(body[start:]) + b"\0" * 16
            parts.append(np.frombuffer(tail, _CDR_REST, count=n - 1))
    except (struct.error, ValueError) as err:
        raise DataError(f"truncated EventArray: {err}") from err
    events = np.concatenate([_to_events(p) for p in parts]) if n else np.empty(0, EVENT_DTYPE)
    return EventPacket(sec * 1_000_000_000 + nsec, width, height, events)


class EventPacketDecoder:
    """Decodes one topic's ``event_camera_msgs/EventPacket`` messages (``evt3``), in order.

    The EVT 3.0 state (row, time base, clock wraps) runs on from packet to packet. Sensor time
    is mapped onto the host clock with one offset, fixed at the first packet whose time is known
    (its header stamp = its first event), so event spacing is the sensor's. A packet's publish
    time is 1 µs before its first event (before its last known time if it holds no event; its
    header stamp while no time is known), or 1 ns after the previous packet's if that is later:
    packets cut inside a burst of one µs then still get strictly increasing publish times.
    """

    def __init__(self) -> None:
        self.state = Evt3State()
        self.offset_ns: int | None = None
        self.last_pub: int | None = None

    def decode(self, msg: Any, stamp_ns: int) -> EventPacket:
        """One message (a rosbags object) with header stamp ``stamp_ns`` → an :class:`EventPacket`
        whose ``stamp_ns`` is the publish time to write."""
        enc = str(getattr(msg, "encoding", ""))
        if enc != "evt3":
            raise DataError(
                f"EventPacket encoding {enc!r} is not supported (only evt3 is)",
                hint="'mono' and 'trigger' are deprecated encodings; record evt3",
            )
        raw = np.asarray(msg.events, np.uint8)
        if raw.size % 2:
            raise DataError(f"evt3 EventPacket holds an odd number of bytes ({raw.size})")
        words = raw.view(">u2" if getattr(msg, "is_bigendian", False) else "<u2").astype(np.uint16)
        t_us, x, y, p = decode_evt3(words, state=self.state)
        now_us = self.state.time_us()
        first_us = int(t_us[0]) if len(t_us) else now_us
        if self.offset_ns is None and first_us is not None:
            self.offset_ns = stamp_ns - first_us * 1000
        events = np.empty(len(t_us), EVENT_DTYPE)
        if len(t_us):
            events["t"] = t_us * 1000 + (self.offset_ns or 0)
        events["x"], events["y"], events["p"] = x, y, p != 0
        if len(events):
            pub = int(events["t"][0]) - 1000
        elif now_us is not None and self.offset_ns is not None:
            pub = now_us * 1000 + self.offset_ns - 1000  # the next event may come at now_us
        else:
            pub = stamp_ns
        if self.last_pub is not None and pub <= self.last_pub:
            pub = self.last_pub + 1
        self.last_pub = pub
        return EventPacket(
            pub, int(getattr(msg, "width", 0)), int(getattr(msg, "height", 0)), events
        )
