"""Live Rerun view of a recording (``mitas record --view spawn|serve|FILE.rrd``), off the data
path: the writer thread offers each sample to a small bounded queue (a full queue skips the
sample for the view only; the episode file is unaffected), and one thread logs them, images at
most ``max_image_hz`` per stream. rerun-sdk 0.41: times are set with ``np.datetime64`` ns.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import numpy as np

from ..errors import UsageError
from .base import Sample


class LiveView:
    """``mode``: ``spawn`` (start a viewer), ``serve`` (gRPC server a viewer connects to) or a
    path ending in ``.rrd`` (save to a file)."""

    def __init__(self, mode: str, *, name: str, max_image_hz: float = 10.0) -> None:
        if mode not in ("spawn", "serve") and not mode.endswith(".rrd"):
            raise UsageError(f"--view {mode!r}: use 'spawn', 'serve' or a FILE.rrd")
        self.mode = mode
        self.name = name
        self.min_gap_ns = round(1e9 / max_image_hz)
        self.skipped = 0
        self._q: queue.Queue[Sample | None] = queue.Queue(maxsize=256)
        self._last: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="mitas-view", daemon=True)

    def __enter__(self) -> LiveView:
        import rerun as rr

        self.rec = rr.RecordingStream(f"mitas record {self.name}")
        if self.mode == "spawn":
            self.rec.spawn()
        elif self.mode == "serve":
            self.url = self.rec.serve_grpc()
        else:
            self.rec.save(self.mode)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)
        if self.mode.endswith(".rrd"):
            self.rec.flush()

    def offer(self, s: Sample) -> None:
        """Called by the writer thread; never blocks."""
        if s.stream in ("wrist", "gelsight", "evetac_frames"):
            last = self._last.get(s.stream)
            if last is not None and s.log_ns - last < self.min_gap_ns:
                return
            self._last[s.stream] = s.log_ns
        elif s.stream == "evetac":
            return  # raw events are summarised by the integrated frames
        try:
            self._q.put_nowait(s)
        except queue.Full:
            self.skipped += 1

    def _run(self) -> None:
        import rerun as rr

        rec = self.rec
        while True:
            s = self._q.get()
            if s is None:
                return
            rec.set_time("time", timestamp=np.datetime64(s.publish_ns, "ns"))
            p: Any = s.payload
            if s.stream in ("wrist", "gelsight", "evetac_frames"):
                rec.log(s.stream, rr.Image(p))
            elif s.stream == "ee_pose":
                rec.log("ee_pose/position", rr.Scalars(np.asarray(p.position, float)))
            elif s.stream == "action":
                rec.log("action", rr.Scalars(np.asarray(p, float)))
