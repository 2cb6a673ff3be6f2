"""Image sources merged into a converted episode: a video file, a folder of images, or an npz.

Frame times (int ns on the episode clock):

* video (``.mp4``, ``.avi``, ...): frame ``i`` at ``start + i / fps`` (the container's fps);
* folder: the number that ends each file name; with a decimal point it is seconds
  (``12.345.png``), an integer of 16 or more digits is nanoseconds (Unix-epoch stamps as ROS
  extractors write), a shorter integer is a frame index at the stream's nominal rate (25 Hz):
  ``start + index / 25 Hz``; files without a number are taken in name order as indices;
* ``.npz``: ``frames`` (or ``images``), uint8 (N, H, W, 3) RGB or (N, H, W), and times
  ``t_ns``, ``t_us`` or ``t_s`` (or ``timestamps``, seconds); without times, the nominal rate.

``start`` is the episode start (event-file time zero, or its first event when the file
carries absolute times). OpenCV decodes video and image files (BGR, turned into RGB).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from mitas_data.episode.spec import STREAMS
from mitas_data.errors import DataError

VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mjpeg", ".mjpg")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")
_NUMBER = re.compile(r"(\d+(?:\.\d+)?)$")


@dataclass(slots=True)
class ImageSource:
    """One image stream's frames: times int64 ns (N,), frame shape, and how to read them."""

    stream: str
    path: Path
    kind: str  # video, folder or npz
    times: NDArray[np.int64]
    shape: tuple[int, ...]
    files: list[Path] | None = None

    @property
    def rate_hz(self) -> float:
        span = int(self.times[-1] - self.times[0]) if len(self.times) > 1 else 0
        return (len(self.times) - 1) / (span / 1e9) if span > 0 else 1.0

    def frames(self) -> Iterator[tuple[int, NDArray[np.uint8]]]:
        """(time ns, frame) in time order; RGB (H, W, 3), or (H, W) for ``evetac_frames``."""
        mono = self.stream == "evetac_frames"
        if self.kind == "npz":
            data = _npz_frames(self.path)
            for t, f in zip(self.times.tolist(), data, strict=True):
                yield t, _colour(f, mono, bgr=False)
            return
        if self.kind == "folder":
            for t, f in zip(self.times.tolist(), self.files or [], strict=True):
                yield t, _colour(_imread(f, self.stream), mono, bgr=True)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            for i, t in enumerate(self.times.tolist()):
                ok, frame = cap.read()
                if not ok:
                    if i == 0:
                        raise DataError("cannot decode video", path=self.path, stream=self.stream)
                    return
                yield t, _colour(np.asarray(frame, np.uint8), mono, bgr=True)
        finally:
            cap.release()


def open_images(stream: str, path: Path, *, start_ns: int) -> ImageSource:
    """The frame times and shape of one image source (frames are decoded later)."""
    spec = STREAMS.get(stream)
    if spec is None or spec.kind != "image":
        images = ", ".join(s for s, v in STREAMS.items() if v.kind == "image")
        raise DataError(f"{stream!r} is not an image stream (one of {images})", path=path)
    if not path.exists():
        raise DataError("no such file or folder", path=path, stream=stream)
    period = 1e9 / spec.nominal_rate_hz
    if path.is_dir():
        src = _folder(stream, path, start_ns, period)
    elif path.suffix.lower() == ".npz":
        src = _npz(stream, path, start_ns, period)
    elif path.suffix.lower() in VIDEO_SUFFIXES:
        src = _video(stream, path, start_ns)
    else:
        raise DataError(
            f"unknown image source {path.suffix!r}: give a video "
            f"({', '.join(VIDEO_SUFFIXES)}), a folder of images or an .npz",
            path=path,
            stream=stream,
        )
    if len(src.times) == 0:
        raise DataError("the image source holds no frames", path=path, stream=stream)
    bad = np.flatnonzero(np.diff(src.times) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise DataError(
            f"frame {i} at {int(src.times[i])} ns is not after frame {i - 1} "
            f"({int(src.times[i - 1])} ns)",
            path=path,
            stream=stream,
            time_ns=int(src.times[i]),
        )
    return src


def _colour(frame: NDArray[np.uint8], mono: bool, *, bgr: bool) -> NDArray[np.uint8]:
    if frame.dtype != np.uint8:
        raise DataError(f"frames must be uint8, got {frame.dtype}")
    if frame.ndim == 3 and frame.shape[2] == 4:
        frame = frame[..., :3]
    if mono:
        if frame.ndim == 3:
            code = cv2.COLOR_BGR2GRAY if bgr else cv2.COLOR_RGB2GRAY
            return np.ascontiguousarray(cv2.cvtColor(frame, code))
        return np.ascontiguousarray(frame)
    if frame.ndim == 2:
        return np.ascontiguousarray(cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB))
    return np.ascontiguousarray(frame[..., ::-1] if bgr else frame)


