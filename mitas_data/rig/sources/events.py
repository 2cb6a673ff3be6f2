"""Event-camera sources: an event file replayed at its own pace (``kind = "event_file"``, the
dry-run Evetac) and a live DVS through dv-processing (``kind = "dvs"``, the Evetac's iniVation
DVXplorer Mini; ``pip install 'mitas[dv]'``).

Both deliver raw events in fixed packets (default 1 ms; empty packets too) on the ``evetac``
stream and, unless ``frames_hz = 0``, integrated event frames (default 200 Hz: 127 grey, ±15 per
event) computed live on ``evetac_frames``, on the sensor grid divided by ``downsample``.
"""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.rig.packets import NS_PER_MS, EventPacketizer

from ...episode import SensorInfo
from ...episode.spec import EVENT_DTYPE
from ..base import DeviceError, HostClock, Sample, require
from ..config import SourceConfig, Table
from .common import Stamper, sleep_until

#: Event-file replay wakes this often, s (packets are cut on the packet grid regardless).
REPLAY_TICK_S = 0.002


def load_event_npz(path: Path, *, device: str) -> tuple[np.ndarray, int | None, int | None]:
    """Events of an NPZ file with arrays ``x``, ``y``, ``t`` (µs, int), ``p`` (0/1), and
    optionally ``width``, ``height``: (EVENT_DTYPE with ``t`` in ns from the first event, w, h).
    """
    try:
        with np.load(path, allow_pickle=False) as z:
            cols = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise DeviceError(f"cannot read the event file: {err}", device=device) from err
    missing = [k for k in ("x", "y", "t", "p") if k not in cols]
    if missing:
        raise DeviceError(f"event file lacks array(s) {', '.join(missing)}", device=device)
    t = cols["t"].astype(np.int64)
    if len(t) and np.any(np.diff(t) < 0):
        raise DeviceError("event times (t, µs) are not sorted", device=device)
    ev = np.empty(len(t), EVENT_DTYPE)
    ev["t"] = (t - (t[0] if len(t) else 0)) * 1000
    ev["x"], ev["y"] = cols["x"], cols["y"]
    ev["p"] = (cols["p"] > 0).astype(np.uint8)
    w = int(cols["width"]) if "width" in cols else None
    h = int(cols["height"]) if "height" in cols else None
    return ev, w, h


class _EventSource:
    """Shared options and packetizing of both event sources."""

    device: str

    def _options(self, t: Table, cfg: SourceConfig, default_model: str) -> None:
        self.name = cfg.name
        self.model = t.get("model", str, default_model)
        self.serial = t.get("serial", str, "")
        self.packet_ns = round(t.positive("packet_ms", float, 1.0) * NS_PER_MS)
        self.frames_hz = t.get("frames_hz", float, 200.0)
        if self.frames_hz < 0:
            raise t.error("frames_hz", "must be >= 0 (0 = no integrated frames)")
        self.downsample = t.positive("downsample", int, 1)
        self.width = t.opt("width", int)
        self.height = t.opt("height", int)
        self.streams: tuple[str, ...] = (
            ("evetac", "evetac_frames") if self.frames_hz else ("evetac",)
        )
        self._stamper = Stamper()
        self._dropped: dict[str, int] = {s: 0 for s in self.streams}
        self._packetizer: EventPacketizer | None = None

    def _start_packets(self, start_ns: int) -> None:
        if not (self.width and self.height):
            raise DeviceError("sensor size unknown: give width and height", device=self.device)
        self._packetizer = EventPacketizer(
            start_ns=start_ns,
            width=self.width,
            height=self.height,
            packet_ns=self.packet_ns,
            frame_ns=round(1e9 / self.frames_hz) if self.frames_hz else None,
            downsample=self.downsample,
        )

    def _emit(self, events: np.ndarray, up_to: int, log_ns: int) -> list[Sample]:
        pk = self._packetizer
        if pk is None:
            return []
        packets, frames = pk.push(events, up_to)
        out = [self._stamper.sample("evetac", log_ns, t, ev) for t, ev in packets]
        out += [self._stamper.sample("evetac_frames", log_ns, t, img) for t, img in frames]
        return out

    def sensor_infos(self) -> dict[str, SensorInfo]:
        w, h = self.width or 0, self.height or 0
        out = {"evetac": SensorInfo(self.model, self.serial, w, h, 1e9 / self.packet_ns)}
        if self.frames_hz:
            d = self.downsample
            out["evetac_frames"] = SensorInfo(
                self.model, self.serial, w // d, h // d, self.frames_hz
            )
        return out

    def references(self) -> dict[str, np.ndarray]:
        return {}

    def sensor_drops(self) -> dict[str, int]:
        return dict(self._dropped)


