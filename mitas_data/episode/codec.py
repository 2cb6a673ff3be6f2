"""Encode and decode the protobuf messages of each stream (format 2; format 1 events read too).

Pure functions between numpy arrays and serialized protobuf bytes; the writer, reader, validator
and recovery all go through these so that every file is written and read one way.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError

from ..errors import DataError
from . import wire
from .proto.mitas_pb2 import Action, Gripper
from .spec import EVENT_DTYPE, PACKED_EVENT_DTYPE_V1

#: Longest span of event times inside one packet after its stamp, ns.
MAX_PACKET_SPAN_NS = 100_000_000
#: Largest difference between an event packet's log (receive) time and its stamp (publish
#: time), either way, ns. The writer refuses more; rigs and converters clamp to it
#: (:func:`bounded_log_time`). Readers rely on it to find every packet of a time range.
MAX_EVENT_LOG_LAG_NS = 500_000_000


def bounded_log_time(log_ns: int, publish_ns: int) -> int:
    """``log_ns`` moved within :data:`MAX_EVENT_LOG_LAG_NS` of ``publish_ns`` (a receive lag
    beyond it, as in a bag recorded under load, is clamped)."""
    return min(max(log_ns, publish_ns - MAX_EVENT_LOG_LAG_NS), publish_ns + MAX_EVENT_LOG_LAG_NS)


MESSAGE_TYPES: dict[str, Any] = {
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.RawImage": RawImage,
    "foxglove.PointCloud": PointCloud,
    "foxglove.PoseInFrame": PoseInFrame,
    "mitas.v1.Action": Action,
    "mitas.v1.Gripper": Gripper,
}

#: Format 2 event layout: ``EVENT_DTYPE`` byte for byte (``t`` = ``t_lo`` + 2**32 ``t_hi``).
_EVENT_FIELDS = (
    ("t_lo", 0, PackedElementField.UINT32),
    ("t_hi", 4, PackedElementField.INT32),
    ("x", 8, PackedElementField.UINT16),
    ("y", 10, PackedElementField.UINT16),
    ("p", 12, PackedElementField.UINT8),
)
#: Format 1 event layout (``PACKED_EVENT_DTYPE_V1``): ``t`` in µs after the floored stamp.
_EVENT_FIELDS_V1 = (
    ("x", 0, PackedElementField.UINT16),
    ("y", 2, PackedElementField.UINT16),
    ("t", 4, PackedElementField.UINT32),
    ("p", 8, PackedElementField.UINT8),
)
#: Bytes per event in the current layout.
EVENT_STRIDE = EVENT_DTYPE.itemsize
#: Every event layout a reader accepts: (PointCloud fields, point stride).
_EVENT_LAYOUTS = ((_EVENT_FIELDS, EVENT_STRIDE), (_EVENT_FIELDS_V1, PACKED_EVENT_DTYPE_V1.itemsize))


def _stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)


def stamp_ns(msg: Any) -> int:
    """The message's ``timestamp`` field as int nanoseconds."""
    return int(msg.timestamp.seconds) * 1_000_000_000 + int(msg.timestamp.nanos)


# --- images ---------------------------------------------------------------------------------


def encode_jpeg(t_ns: int, rgb: np.ndarray, *, frame_id: str, quality: int) -> bytes:
    """RGB uint8 (H, W, 3) → serialized ``foxglove.CompressedImage`` (JPEG)."""
    bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)  # 2x faster than encoding a strided view
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise DataError("JPEG encoding failed")
    msg = CompressedImage(frame_id=frame_id, format="jpeg", data=buf.tobytes())
    _stamp(msg, t_ns)
    return bytes(msg.SerializeToString())


def encode_raw(t_ns: int, image: np.ndarray, *, frame_id: str) -> bytes:
    """uint8 (H, W, 3) RGB or (H, W) mono → serialized ``foxglove.RawImage`` (rgb8 / mono8)."""
    height, width = image.shape[:2]
    channels = 1 if image.ndim == 2 else image.shape[2]
    encoding = "mono8" if channels == 1 else "rgb8"
    msg = RawImage(
        frame_id=frame_id,
        width=width,
        height=height,
        encoding=encoding,
        step=width * channels,
        data=np.ascontiguousarray(image).tobytes(),
    )
    _stamp(msg, t_ns)
    return bytes(msg.SerializeToString())


