"""Real UVC cameras through OpenCV: a plain camera (``kind = "uvc"``, e.g. the RealSense D435's
RGB sensor as the wrist camera) and the GelSight Mini (``kind = "gelsight_mini"``).

The GelSight Mini is a UVC camera with one mode, MJPG 3280×2464 at 25 fps (≈18 fps seen on
Linux V4L2); as in the vendor code, 15 % is cut off every border and the rest resized (default
320×240, ≈0.063 mm/px). Its no-contact reference is the mean of a few frames captured when the
episode starts (the gripper must be open then). OpenCV gives no frame sequence numbers, so
skipped frames are counted from gaps between receive times (> 1.5 periods).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import cv2
import numpy as np

from mitas_data.functional.frames import crop_resize, frames_skipped

from ...episode import SensorInfo
from ..base import DeviceError, HostClock, Sample
from ..config import SourceConfig
from .common import Stamper

#: GelSight Mini: its single capture mode, vendor border crop and output size, mm per px at it.
GELSIGHT_MODE = (3280, 2464, 25.0)
GELSIGHT_CROP = 0.15
GELSIGHT_OUT = (320, 240)
GELSIGHT_MM_PER_PX_320 = 0.0634


class UvcCamera:
    """``kind = "uvc"``: ``device`` = index (int) or path (``/dev/v4l/by-id/...``); the capture
    mode ``fourcc``, ``capture_width``/``capture_height``/``rate_hz``; output ``width``/``height``
    (resized if the camera delivers another size) and optional ``crop``."""

    def __init__(
        self,
        cfg: SourceConfig,
        *,
        base: Path,
        model: str = "UVC camera",
        mode: tuple[int, int, float] = (640, 480, 25.0),
        crop: float = 0.0,
        out_wh: tuple[int, int] | None = None,
    ) -> None:
        t = cfg.table
        self.name = cfg.name
        self.streams: tuple[str, ...] = (cfg.name,)
        dev = t.data.get("device", 0)
        t.get("device", type(dev), dev)  # marks it used; int or str
        if not isinstance(dev, int | str) or isinstance(dev, bool):
            raise t.error("device", "must be a camera index or a device path")
        self.device_id: int | str = dev
        self.model = t.get("model", str, model)
        self.serial = t.get("serial", str, str(dev))
        self.fourcc = t.get("fourcc", str, "MJPG")
        self.capture_wh = (
            t.get("capture_width", int, mode[0]),
            t.get("capture_height", int, mode[1]),
        )
        self.rate_hz = t.positive("rate_hz", float, mode[2])
        self.crop = t.get("crop", float, crop)
        if not 0.0 <= self.crop < 0.5:
            raise t.error("crop", f"must be in [0, 0.5), got {self.crop}")
        w, h = t.opt("width", int), t.opt("height", int)
        self.out_wh = (w, h) if w and h else out_wh
        self.mm_per_px = t.opt("mm_per_px", float)
        self.warmup = t.get("warmup_frames", int, 5)
        self.n_reference = t.get("reference_frames", int, 0)
        t.check_unknown()
        self.device = f"{cfg.name} ({self.model}, camera {dev})"
        self._cap: cv2.VideoCapture | None = None
        self._stamper = Stamper()
        self._dropped = 0
        self._last_rx: int | None = None
        self._shape: tuple[int, int] = (self.out_wh[1], self.out_wh[0]) if self.out_wh else (0, 0)
        self._reference: np.ndarray | None = None

    def _process(self, bgr: np.ndarray) -> np.ndarray:
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        return crop_resize(rgb, crop=self.crop, out_wh=self.out_wh)

    def open(self, clock: HostClock) -> None:
        self._clock = clock
        api = cv2.CAP_V4L2 if sys.platform.startswith("linux") else cv2.CAP_ANY
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # a DeviceError says it
        try:
            cap = cv2.VideoCapture(self.device_id, api)
        finally:
            cv2.utils.logging.setLogLevel(level)
        if not cap.isOpened():
            cap.release()
            raise DeviceError(
                "the camera does not open (absent, unplugged or in use)",
                device=self.device,
                hint="list cameras with `v4l2-ctl --list-devices` and set `device` in the rig "
                "config (an index or a /dev/v4l/by-id/ path)",
            )
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter.fourcc(*self.fourcc[:4].ljust(4)))
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, self.capture_wh[0])
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, self.capture_wh[1])
        cap.set(cv2.CAP_PROP_FPS, self.rate_hz)
        cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
        self._cap = cap
        frames = []
        for _ in range(self.warmup + max(1, self.n_reference)):
            ok, bgr = cap.read()
            if not ok:
                self.close()
                raise DeviceError("the camera opened but delivers no frames", device=self.device)
            frames.append(self._process(bgr))
        first = frames[-1]
        self._shape = first.shape[:2]
        if self.n_reference:
            stack = np.stack(frames[-self.n_reference :]).astype(np.float32)
            self._reference = np.round(stack.mean(axis=0)).astype(np.uint8)
        self._period_ns = round(1e9 / self.rate_hz)

    def read(self) -> list[Sample]:
        if self._cap is None:
            raise DeviceError("read before open", device=self.device)
        ok, bgr = self._cap.read()  # blocks until the next frame (one period)
        rx = time.monotonic_ns()
        if not ok:
            raise DeviceError("the camera stopped delivering frames", device=self.device)
        if self._last_rx is not None:
            self._dropped += frames_skipped(rx - self._last_rx, self._period_ns)
        self._last_rx = rx
        t = self._clock.to_host(rx)
        return [self._stamper.sample(self.name, t, t, self._process(bgr))]

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def sensor_infos(self) -> dict[str, SensorInfo]:
        h, w = self._shape
        return {self.name: SensorInfo(self.model, self.serial, w, h, self.rate_hz)}

    def references(self) -> dict[str, np.ndarray]:
        return {self.name: self._reference} if self._reference is not None else {}

    def calibration(self) -> dict[str, str]:
        return {f"{self.name}.mm_per_px": repr(self.mm_per_px)} if self.mm_per_px else {}

    def sensor_drops(self) -> dict[str, int]:
        return {self.name: self._dropped}

    @property
    def finished(self) -> bool:
        return False


def gelsight_mini(cfg: SourceConfig, *, base: Path) -> UvcCamera:
    """``kind = "gelsight_mini"``: a :class:`UvcCamera` with the GelSight Mini's mode, border
    crop, output size and reference capture (5 frames after 10 warm-up frames)."""
    t = cfg.table
    t.data.setdefault("warmup_frames", 10)
    t.data.setdefault("reference_frames", 5)
    out = (t.data.get("width", GELSIGHT_OUT[0]), t.data.get("height", GELSIGHT_OUT[1]))
    if "mm_per_px" not in t.data and isinstance(out[0], int) and out[0] > 0:
        t.data["mm_per_px"] = GELSIGHT_MM_PER_PX_320 * GELSIGHT_OUT[0] / out[0]
    return UvcCamera(
        cfg,
        base=base,
        model="GelSight Mini",
        mode=GELSIGHT_MODE,
        crop=GELSIGHT_CROP,
        out_wh=GELSIGHT_OUT,
    )
