"""iniVation AEDAT 4 files, decoded by ``aedat``: the first event stream of the file.

AEDAT 4 times are µs since the Unix epoch (absolute); the sensor size is the stream's own.
Packets are gathered into slices of about :data:`CHUNK_EVENTS` events.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.errors import DataError

from .base import CHUNK_EVENTS, Columns, EventFileInfo, columns, missing_decoder


def _decoder(path: Path) -> Any:
    try:
        import aedat
    except ImportError:
        raise missing_decoder(path, "AEDAT4", "aedat") from None
    try:
        return aedat.Decoder(str(path))
    except Exception as err:  # aedat raises RuntimeError / OSError for bad files
        raise DataError(f"cannot read AEDAT4 file: {err}", path=path, stream="evetac") from err


class Aedat4File:
    """An AEDAT 4 file's first event stream."""

    def __init__(self, path: Path, *, chunk_events: int = CHUNK_EVENTS) -> None:
        self.path = path
        self.chunk_events = chunk_events
        streams = _decoder(path).id_to_stream()
        events = [(i, s) for i, s in sorted(streams.items()) if s.get("type") == "events"]
        if not events:
            raise DataError(
                "the AEDAT4 file holds no event stream (streams: "
                + ", ".join(str(s.get("type")) for s in streams.values())
                + ")",
                path=path,
                stream="evetac",
            )
        self.stream_id, desc = events[0]
        size = (int(desc.get("width", 0)), int(desc.get("height", 0)))
        self.info = EventFileInfo(
            format="AEDAT4", sensor_size=size if min(size) > 0 else None, model="iniVation"
        )

    def chunks(self) -> Iterator[Columns]:
        parts: list[np.ndarray] = []
        held = 0
        last_t: int | None = None
        decoder = _decoder(self.path)
        try:
            for packet in decoder:
                if packet.get("stream_id") != self.stream_id or "events" not in packet:
                    continue
                ev = packet["events"]
                if len(ev):
                    last_t = int(ev["t"][-1]) * 1000
                parts.append(ev)
                held += len(ev)
                if held >= self.chunk_events:
                    yield self._columns(parts)
                    parts, held = [], 0
        except DataError:
            raise
        except Exception as err:
            raise DataError(
                f"corrupt AEDAT4 file: {err}", path=self.path, stream="evetac", time_ns=last_t
            ) from err
        if parts:
            yield self._columns(parts)

    @staticmethod
    def _columns(parts: list[np.ndarray]) -> Columns:
        ev = np.concatenate(parts) if len(parts) > 1 else parts[0]
        return columns(ev["t"].astype(np.int64) * 1000, ev["x"], ev["y"], ev["on"])