def decode_image(schema: str, data: bytes) -> tuple[int, np.ndarray]:
    """Serialized image → (stamp ns, uint8 array (H, W, 3) RGB or (H, W) mono)."""
    if schema == "foxglove.CompressedImage":
        cmsg = CompressedImage.FromString(data)
        buf = np.frombuffer(cmsg.data, np.uint8)
        bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
        if bgr is None:
            raise DataError(f"cannot decode {cmsg.format or 'compressed'} image")
        return stamp_ns(cmsg), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if schema == "foxglove.RawImage":
        rmsg = RawImage.FromString(data)
        channels = {"mono8": 1, "rgb8": 3}.get(rmsg.encoding)
        if channels is None:
            raise DataError(f"unsupported RawImage encoding {rmsg.encoding!r}")
        need = rmsg.height * rmsg.step
        if rmsg.step < rmsg.width * channels or len(rmsg.data) < need:
            raise DataError(
                f"RawImage holds {len(rmsg.data)} bytes, {rmsg.width}x{rmsg.height} "
                f"{rmsg.encoding} needs {need}"
            )
        rows = np.frombuffer(rmsg.data, np.uint8, count=need).reshape(rmsg.height, rmsg.step)
        pixels = rows[:, : rmsg.width * channels]
        shape = (rmsg.height, rmsg.width) if channels == 1 else (rmsg.height, rmsg.width, 3)
        return stamp_ns(rmsg), pixels.reshape(shape).copy()
    raise DataError(f"schema {schema} is not an image schema")


# --- events ---------------------------------------------------------------------------------


def event_base(stamp_ns: int) -> int:
    """Time the format-1 packed event offsets count from: the stamp floored to a microsecond."""
    return (int(stamp_ns) // 1000) * 1000


def encode_events(t_ns: int, events: np.ndarray, *, frame_id: str) -> bytes:
    """Events (``EVENT_DTYPE``, all ``t`` in [t_ns, t_ns + 100 ms)) → ``foxglove.PointCloud``.

    The blob is the events' own bytes (``EVENT_DTYPE``, little endian), so times round-trip to
    the nanosecond.
    """
    blob = np.ascontiguousarray(events, dtype=EVENT_DTYPE).tobytes()
    if frame_id == "evetac":  # the constant layout, without building a protobuf object
        return _serialize_event_packet(t_ns, blob)
    msg = PointCloud(frame_id=frame_id, point_stride=EVENT_STRIDE, data=blob)
    _stamp(msg, t_ns)
    msg.pose.position.SetInParent()
    msg.pose.orientation.w = 1.0
    for name, offset, numeric in _EVENT_FIELDS:
        msg.fields.add(name=name, offset=offset, type=numeric)
    return bytes(msg.SerializeToString())


def _varint_bytes(value: int) -> bytes:
    out = bytearray()
    while True:
        low = value & 0x7F
        value >>= 7
        if value:
            out.append(low | 0x80)
        else:
            out.append(low)
            return bytes(out)


def _serialize_event_packet(t_ns: int, blob: bytes) -> bytes:
    """Exactly what protobuf serialises for a mitas event packet (tested against it)."""
    seconds, nanos = divmod(int(t_ns), 1_000_000_000)
    ts = (b"\x08" + _varint_bytes(seconds) if seconds else b"") + (
        b"\x10" + _varint_bytes(nanos) if nanos else b""
    )
    head = b"\x0a" + _varint_bytes(len(ts)) + ts + _event_middle()
    return head + b"\x32" + _varint_bytes(len(blob)) + blob if blob else head


def unpack_events(blob: bytes | memoryview, *, stride: int, stamp_ns: int) -> np.ndarray:
    """An event blob of either layout (``stride`` 13: format 2, 9: format 1) → ``EVENT_DTYPE``."""
    if stride == EVENT_STRIDE:
        return np.frombuffer(blob, EVENT_DTYPE).copy()
    packed = np.frombuffer(blob, PACKED_EVENT_DTYPE_V1)
    events = np.empty(len(packed), EVENT_DTYPE)
    events["t"] = packed["t"].astype(np.int64) * 1000 + event_base(stamp_ns)
    events["x"] = packed["x"]
    events["y"] = packed["y"]
    events["p"] = packed["p"]
    return events


def _layout_stride(layout: tuple[tuple[str, int, int], ...], stride: int) -> int:
    """``stride`` if (fields, stride) is one of the mitas event layouts, else ``DataError``."""
    if (layout, stride) in _EVENT_LAYOUTS:
        return stride
    raise DataError(f"PointCloud is not in a mitas event layout (fields {layout}, stride {stride})")


def decode_events(data: bytes) -> tuple[int, np.ndarray]:
    """``foxglove.PointCloud`` in a mitas event layout → (stamp ns, ``EVENT_DTYPE`` array)."""
    msg = PointCloud.FromString(data)
    layout = tuple((f.name, f.offset, f.type) for f in msg.fields)
    stride = _layout_stride(layout, msg.point_stride)
    if len(msg.data) % stride:
        raise DataError(f"event blob of {len(msg.data)} bytes is not a multiple of {stride}")
    t0 = stamp_ns(msg)
    return t0, unpack_events(msg.data, stride=stride, stamp_ns=t0)


# --- pose, action, gripper --------------------------------------------------------------------


def yaw_to_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """Rotation about z by ``yaw`` rad → quaternion (x, y, z, w)."""
    return (0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0))


