"""Event packets and integrated event frames of a live event stream (:class:`EventPacketizer`):
state between pushes, no threads, no devices, no clocks. The kernels it uses live in
:mod:`mitas_data.functional`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mitas_data.episode.spec import EVENT_DTYPE, EVENT_FRAME_NEUTRAL, EVENT_FRAME_STEP
from mitas_data.errors import DataError
from mitas_data.functional.events import integrate_frames

NS_PER_MS = 1_000_000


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
