"""Pure array kernels of the live rig: GelSight crop/resize, bounded deltas, event packets and
integrated event frames. No threads, no devices, no clocks: arrays and int ns in, arrays out."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..episode.spec import EVENT_DTYPE, EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from ..errors import DataError
from ..sim.evetac import integrate_frames

#: The paper's per-step limits on commanded deltas: translation per axis, m; yaw, rad.
MAX_STEP_M = 0.075
MAX_STEP_RAD = 0.15
NS_PER_MS = 1_000_000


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


def clip_delta(
    delta: np.ndarray, *, max_m: float = MAX_STEP_M, max_rad: float = MAX_STEP_RAD
) -> tuple[np.ndarray, bool]:
    """Clip (dx, dy, dz) per axis to ±``max_m`` and dyaw to ±``max_rad``; non-finite values
    become 0. Returns (clipped (4,) float64, whether anything changed)."""
    d = np.asarray(delta, np.float64).reshape(-1)
    if d.shape != (4,):
        raise DataError(f"an action has 4 numbers (dx, dy, dz, dyaw), got {d.shape[0]}")
    out = np.where(np.isfinite(d), d, 0.0)
    lim = np.array([max_m, max_m, max_m, max_rad])
    out = np.clip(out, -lim, lim)
    return out, bool(np.any(out != d))


def frames_skipped(gap_ns: int, period_ns: int) -> int:
    """Frames a camera skipped between two received frames ``gap_ns`` apart (nominal period
    ``period_ns``): 0 for gaps under 1.5 periods, else round(gap / period) - 1."""
    if period_ns <= 0 or gap_ns < 1.5 * period_ns:
        return 0
    return round(gap_ns / period_ns) - 1


@dataclass
class EventPacketizer:
    """Cuts a time-sorted event stream (host-clock ns) into fixed packets and integrated frames.

    ``push(events, up_to_ns)`` takes the events up to ``up_to_ns`` (exclusive; every event before
    it must have been pushed) and returns the packets ``[T, T + packet_ns)`` and the frames
    ``[E - frame_ns, E)`` (stamped at their end ``E``) that are complete by ``up_to_ns``. Empty
    packets are returned too, so the packet rate is the sensor's. Frames use the Evetac
    integration kernel of the simulated rig (127 grey, ±15 per event, wrapping), on the sensor
    grid divided by ``downsample``.
    """

    start_ns: int
    width: int
    height: int
    packet_ns: int = NS_PER_MS
    frame_ns: int | None = 5 * NS_PER_MS
    downsample: int = 1
    _pending: list[np.ndarray] = field(default_factory=list)
    _next_packet: int = 0
    _next_frame: int = 0

    def __post_init__(self) -> None:
        self._next_packet = self.start_ns
        self._next_frame = self.start_ns + (self.frame_ns or 0)
        self._frame_events: list[np.ndarray] = []

    @property
    def frame_hw(self) -> tuple[int, int]:
        return (self.height // self.downsample, self.width // self.downsample)

    def push(
        self, events: np.ndarray, up_to_ns: int
    ) -> tuple[list[tuple[int, np.ndarray]], list[tuple[int, np.ndarray]]]:
        if len(events):
            if events.dtype != EVENT_DTYPE:
                raise DataError("events must be EVENT_DTYPE", stream="evetac")
            self._pending.append(events)
        n = (up_to_ns - self._next_packet) // self.packet_ns
        if n <= 0:
            return [], []
        ev = np.concatenate(self._pending) if self._pending else np.zeros(0, EVENT_DTYPE)
        stamps = self._next_packet + self.packet_ns * np.arange(n + 1, dtype=np.int64)
        ev = ev[ev["t"] >= stamps[0]]  # late events (before an emitted packet) are dropped
        cut = np.searchsorted(ev["t"], stamps)
        packets = [(int(stamps[i]), ev[cut[i] : cut[i + 1]]) for i in range(n)]
        self._next_packet = int(stamps[-1])
        rest = ev[cut[-1] :]
        self._pending = [rest] if len(rest) else []
        frames: list[tuple[int, np.ndarray]] = []
        if self.frame_ns:
            done = ev[: cut[-1]]
            if len(done):
                self._frame_events.append(done)
            frames = self._frames(self._next_packet)
        return packets, frames

    def _frames(self, up_to_ns: int) -> list[tuple[int, np.ndarray]]:
        if self.frame_ns is None or self._next_frame > up_to_ns:
            return []
        ends = np.arange(self._next_frame, up_to_ns + 1, self.frame_ns, dtype=np.int64)
        edges = np.r_[ends[0] - self.frame_ns, ends]
        ev = np.concatenate(self._frame_events) if self._frame_events else np.zeros(0, EVENT_DTYPE)
        if self.downsample > 1 and len(ev):
            ev = ev.copy()
            ev["x"] //= self.downsample
            ev["y"] //= self.downsample
        h, w = self.frame_hw
        imgs = integrate_frames(ev, edges, w, h, step=EVENT_FRAME_STEP, neutral=EVENT_FRAME_NEUTRAL)
        self._next_frame = int(ends[-1]) + self.frame_ns
        keep = [e[e["t"] >= ends[-1]] for e in self._frame_events]
        self._frame_events = [e for e in keep if len(e)]
        return [(int(e), imgs[i]) for i, e in enumerate(ends)]