def quaternion_to_yaw(q: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4) as (x, y, z, w) → yaw about z in rad (ZYX convention)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def encode_pose(
    t_ns: int, position: np.ndarray, orientation: np.ndarray, *, frame_id: str
) -> bytes:
    """Position (3,) m and quaternion (4,) xyzw → ``foxglove.PoseInFrame``."""
    msg = PoseInFrame(frame_id=frame_id)
    _stamp(msg, t_ns)
    p, q = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (float(v) for v in position)
    q.x, q.y, q.z, q.w = (float(v) for v in orientation)
    return bytes(msg.SerializeToString())


def decode_pose(data: bytes) -> tuple[int, np.ndarray, np.ndarray]:
    """``foxglove.PoseInFrame`` → (stamp ns, position (3,), quaternion (4,) xyzw)."""
    msg = PoseInFrame.FromString(data)
    p, q = msg.pose.position, msg.pose.orientation
    return stamp_ns(msg), np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w])


def encode_action(t_ns: int, delta: np.ndarray, *, frame_id: str) -> bytes:
    """Delta (4,) = dx, dy, dz [m], dyaw [rad] → ``mitas.v1.Action``."""
    dx, dy, dz, dyaw = (float(v) for v in delta)
    msg = Action(frame_id=frame_id, dx=dx, dy=dy, dz=dz, dyaw=dyaw)
    _stamp(msg, t_ns)
    return bytes(msg.SerializeToString())


def decode_action(data: bytes) -> tuple[int, np.ndarray]:
    """``mitas.v1.Action`` → (stamp ns, delta (4,))."""
    msg = Action.FromString(data)
    return stamp_ns(msg), np.array([msg.dx, msg.dy, msg.dz, msg.dyaw])


def encode_gripper(
    t_ns: int, *, width_m: float, force_n: float, closed: bool, frame_id: str
) -> bytes:
    """Gripper state → ``mitas.v1.Gripper``."""
    msg = Gripper(frame_id=frame_id, width=float(width_m), force=float(force_n), closed=closed)
    _stamp(msg, t_ns)
    return bytes(msg.SerializeToString())


def decode_gripper(data: bytes) -> tuple[int, float, float, bool]:
    """``mitas.v1.Gripper`` → (stamp ns, width m, force N, closed)."""
    msg = Gripper.FromString(data)
    return stamp_ns(msg), msg.width, msg.force, msg.closed


def decode_any(schema: str, data: bytes) -> tuple[int, np.ndarray | None]:
    """Decode a message of any mitas schema fully → (stamp, the image or events array, or None
    for the small messages). Raises ``DataError``."""
    try:
        if schema in ("foxglove.CompressedImage", "foxglove.RawImage"):
            return decode_image(schema, data)
        if schema == "foxglove.PointCloud":
            return decode_events(data)
        if schema == "foxglove.PoseInFrame":
            return decode_pose(data)[0], None
        if schema == "mitas.v1.Action":
            return decode_action(data)[0], None
        if schema == "mitas.v1.Gripper":
            return decode_gripper(data)[0], None
    except DecodeError as err:
        raise DataError(f"corrupt {schema} message: {err}") from err
    raise DataError(f"unknown schema {schema!r}")


