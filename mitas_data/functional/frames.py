"""Frame-stream kernels: uniform sample times, latest-frame lookup, resizing, value mapping.

Sampling policy (all times int nanoseconds): an observation at time ``t`` with window length ``L``
samples ``n`` times uniformly over the closed window ``[t − L, t]``, both ends included:
``s_k = t − L + floor(k·L / (n − 1))`` for ``k = 0 … n−1`` (oldest first; ``n = 1`` gives
``s_0 = t``). Each sample takes the latest frame stamped at or before ``s_k``. A sample earlier
than the stream's first frame takes the first frame (policy ``"repeat"``, edge padding) or raises
:class:`~mitas_data.errors.DataError` (policy ``"error"``).
"""

from __future__ import annotations

from typing import Literal

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from mitas_data.episode.spec import EVENT_FRAME_NEUTRAL
from mitas_data.errors import ConfigError, DataError

BeforeFirst = Literal["repeat", "error"]


def sample_times(obs_ns: ArrayLike, *, window_ns: int, n: int) -> NDArray[np.int64]:
    """Uniform sample times of each observation window, int64 ``[N, n]`` (oldest first)."""
    if int(n) < 1:
        raise ConfigError(f"must be >= 1, got {n}", field="n_frames")
    if int(window_ns) < 0:
        raise ConfigError(f"must be >= 0, got {window_ns}", field="window_ns")
    t = np.asarray(obs_ns, dtype=np.int64).reshape(-1)
    if n == 1:
        return t[:, None].copy()
    k = np.arange(n, dtype=np.int64)
    return t[:, None] - np.int64(window_ns) + (k * int(window_ns)) // (n - 1)


def latest_at_or_before(
    frame_ns: ArrayLike, query_ns: ArrayLike, *, before_first: BeforeFirst = "repeat"
) -> NDArray[np.int64]:
    """Index of the latest frame stamped at or before each query time (same shape as query).

    Args:
        frame_ns: frame timestamps, int ns, non-decreasing, at least one.
        query_ns: sample times, int ns, any shape.
        before_first: ``"repeat"`` maps times before the first frame to index 0; ``"error"``
            raises :class:`DataError`.
    """
    f = np.asarray(frame_ns, dtype=np.int64).reshape(-1)
    q = np.asarray(query_ns, dtype=np.int64)
    if f.shape[0] == 0:
        raise DataError("the stream has no frames to sample from")
    if f.shape[0] > 1 and bool(np.any(f[1:] < f[:-1])):
        raise DataError("frame timestamps are not sorted")
    idx = np.searchsorted(f, q, side="right") - 1
    if bool(np.any(idx < 0)):
        if before_first == "error":
            first = int(q[idx < 0].min())
            raise DataError(
                f"sample time {first} ns lies before the stream's first frame ({int(f[0])} ns)",
                time_ns=first,
                hint="use before_first='repeat' or drop early observations",
            )
        if before_first != "repeat":
            raise ConfigError(f"unknown policy {before_first!r}", field="before_first")
        idx = np.maximum(idx, 0)
    return idx.astype(np.int64)


def resize_frames(frames: NDArray[np.uint8], out_hw: tuple[int, int]) -> NDArray[np.uint8]:
    """Resize uint8 frames ``[N, H, W]`` or ``[N, H, W, C]`` to ``out_hw`` (area interpolation).

    Frames already at ``out_hw`` are returned as is (no copy).
    """
    if frames.ndim not in (3, 4):
        raise DataError(f"frames must be [N, H, W] or [N, H, W, C], got shape {frames.shape}")
    h, w = int(out_hw[0]), int(out_hw[1])
    if h < 1 or w < 1:
        raise ConfigError(f"must be positive, got {out_hw}", field="out_hw")
    if frames.shape[1:3] == (h, w):
        return frames
    out = np.empty((frames.shape[0], h, w, *frames.shape[3:]), dtype=np.uint8)
    for i in range(frames.shape[0]):
        out[i] = cv2.resize(frames[i], (w, h), interpolation=cv2.INTER_AREA).reshape(out.shape[1:])
    return out


def stack_unit(frames: NDArray[np.uint8]) -> NDArray[np.float32]:
    """RGB frames ``[n, H, W, 3]`` → float32 ``[3n, H, W]`` in ``[0, 1]``, frames stacked on
    channels oldest first (channel ``3k + c`` is colour ``c`` of frame ``k``)."""
    if frames.ndim != 4:
        raise DataError(f"frames must be [n, H, W, C], got shape {frames.shape}")
    n, h, w, c = frames.shape
    chw = np.ascontiguousarray(frames.transpose(0, 3, 1, 2)).reshape(n * c, h, w)
    out = chw.astype(np.float32)
    out *= np.float32(1.0 / 255.0)
    return out


def event_frames_to_signed(frames: NDArray[np.uint8]) -> NDArray[np.float32]:
    """Integrated Evetac images (127 = no event) → float32 ``clip((v − 127)/255, −½, ½)``."""
    out = frames.astype(np.float32)
    out -= np.float32(EVENT_FRAME_NEUTRAL)
    out *= np.float32(1.0 / 255.0)
    np.clip(out, -0.5, 0.5, out=out)
    return out


def crop_resize(image: np.ndarray, *, crop: float, out_wh: tuple[int, int] | None) -> np.ndarray:
    """Cut ``crop`` (fraction, 0 ≤ crop < 0.5) off every border, then resize to ``out_wh``
    (width, height; area interpolation). The GelSight Mini's vendor code uses crop 0.15 on its
    3280×2464 frame and resizes to 320×240."""
    if not 0.0 <= crop < 0.5:
        raise DataError(f"crop fraction {crop} is not in [0, 0.5)")
    h, w = image.shape[:2]
    dy, dx = round(h * crop), round(w * crop)
    cut = image[dy : h - dy, dx : w - dx]
    if out_wh is None or (cut.shape[1], cut.shape[0]) == tuple(out_wh):
        return np.ascontiguousarray(cut)
    return cv2.resize(cut, tuple(out_wh), interpolation=cv2.INTER_AREA)


def frames_skipped(gap_ns: int, period_ns: int) -> int:
    """Frames a camera skipped between two received frames ``gap_ns`` apart (nominal period
    ``period_ns``): 0 for gaps under 1.5 periods, else round(gap / period) - 1."""
    if period_ns <= 0 or gap_ns < 1.5 * period_ns:
        return 0
    return round(gap_ns / period_ns) - 1
