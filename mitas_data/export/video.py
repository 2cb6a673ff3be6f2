"""MP4 (H.264) writing and reading with PyAV, one frame per ``1/fps`` tick: frame ``i`` of a
file has ``pts = i`` in a ``1/fps`` time base, so its timestamp is exactly ``i / fps`` s (what
LeRobot's decoders match query times against).

Two qualities (:class:`VideoCodec`): camera footage as H.264 yuv420p at crf 23 (what LeRobot and
browsers play), and tactile images as H.264 4:4:4 at crf 0 (lossless in YUV: only the RGB↔YUV
rounding is lost, measured 52 dB PSNR and at most 2 grey levels on sim GelSight frames)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import UsageError

CODEC = "libx264"
#: Keyframe interval (LeRobot encodes with g=2 for fast random access).
GOP = 2


@dataclass(frozen=True, slots=True)
class VideoCodec:
    """An H.264 encoding: pixel format and constant rate factor (0 = lossless in YUV)."""

    pix_fmt: str = "yuv420p"
    crf: int = 23


CAMERA = VideoCodec("yuv420p", 23)
NEAR_LOSSLESS = VideoCodec("yuv444p", 0)


def _av() -> Any:
    try:
        import av
    except ImportError:
        raise UsageError(
            "writing LeRobot videos needs the `av` package (PyAV)",
            hint="pip install 'mitas[lerobot]'",
        ) from None
    return av


def even_shape(h: int, w: int) -> tuple[int, int]:
    """yuv420p needs even sizes: the frame is cropped to these (last row/column dropped)."""
    return h - h % 2, w - w % 2


class VideoWriter:
    """Writes RGB uint8 frames (H, W, 3) into an mp4; a context manager."""

    def __init__(
        self, path: Path, *, fps: int, height: int, width: int, codec: VideoCodec = CAMERA
    ) -> None:
        av = _av()
        self.path = path
        self.height, self.width = even_shape(height, width)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        stream = self._container.add_stream(
            CODEC, rate=fps, options={"g": str(GOP), "crf": str(codec.crf), "preset": "veryfast"}
        )
        stream.width, stream.height, stream.pix_fmt = self.width, self.height, codec.pix_fmt
        stream.time_base = Fraction(1, fps)
        stream.thread_count = 1
        self._stream = stream
        self._frame_type = av.VideoFrame
        self.count = 0

    def write(self, rgb: NDArray[np.uint8]) -> None:
        img = np.ascontiguousarray(rgb[: self.height, : self.width])
        frame = self._frame_type.from_ndarray(img, format="rgb24")
        frame.pts = self.count
        self.count += 1
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()

    def __enter__(self) -> VideoWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        else:
            self._container.close()


def decode_rgb(path: Path) -> Iterator[NDArray[np.uint8]]:
    """The frames of an mp4 as RGB uint8 (H, W, 3), in order (what a reader decodes)."""
    av = _av()
    with av.open(str(path)) as container:
        for frame in container.decode(video=0):
            yield frame.to_ndarray(format="rgb24")