# --- zero-copy decoders for the read hot paths (wire scan instead of protobuf objects) -------


def _numbers(message: Any) -> dict[str, int]:
    return {f.name: f.number for f in message.DESCRIPTOR.fields}


_RI = _numbers(RawImage)
_CI = _numbers(CompressedImage)
_CI_DATA = _CI["data"]
_PC = _numbers(PointCloud)


class RawImageView(NamedTuple):
    """A ``foxglove.RawImage`` located inside a buffer: stamp, size, encoding, data span."""

    stamp_ns: int
    width: int
    height: int
    channels: int
    step: int
    data: tuple[int, int]


def scan_raw_image(buf: memoryview) -> RawImageView:
    """Locate the fields of a serialized ``foxglove.RawImage`` without copying its pixels."""
    f = wire.scan(buf)
    enc_span = wire.span_of(f, _RI["encoding"])
    encoding = bytes(buf[enc_span[0] : enc_span[1]]).decode() if enc_span else ""
    channels = {"mono8": 1, "rgb8": 3}.get(encoding)
    if channels is None:
        raise DataError(f"unsupported RawImage encoding {encoding!r}")
    width, height = wire.scalar(f, _RI["width"]), wire.scalar(f, _RI["height"])
    step = wire.scalar(f, _RI["step"])
    data = wire.span_of(f, _RI["data"]) or (0, 0)
    if step < width * channels or data[1] - data[0] < height * step:
        raise DataError(f"RawImage {width}x{height} {encoding} with step {step} lacks pixels")
    ts = wire.stamp(buf, wire.span_of(f, _RI["timestamp"]))
    return RawImageView(ts, width, height, channels, step, data)


def copy_raw_image(buf: memoryview, view: RawImageView, out: np.ndarray) -> None:
    """Copy the pixels of ``view`` into ``out`` ((H, W) or (H, W, 3)) in one pass."""
    rows = np.frombuffer(buf, np.uint8, count=view.height * view.step, offset=view.data[0])
    rows = rows.reshape(view.height, view.step)[:, : view.width * view.channels]
    out.reshape(view.height, view.width * view.channels)[...] = rows


