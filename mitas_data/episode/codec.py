"""Encode and decode the protobuf messages of each stream (format v1).

Pure functions between numpy arrays and serialized protobuf bytes; the writer, reader, validator
and recovery all go through these so that every file is written and read one way.
"""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from google.protobuf.message import DecodeError

from ..errors import DataError
from .proto.mitas_pb2 import Action, Gripper
from .spec import EVENT_DTYPE, PACKED_EVENT_DTYPE

#: Longest span of event times inside one packet, ns (the packed ``t`` is µs after the stamp).
MAX_PACKET_SPAN_NS = 100_000_000

MESSAGE_TYPES: dict[str, Any] = {
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.RawImage": RawImage,
    "foxglove.PointCloud": PointCloud,
    "foxglove.PoseInFrame": PoseInFrame,
    "mitas.v1.Action": Action,
    "mitas.v1.Gripper": Gripper,
}

_EVENT_FIELDS = (
    ("x", 0, PackedElementField.UINT16),
    ("y", 2, PackedElementField.UINT16),
    ("t", 4, PackedElementField.UINT32),
    ("p", 8, PackedElementField.UINT8),
)


def _stamp(msg: Any, t_ns: int) -> None:
    msg.timestamp.seconds, msg.timestamp.nanos = divmod(int(t_ns), 1_000_000_000)


def stamp_ns(msg: Any) -> int:
    """The message's ``timestamp`` field as int nanoseconds."""
    return int(msg.timestamp.seconds) * 1_000_000_000 + int(msg.timestamp.nanos)


# --- images ---------------------------------------------------------------------------------


def encode_jpeg(t_ns: int, rgb: np.ndarray, *, frame_id: str, quality: int) -> bytes:
    """RGB uint8 (H, W, 3) → serialized ``foxglove.CompressedImage`` (JPEG)."""
    ok, buf = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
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
        return stamp_ns(cmsg), np.ascontiguousarray(bgr[..., ::-1])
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
    """Time the packed event offsets count from: the packet stamp floored to a microsecond."""
    return (int(stamp_ns) // 1000) * 1000


def encode_events(t_ns: int, events: np.ndarray, *, frame_id: str) -> bytes:
    """Events (``EVENT_DTYPE``, all ``t`` in [t_ns, t_ns + 100 ms)) → ``foxglove.PointCloud``.

    Packed times are whole microseconds after the stamp floored to a microsecond, so events
    stamped on whole microseconds (as a DVS gives them) round-trip exactly.
    """
    packed = np.empty(len(events), PACKED_EVENT_DTYPE)
    packed["x"] = events["x"]
    packed["y"] = events["y"]
    packed["t"] = (events["t"] - event_base(t_ns)) // 1000
    packed["p"] = events["p"]
    msg = PointCloud(
        frame_id=frame_id, point_stride=PACKED_EVENT_DTYPE.itemsize, data=packed.tobytes()
    )
    _stamp(msg, t_ns)
    msg.pose.position.SetInParent()
    msg.pose.orientation.w = 1.0
    for name, offset, numeric in _EVENT_FIELDS:
        msg.fields.add(name=name, offset=offset, type=numeric)
    return bytes(msg.SerializeToString())


def decode_events(data: bytes) -> tuple[int, np.ndarray]:
    """``foxglove.PointCloud`` with the mitas event layout → (stamp ns, ``EVENT_DTYPE`` array).

    Absolute event times are the stamp floored to a microsecond plus the packed offset.
    """
    msg = PointCloud.FromString(data)
    layout = tuple((f.name, f.offset, f.type) for f in msg.fields)
    if layout != _EVENT_FIELDS or msg.point_stride != PACKED_EVENT_DTYPE.itemsize:
        raise DataError(f"PointCloud is not in the mitas event layout (fields {layout})")
    if len(msg.data) % PACKED_EVENT_DTYPE.itemsize:
        raise DataError(f"event blob of {len(msg.data)} bytes is not a multiple of 9")
    packed = np.frombuffer(msg.data, PACKED_EVENT_DTYPE)
    t0 = stamp_ns(msg)
    events = np.empty(len(packed), EVENT_DTYPE)
    events["t"] = packed["t"].astype(np.int64) * 1000 + event_base(t0)
    events["x"] = packed["x"]
    events["y"] = packed["y"]
    events["p"] = packed["p"]
    return t0, events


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


def decode_any(schema: str, data: bytes) -> int:
    """Decode a message of any mitas schema fully; returns its stamp. Raises ``DataError``."""
    try:
        if schema in ("foxglove.CompressedImage", "foxglove.RawImage"):
            return decode_image(schema, data)[0]
        if schema == "foxglove.PointCloud":
            return decode_events(data)[0]
        if schema == "foxglove.PoseInFrame":
            return decode_pose(data)[0]
        if schema == "mitas.v1.Action":
            return decode_action(data)[0]
        if schema == "mitas.v1.Gripper":
            return decode_gripper(data)[0]
    except DecodeError as err:
        raise DataError(f"corrupt {schema} message: {err}") from err
    raise DataError(f"unknown schema {schema!r}")
