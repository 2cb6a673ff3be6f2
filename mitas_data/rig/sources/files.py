"""Dry-run camera sources: a video file or an image folder played as a live camera, paced at
its rate. Like a camera driver, the source holds ``buffer_frames`` (default 4) frames: a reader
that falls further behind loses the oldest, and each lost frame is counted as a sensor drop."""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from mitas_data.functional.frames import crop_resize

from ...episode import SensorInfo
from ..base import DeviceError, HostClock, Sample
from ..config import SourceConfig
from .common import Stamper, sleep_until

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".ppm")


class _PacedFrames:
    """Common part: frame k is due at open + k / rate; ``read`` returns the due frame."""

    kind = "file"

    def __init__(self, cfg: SourceConfig, *, base: Path, default_model: str) -> None:
        t = cfg.table
        self.name = cfg.name
        self.streams: tuple[str, ...] = (cfg.name,)
        self.path = t.path_of("path", base=base)
        self.loop = t.get("loop", bool, True)
        self.crop = t.get("crop", float, 0.0)
        if not 0.0 <= self.crop < 0.5:
            raise t.error("crop", f"must be in [0, 0.5), got {self.crop}")
        w, h = t.opt("width", int), t.opt("height", int)
        self.out_wh: tuple[int, int] | None = (w, h) if w and h else None
        self.rate_hz = t.opt("rate_hz", float)
        self.model = t.get("model", str, default_model)
        self.serial = t.get("serial", str, str(self.path))
        self.mm_per_px = t.opt("mm_per_px", float)
        self.buffer = t.get("buffer_frames", int, 4)
        if self.buffer < 0:
            raise t.error("buffer_frames", f"must be >= 0, got {self.buffer}")
        t.check_unknown()
        self.device = f"{cfg.name} ({self.model}, {self.path})"
        self._stamper = Stamper()
        self._dropped = 0
        self._index = 0  # next frame to deliver (episode frame number)
        self._done = False
        self._reference: np.ndarray | None = None
        self._table = t
        self._shape: tuple[int, int] | None = None

    # --- subclass hooks ---------------------------------------------------------------------
    def _open_file(self) -> float | None:
        """Open the file; returns its own rate (Hz) if it has one."""
        raise NotImplementedError

    def _frame(self) -> np.ndarray | None:
        """Decode the next file frame (BGR), or None at the end."""
        raise NotImplementedError

    def _skip(self) -> bool:
        """Pass over the next file frame; False at the end."""
        return self._frame() is not None

    def _rewind(self) -> None:
        raise NotImplementedError

    # --- Source protocol --------------------------------------------------------------------
    def open(self, clock: HostClock) -> None:
        own = self._open_file()
        rate = self.rate_hz or own
        if not rate or rate <= 0:
            raise self._table.error("rate_hz", "the file has no frame rate: give rate_hz")
        self.rate_hz = float(rate)
        self._period_ns = round(1e9 / self.rate_hz)
        first = self._next()
        if first is None:
            raise DeviceError("holds no frames", device=self.device)
        self._reference = first
        self._pending: np.ndarray | None = first
        self._shape = first.shape[:2]
        self._clock = clock
        self._t0 = -1  # the pacing starts at the first read (when the recorder starts)

    def _next(self) -> np.ndarray | None:
        bgr = self._frame()
        if bgr is None and self.loop:
            self._rewind()
            bgr = self._frame()
        if bgr is None:
            return None
        rgb = (
            cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
            if bgr.ndim == 3
            else cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB)
        )
        return crop_resize(rgb, crop=self.crop, out_wh=self.out_wh)

    def read(self) -> list[Sample]:
        if self._done:
            time.sleep(0.01)
            return []
        if self._t0 < 0:
            self._t0 = time.monotonic_ns()
        due = self._t0 + self._index * self._period_ns
        sleep_until(due)
        now = time.monotonic_ns()
        if now < due:
            return []
        # frames whose time has passed beyond the driver's buffer are lost, as on a camera
        late = (now - due) // self._period_ns - self.buffer
        for _ in range(max(0, int(late))):
            if not self._advance_skip():
                return []
        frame = self._pending if self._pending is not None else self._next()
        self._pending = None
        if frame is None:
            self._done = True
            return []
        t_pub = self._clock.to_host(self._t0 + self._index * self._period_ns)
        self._index += 1
        return [self._stamper.sample(self.name, self._clock.to_host(now), t_pub, frame)]

    def _advance_skip(self) -> bool:
        if self._pending is not None:
            self._pending = None
        elif not self._skip():
            if not self.loop:
                self._done = True
                return False
            self._rewind()
            if not self._skip():
                self._done = True
                return False
        self._index += 1
        self._dropped += 1
        return True

    def close(self) -> None:
        pass

    def sensor_infos(self) -> dict[str, SensorInfo]:
        h, w = self._shape or (0, 0)
        return {self.name: SensorInfo(self.model, self.serial, w, h, float(self.rate_hz or 0))}

    def references(self) -> dict[str, np.ndarray]:
        if self.name == "gelsight" and self._reference is not None:
            return {"gelsight": self._reference}
        return {}

    def calibration(self) -> dict[str, str]:
        return {f"{self.name}.mm_per_px": repr(self.mm_per_px)} if self.mm_per_px else {}

    def sensor_drops(self) -> dict[str, int]:
        return {self.name: self._dropped}

    @property
    def finished(self) -> bool:
        return self._done


class VideoFileCamera(_PacedFrames):
    """``kind = "video"``: a video file (anything OpenCV reads) as a camera, at its own fps."""

    def __init__(self, cfg: SourceConfig, *, base: Path) -> None:
        super().__init__(cfg, base=base, default_model="video file")
        self._cap: cv2.VideoCapture | None = None

    def _open_file(self) -> float | None:
        self._cap = cv2.VideoCapture(str(self.path))
        if not self._cap.isOpened():
            raise DeviceError("OpenCV cannot open this video file", device=self.device)
        fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        return fps if fps > 0 else None

    def _frame(self) -> np.ndarray | None:
        if self._cap is None:
            return None
        ok, frame = self._cap.read()
        return frame if ok else None

    def _skip(self) -> bool:
        return self._cap is not None and bool(self._cap.grab())

    def _rewind(self) -> None:
        if self._cap is not None:
            self._cap.release()
        self._cap = cv2.VideoCapture(str(self.path))

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class ImageFolderCamera(_PacedFrames):
    """``kind = "images"``: the images of a folder, in name order, as a camera at ``rate_hz``."""

    def __init__(self, cfg: SourceConfig, *, base: Path) -> None:
        super().__init__(cfg, base=base, default_model="image folder")
        if not self.path.is_dir():
            raise cfg.table.error("path", f"{self.path} is not a folder")
        self.files = sorted(p for p in self.path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.files:
            raise cfg.table.error("path", f"no images ({', '.join(IMAGE_SUFFIXES)}) in {self.path}")
        self._i = 0

    def _open_file(self) -> float | None:
        self._i = 0
        return None

    def _frame(self) -> np.ndarray | None:
        if self._i >= len(self.files):
            return None
        path = self.files[self._i]
        self._i += 1
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise DeviceError(f"cannot decode image {path.name}", device=self.device)
        return img

    def _skip(self) -> bool:
        if self._i >= len(self.files):
            return False
        self._i += 1
        return True

    def _rewind(self) -> None:
        self._i = 0