def scan_jpeg(buf: memoryview) -> tuple[int, np.ndarray]:
    """Decode a serialized ``foxglove.CompressedImage`` → (stamp ns, RGB uint8)."""
    f = wire.scan(buf)
    span = wire.span_of(f, _CI_DATA) or (0, 0)
    bgr = cv2.imdecode(np.frombuffer(buf[span[0] : span[1]], np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise DataError("cannot decode compressed image")
    ts = wire.stamp(buf, wire.span_of(f, _CI["timestamp"]))
    return ts, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


_EVENT_MIDDLE: bytes | None = None


def _event_middle() -> bytes:
    """What the writer puts between an event packet's timestamp and its data (constant)."""
    global _EVENT_MIDDLE
    if _EVENT_MIDDLE is None:
        msg = PointCloud(frame_id="evetac", point_stride=EVENT_STRIDE)
        msg.timestamp.SetInParent()
        msg.pose.position.SetInParent()
        msg.pose.orientation.w = 1.0
        for name, offset, numeric in _EVENT_FIELDS:
            msg.fields.add(name=name, offset=offset, type=numeric)
        empty = bytes(msg.SerializeToString())
        if empty[:2] != b"\x0a\x00":
            raise DataError("unexpected PointCloud serialisation")
        _EVENT_MIDDLE = empty[2:]
    return _EVENT_MIDDLE


def scan_event_packet(buf: memoryview) -> tuple[int, tuple[int, int], int]:
    """Locate a mitas event packet (``foxglove.PointCloud``) → (stamp ns, data span, stride).

    ``stride`` is 13 for the format-2 layout and 9 for format 1 (see :func:`unpack_events`).
    Packets serialised exactly as this library writes them take a fast path (the bytes between
    timestamp and data are constant); anything else is scanned field by field.
    """
    mid = _event_middle()
    n = len(buf)
    if n >= 2 and buf[0] == 0x0A and buf[1] < 0x80:
        a = 2 + buf[1]
        b = a + len(mid)
        if buf[a:b] == mid:
            ts = wire.stamp(buf, (2, a))
            if b == n:
                return ts, (n, n), EVENT_STRIDE
            if buf[b] == 0x32:
                size, start = wire.varint(buf, b + 1)
                if start + size == n and size % EVENT_STRIDE == 0:
                    return ts, (start, n), EVENT_STRIDE
    f = wire.scan(buf)
    spans = f.get(_PC["fields"], [])
    layout = b"".join(
        bytes(buf[s[0] - 1 - _varint_len(s[1] - s[0]) : s[1]])
        for s in spans
        if isinstance(s, tuple)
    )
    stride = wire.scalar(f, 4)
    if (layout, stride) not in ((_tagged_fields(f), n) for f, n in _EVENT_LAYOUTS):
        raise DataError("PointCloud is not in a mitas event layout")
    data = wire.span_of(f, _PC["data"]) or (0, 0)
    if (data[1] - data[0]) % stride:
        raise DataError(f"event blob is not a multiple of {stride} bytes")
    return wire.stamp(buf, wire.span_of(f, _PC["timestamp"])), data, stride


def _varint_len(n: int) -> int:
    return max(1, (n.bit_length() + 6) // 7)


_TAGGED: dict[tuple[tuple[str, int, int], ...], bytes] = {}


def _tagged_fields(fields: tuple[tuple[str, int, int], ...]) -> bytes:
    """The ``fields`` entries of a layout as serialized inside a PointCloud (tag+length+body)."""
    if fields not in _TAGGED:
        msg = PointCloud()
        for name, offset, numeric in fields:
            msg.fields.add(name=name, offset=offset, type=numeric)
        _TAGGED[fields] = bytes(msg.SerializeToString())
    return _TAGGED[fields]


def locate_event_blobs(
    u8: np.ndarray, offsets: np.ndarray, channel_id: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Vectorised :func:`scan_event_packet` over the message records at ``offsets`` of one
    chunk's records ``u8``: (publish ns, data start, data end) per packet, or None when any
    packet is not serialised exactly as this library writes it (callers then scan each).

    The stamp is taken from the record's publish time, which the format requires it to equal.
    """
    from .index import gather_u64

    mid = np.frombuffer(_event_middle(), np.uint8)
    n = len(offsets)
    if n == 0:
        z = np.zeros(0, np.int64)
        return z, z, z
    size = len(u8)
    if int(offsets.max()) + 31 + 2 > size:
        return None
    ok = u8[offsets] == 0x05
    ok &= (u8[offsets + 9] | (u8[offsets + 10].astype(np.int64) << 8)) == channel_id
    rec_len = gather_u64(u8, offsets + 1)
    pub = gather_u64(u8, offsets + 23)
    ps, pe = offsets + 31, offsets + 9 + rec_len
    ok &= (pe <= size) & (u8[ps] == 0x0A) & (u8[ps + 1] < 0x80)
    if not ok.all():
        return None
    a = ps + 2 + u8[ps + 1]
    b = a + len(mid)
    if int(b.max()) > size or not (u8[a[:, None] + np.arange(len(mid))] == mid).all():
        return None
    empty = b == pe
    q = np.where(empty, 0, b)  # safe positions for empty packets
    ok = empty | (u8[np.minimum(q, size - 1)] == 0x32)
    b0 = u8[np.minimum(q + 1, size - 1)].astype(np.int64)
    b1 = u8[np.minimum(q + 2, size - 1)].astype(np.int64)
    b2 = u8[np.minimum(q + 3, size - 1)].astype(np.int64)
    vlen = np.where(b0 < 0x80, 1, np.where(b1 < 0x80, 2, 3))
    ok &= empty | (b0 < 0x80) | (b1 < 0x80) | (b2 < 0x80)  # varint ends within 3 bytes
    value = np.where(
        vlen == 1,
        b0,
        np.where(vlen == 2, (b0 & 0x7F) | (b1 << 7), (b0 & 0x7F) | ((b1 & 0x7F) << 7) | (b2 << 14)),
    )
    start = np.where(empty, pe, q + 1 + vlen)
    ok &= empty | ((start + value == pe) & (value % EVENT_STRIDE == 0))
    if not ok.all():
        return None
    return pub, start, pe
