"""Deserialised ROS messages (rosbags objects) → arrays the episode writer takes.

Pure helpers: images to uint8 RGB or mono (with optional resize and colour-order override),
poses to position + quaternion, delta actions from consecutive poses at the control rate.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import DataError

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
EVENT_ARRAY = "dvs_msgs/msg/EventArray"

_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "8UC1": 1, "8UC3": 3, "rgba8": 4, "bgra8": 4}


def stamp_ns(msg: Any) -> int:
    """The message's ``header.stamp`` as int ns."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)


def image_array(msg: Any, msgtype: str) -> NDArray[np.uint8]:
    """``Image`` or ``CompressedImage`` → uint8 (H, W) mono or (H, W, C) in the encoding's order;
    returns the array and leaves colour handling to :func:`to_stream_image`."""
    if msgtype == COMPRESSED_IMAGE:
        buf = np.asarray(msg.data, np.uint8)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise DataError(f"cannot decode {msg.format!r} compressed image")
        return np.asarray(img, np.uint8)  # OpenCV decodes colour as BGR
    enc = str(msg.encoding)
    ch = _CHANNELS.get(enc)
    if ch is None:
        raise DataError(f"unsupported image encoding {enc!r} (rgb8, bgr8, mono8 are)")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, np.uint8)
    if step < w * ch or data.size < h * step:
        raise DataError(f"image data of {data.size} bytes is too short for {w}x{h} {enc}")
    rows = data[: h * step].reshape(h, step)[:, : w * ch]
    return rows.reshape(h, w, ch) if ch > 1 else rows.reshape(h, w)


def source_order(msg: Any, msgtype: str) -> str:
    """Channel order of :func:`image_array`'s output: ``rgb``, ``bgr`` or ``mono``."""
    if msgtype == COMPRESSED_IMAGE:
        return "bgr"
    enc = str(msg.encoding)
    if _CHANNELS.get(enc) == 1:
        return "mono"
    return "rgb" if enc.startswith("rgb") else "bgr"


def to_stream_image(
    img: NDArray[np.uint8],
    order: str,
    *,
    mono: bool,
    resize: tuple[int, int] | None = None,
) -> NDArray[np.uint8]:
    """Convert to RGB (H, W, 3) or mono (H, W) and resize to ``resize`` = (width, height).

    ``order`` is the input's channel order (``rgb``, ``bgr`` or ``mono``). Mono output is
    resized with nearest neighbour so event-image levels (127 = no event) stay exact.
    """
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if mono:
        if img.ndim == 3:
            code = cv2.COLOR_RGB2GRAY if order == "rgb" else cv2.COLOR_BGR2GRAY
            img = np.asarray(cv2.cvtColor(np.ascontiguousarray(img), code), np.uint8)
    elif img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    elif order == "bgr":
        img = img[..., ::-1]
    if resize is not None and (img.shape[1], img.shape[0]) != resize:
        interp = cv2.INTER_NEAREST if mono else cv2.INTER_AREA
        img = np.asarray(
            cv2.resize(np.ascontiguousarray(img), resize, interpolation=interp), np.uint8
        )
    return np.ascontiguousarray(img)


def pose_arrays(msg: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``PoseStamped`` → position (3,) m and quaternion (x, y, z, w)."""
    p, q = msg.pose.position, msg.pose.orientation
    return np.array([p.x, p.y, p.z], float), np.array([q.x, q.y, q.z, q.w], float)


def quaternion_yaw(q: NDArray[np.float64]) -> NDArray[np.float64]:
    """Yaw about z, rad, of quaternions ``[..., 4]`` (x, y, z, w)."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.asarray(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def actions_from_poses(
    t_ns: NDArray[np.int64],
    position_m: NDArray[np.float64],
    yaw_rad: NDArray[np.float64],
    *,
    rate_hz: float,
) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Delta actions at ``rate_hz`` from a pose trajectory.

    Control ticks start at the first pose and step by the control period while the next tick
    still lies within the trajectory; poses are interpolated linearly (yaw unwrapped). The
    action at tick ``k`` is the motion to tick ``k+1``: (dx, dy) rotated into the end-effector
    frame at tick ``k`` (the sim's convention), dz, and dyaw, stamped at tick ``k``.

    Returns:
        ``(times int64 [K] ns, actions float64 [K, 4])``.
    """
    t = np.asarray(t_ns, np.int64)
    if len(t) < 2 or np.any(np.diff(t) <= 0):
        raise DataError("need at least two poses with strictly increasing times")
    if not rate_hz > 0:
        raise DataError(f"control rate must be > 0 Hz, got {rate_hz}")
    period = round(1e9 / rate_hz)
    n_ticks = int((t[-1] - t[0]) // period) + 1
    if n_ticks < 2:
        raise DataError("the pose trajectory is shorter than one control period")
    ticks = t[0] + period * np.arange(n_ticks, dtype=np.int64)
    rel = (t - t[0]).astype(np.float64)
    tr = (ticks - t[0]).astype(np.float64)
    pos = np.stack([np.interp(tr, rel, position_m[:, i]) for i in range(3)], axis=1)
    yaw = np.interp(tr, rel, np.unwrap(yaw_rad))
    d = np.diff(pos, axis=0)
    c, s = np.cos(yaw[:-1]), np.sin(yaw[:-1])
    out = np.stack(
        [c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2], np.diff(yaw)], 1
    )
    return ticks[:-1], out