class EventFileSource(_EventSource):
    """``kind = "event_file"``: NPZ events (see :func:`load_event_npz`) replayed in real time from
    the episode start (event time 0 = the first event), looping unless ``loop = false``."""

    def __init__(self, cfg: SourceConfig, *, base: Path) -> None:
        t = cfg.table
        self.path = t.path_of("path", base=base)
        self.loop = t.get("loop", bool, True)
        self._options(t, cfg, "event file")
        self.calib = {k: str(v) for k, v in t.sub("calibration").data.items()}
        t.check_unknown()
        self.serial = self.serial or str(self.path)
        self.device = f"evetac ({self.model}, {self.path})"
        self.events, fw, fh = load_event_npz(self.path, device=self.device)
        self.width = self.width or fw
        self.height = self.height or fh
        if (
            len(self.events)
            and self.width
            and self.height
            and (
                int(self.events["x"].max()) >= self.width
                or int(self.events["y"].max()) >= self.height
            )
        ):
            raise DeviceError(
                f"events lie outside the declared {self.width}x{self.height} sensor",
                device=self.device,
            )
        last = int(self.events["t"][-1]) if len(self.events) else 0
        self.span_ns = (last // self.packet_ns + 1) * self.packet_ns  # one loop, whole packets
        self._done = False

    def open(self, clock: HostClock) -> None:
        self._clock = clock
        self._t0_mono = -1  # the replay starts at the first read (when the recorder starts)
        self._cursor = 0  # relative ns replayed so far

    def _start(self) -> None:
        self._t0_mono = time.monotonic_ns()
        self._t0_mono -= self._t0_mono % 1000
        self._t0 = self._clock.to_host(self._t0_mono)  # whole µs (the clock offset is)
        self._start_packets(self._t0)

    def _slice(self, a: int, b: int) -> np.ndarray:
        """Events of relative times [a, b), looped, as host-time EVENT_DTYPE."""
        parts = []
        ts = self.events["t"]
        for k in range(a // self.span_ns, (b - 1) // self.span_ns + 1):
            if k > 0 and not self.loop:
                self._done = True
                break
            off = k * self.span_ns
            i, j = np.searchsorted(ts, [a - off, b - off])
            if j > i:
                part = self.events[i:j].copy()
                part["t"] += off + self._t0
                parts.append(part)
        return np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE)

    def read(self) -> list[Sample]:
        if self._done:
            time.sleep(0.01)
            return []
        if self._t0_mono < 0:
            self._start()
        sleep_until(time.monotonic_ns() + round(REPLAY_TICK_S * 1e9))
        now = time.monotonic_ns()
        rel = now - self._t0_mono
        rel -= rel % self.packet_ns
        if not self.loop:
            rel = min(rel, self.span_ns)
        if rel <= self._cursor:
            return []
        events = self._slice(self._cursor, rel)
        self._cursor = rel
        if not self.loop and rel >= self.span_ns:
            self._done = True
        return self._emit(events, self._t0 + rel, self._clock.to_host(now))

    def close(self) -> None:
        pass

    def calibration(self) -> dict[str, str]:
        return {f"evetac.{k}": v for k, v in self.calib.items()}

    @property
    def finished(self) -> bool:
        return self._done


class DvsCamera(_EventSource):
    """``kind = "dvs"``: an iniVation camera (DVXplorer Mini in the Evetac) via dv-processing.
    ``serial`` picks the camera (empty: the first found); ``ba_filter_ms`` > 0 applies
    dv-processing's background-activity noise filter with that support time. Device times are
    mapped to the host clock by one offset fixed at the first batch of each episode."""

    def __init__(self, cfg: SourceConfig, *, base: Path) -> None:
        t = cfg.table
        self._options(t, cfg, "iniVation DVXplorer Mini (Evetac)")
        self.ba_filter_ms = t.get("ba_filter_ms", float, 0.0)
        self.calib = {k: str(v) for k, v in t.sub("calibration").data.items()}
        t.check_unknown()
        self.device = f"evetac ({self.model}, {self.serial or 'first camera found'})"
        self._capture: Any = None
        self._filter: Any = None
        self._offset: int | None = None

    def open(self, clock: HostClock) -> None:
        dv = require("dv_processing", device=self.device, extra="dv")
        self._clock = clock
        try:
            if hasattr(dv.io, "CameraCapture"):  # dv-processing 1.x
                self._capture = dv.io.CameraCapture(cameraName=self.serial)
            elif self.serial:  # 2.x
                self._capture = dv.io.camera.open(self.serial)
            else:
                self._capture = dv.io.camera.open()
        except Exception as err:  # RuntimeError / IndexError from the C++ side
            raise DeviceError(
                f"the event camera does not open: {err}",
                device=self.device,
                hint="check the USB connection and the serial in the rig config",
            ) from err
        if not self._capture.isEventStreamAvailable():
            raise DeviceError("the camera gives no event stream", device=self.device)
        res = self._capture.getEventResolution()
        w, h = (int(res[0]), int(res[1])) if res is not None else (None, None)
        self.width, self.height = self.width or w, self.height or h
        if self.ba_filter_ms > 0:
            self._filter = dv.noise.BackgroundActivityNoiseFilter(
                (self.width, self.height),
                backgroundActivityDuration=timedelta(milliseconds=self.ba_filter_ms),
            )
        self._offset = None

    def read(self) -> list[Sample]:
        cap = self._capture
        if cap is None:
            raise DeviceError("read before open", device=self.device)
        if not cap.isRunning():
            raise DeviceError("the event camera stopped (unplugged?)", device=self.device)
        batch = cap.getNextEventBatch()
        rx = time.monotonic_ns()
        if batch is None or batch.size() == 0:
            time.sleep(0.0005)
            return []
        if self._filter is not None:
            self._filter.accept(batch)
            batch = self._filter.generateEvents()
        raw = batch.numpy()
        t_us = raw["timestamp"].astype(np.int64)
        host = self._clock.to_host(rx)
        if self._offset is None:  # map device µs to host ns, once per episode
            self._offset = host - int(t_us[-1]) * 1000 if len(t_us) else host
            self._offset -= self._offset % 1000
            self._start_packets(int(t_us[0]) * 1000 + self._offset if len(t_us) else host)
        ev = np.empty(len(t_us), EVENT_DTYPE)
        ev["t"] = t_us * 1000 + self._offset
        ev["x"], ev["y"] = raw["x"], raw["y"]
        ev["p"] = raw["polarity"].astype(np.uint8)
        up_to = int(ev["t"][-1]) + 1 if len(ev) else host
        return self._emit(ev, up_to - up_to % self.packet_ns, host)

    def close(self) -> None:
        self._capture = None  # dv-processing releases the camera when the object goes

    def calibration(self) -> dict[str, str]:
        return {f"evetac.{k}": v for k, v in self.calib.items()}

    @property
    def finished(self) -> bool:
        return False
