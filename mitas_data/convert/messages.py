"""Deserialised ROS messages (rosbags objects) → arrays the episode writer takes.

Pure helpers: images to uint8 RGB or mono (with optional resize and colour-order override),
poses and transforms to position + quaternion, tf lookups by frame pair, gripper widths from
joint states, delta actions from consecutive poses at the control rate (batch and streaming).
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
TRANSFORM_STAMPED = "geometry_msgs/msg/TransformStamped"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
JOINT_STATE = "sensor_msgs/msg/JointState"
FLOAT32 = "std_msgs/msg/Float32"
FLOAT64 = "std_msgs/msg/Float64"
BOOL = "std_msgs/msg/Bool"
EMPTY = "std_msgs/msg/Empty"
EVENT_ARRAY = "dvs_msgs/msg/EventArray"
EVENT_PACKET = "event_camera_msgs/msg/EventPacket"

#: ``tf2_msgs/TFMessage`` (not in rosbags' Noetic store), for registering.
TF_MESSAGE_MSG = "geometry_msgs/TransformStamped[] transforms\n"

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


def transform_arrays(tf: Any) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``TransformStamped`` → translation (3,) m and rotation quaternion (x, y, z, w)."""
    t, q = tf.transform.translation, tf.transform.rotation
    return np.array([t.x, t.y, t.z], float), np.array([q.x, q.y, q.z, q.w], float)


def frame(name: str) -> str:
    """A tf frame id without ROS 1's optional leading slash."""
    return str(name).lstrip("/")


def pick_transform(transforms: list[Any], *, parent: str | None, child: str | None) -> Any | None:
    """The last transform of ``transforms`` from ``parent`` to ``child`` (None: any), or None."""
    found = None
    for tf in transforms:
        if (parent is None or frame(tf.header.frame_id) == frame(parent)) and (
            child is None or frame(tf.child_frame_id) == frame(child)
        ):
            found = tf
    return found


#: Finger joints of a Franka Hand; any joint named ``*finger*`` is taken when none is given.
FINGER_WORD = "finger"


def gripper_width(msg: Any, joints: tuple[str, ...] | None) -> float | None:
    """``JointState`` → gripper opening, m: the sum of the finger joint positions (each finger's
    travel, as a Franka Hand publishes them), or None if the message has none of the joints."""
    names = [str(n) for n in msg.name]
    pos = np.asarray(msg.position, float)
    pick = (
        [i for i, n in enumerate(names) if n in joints]
        if joints
        else [i for i, n in enumerate(names) if FINGER_WORD in n]
    )
    if not pick or len(pos) < len(names):
        return None
    if joints and len(pick) != len(joints):
        return None
    return float(pos[pick].sum())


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


def _unwrap_step(prev: float, new: float) -> float:
    """``new`` shifted by whole turns to within π of ``prev`` (``np.unwrap``'s rule)."""
    dd = new - prev
    ddmod = (dd + np.pi) % (2 * np.pi) - np.pi
    if ddmod == -np.pi and dd > 0:
        ddmod = np.pi
    return prev + (ddmod if abs(dd) >= np.pi else dd)


class ActionDeriver:
    """Streaming :func:`actions_from_poses`: feed poses in time order, get actions as soon as
    the next control tick is known, so memory stays constant. Same ticks and values.
    """

    def __init__(self, *, rate_hz: float) -> None:
        if not rate_hz > 0:
            raise DataError(f"control rate must be > 0 Hz, got {rate_hz}")
        self.period = round(1e9 / rate_hz)
        self._t0: int | None = None
        self._prev: tuple[int, NDArray[np.float64], float] | None = None
        self._tick: tuple[int, NDArray[np.float64], float] | None = None  # last tick's pose
        self._next = 0  # index of the next tick to interpolate
        self.count = 0

    def feed(
        self, t_ns: int, position_m: NDArray[np.float64], yaw_rad: float
    ) -> list[tuple[int, NDArray[np.float64]]]:
        """Add one pose; returns the ``(tick ns, (dx, dy, dz, dyaw))`` actions now complete."""
        t = int(t_ns)
        pos = np.asarray(position_m, float)
        if self._t0 is None:
            self._t0 = t
        t0 = self._t0
        if self._prev is None:
            yaw = float(yaw_rad)
        else:
            if t <= self._prev[0]:
                raise DataError("need poses with strictly increasing times")
            yaw = _unwrap_step(self._prev[2], float(yaw_rad))
        out = []
        while (tick := t0 + self._next * self.period) <= t:
            if tick == t or self._prev is None:
                pose = (tick, pos, yaw)
            else:
                tp, pp, yp = self._prev
                f = (tick - tp) / (t - tp)
                pose = (tick, pp + (pos - pp) * f, yp + (yaw - yp) * f)
            if self._tick is not None:
                out.append((self._tick[0], self._delta(self._tick, pose)))
                self.count += 1
            self._tick = pose
            self._next += 1
        self._prev = (t, pos, yaw)
        return out

    @staticmethod
    def _delta(
        a: tuple[int, NDArray[np.float64], float], b: tuple[int, NDArray[np.float64], float]
    ) -> NDArray[np.float64]:
        d = b[1] - a[1]
        c, s = np.cos(a[2]), np.sin(a[2])
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2], b[2] - a[2]])