def _imread(path: Path, stream: str) -> NDArray[np.uint8]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint8:
        raise DataError("cannot read as an 8-bit image", path=path, stream=stream)
    return np.asarray(img)


def _folder(stream: str, path: Path, start_ns: int, period: float) -> ImageSource:
    files = [f for f in path.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES and f.is_file()]
    if not files:
        raise DataError("the folder holds no images", path=path, stream=stream)
    nums = [_NUMBER.search(f.stem) for f in files]
    if all(nums):
        text = [m.group(1) for m in nums if m]
        order = np.argsort([float(s) for s in text], kind="stable")
        files = [files[i] for i in order]
        text = [text[i] for i in order]
        if all("." in s for s in text):
            times = np.round(np.array([float(s) for s in text]) * 1e9).astype(np.int64)
        elif all(len(s) >= 16 and "." not in s for s in text):
            times = np.array([int(s) for s in text], np.int64)
        else:
            idx = np.array([float(s) for s in text])
            times = start_ns + np.round(idx * period).astype(np.int64)
    else:
        files = sorted(files)
        times = start_ns + np.round(np.arange(len(files)) * period).astype(np.int64)
    first = _colour(_imread(files[0], stream), stream == "evetac_frames", bgr=True)
    return ImageSource(stream, path, "folder", times, first.shape, files)


def _npz_frames(path: Path) -> NDArray[np.uint8]:
    try:
        with np.load(path, allow_pickle=False) as z:
            key = "frames" if "frames" in z.files else "images"
            return np.asarray(z[key])
    except Exception as err:  # OSError, ValueError, BadZipFile, KeyError
        raise DataError(f"cannot read frames: {err}", path=path) from err


def _npz(stream: str, path: Path, start_ns: int, period: float) -> ImageSource:
    try:
        with np.load(path, allow_pickle=False) as z:
            if "frames" not in z.files and "images" not in z.files:
                raise DataError(
                    f"no array frames (or images) among {', '.join(z.files)}",
                    path=path,
                    stream=stream,
                )
            first = np.asarray(z["frames" if "frames" in z.files else "images"])
            n = len(first)
            if "t_ns" in z.files:
                times = np.asarray(z["t_ns"]).astype(np.int64)
            elif "t_us" in z.files:
                times = np.asarray(z["t_us"]).astype(np.int64) * 1000
            elif "t_s" in z.files or "timestamps" in z.files:
                s = np.asarray(z["t_s" if "t_s" in z.files else "timestamps"], np.float64)
                times = np.round(s * 1e9).astype(np.int64)
            else:
                times = start_ns + np.round(np.arange(n) * period).astype(np.int64)
    except DataError:
        raise
    except Exception as err:  # OSError, ValueError, BadZipFile
        raise DataError(f"cannot read npz file: {err}", path=path, stream=stream) from err
    if first.dtype != np.uint8 or first.ndim not in (3, 4) or times.shape != (n,):
        raise DataError(
            f"frames must be uint8 (N, H, W[, 3]) with N times; got {first.dtype} "
            f"{first.shape} and {times.shape[0]} times",
            path=path,
            stream=stream,
        )
    shape = _colour(first[0], stream == "evetac_frames", bgr=False).shape if n else ()
    return ImageSource(stream, path, "npz", times, shape)


def _video(stream: str, path: Path, start_ns: int) -> ImageSource:
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise DataError("cannot open video", path=path, stream=stream)
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        ok, frame = cap.read()
        if not ok:
            raise DataError("cannot decode video", path=path, stream=stream)
        n = 1
        while cap.grab():  # count frames (container counts can be estimates)
            n += 1
    finally:
        cap.release()
    if not fps > 0:
        raise DataError("the video gives no frame rate", path=path, stream=stream)
    times = start_ns + np.round(np.arange(n) * (1e9 / fps)).astype(np.int64)
    shape = _colour(np.asarray(frame, np.uint8), stream == "evetac_frames", bgr=True).shape
    return ImageSource(stream, path, "video", times, shape)
