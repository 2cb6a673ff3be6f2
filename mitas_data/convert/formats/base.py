"""What every event-file reader yields: bounded slices of events as ``(t_ns, x, y, p)`` columns.

``t_ns`` is int64 nanoseconds on the file's own clock (µs files are scaled by 1000, so event
times stay on whole microseconds), ``x``/``y`` uint16 pixels, ``p`` uint8 (1 = ON, 0 = OFF).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from mitas_data.errors import DataError, UsageError

#: Events per slice a reader yields (about 16 MB of columns).
CHUNK_EVENTS = 1 << 20

Columns = tuple[NDArray[np.int64], NDArray[np.uint16], NDArray[np.uint16], NDArray[np.uint8]]


@dataclass(frozen=True, slots=True)
class EventFileInfo:
    """What a reader knows before decoding: format name, sensor (width, height) if the file
    says, and the camera's model and serial (empty when unknown)."""

    format: str
    sensor_size: tuple[int, int] | None = None
    model: str = ""
    serial: str = ""
    extra: dict[str, str] = field(default_factory=dict)


class EventSource(Protocol):
    """An opened event file: ``info`` up front, ``chunks()`` decodes it slice by slice."""

    path: Path
    info: EventFileInfo

    def chunks(self) -> Iterator[Columns]: ...


def missing_decoder(path: Path, what: str, package: str) -> UsageError:
    """The error for an optional decoder that is not installed."""
    return UsageError(
        f"reading {what} needs the `{package}` package, which is not installed",
        path=path,
        hint="pip install 'mitas[events]'",
    )


def columns(
    t_ns: NDArray[np.integer],
    x: NDArray[np.integer],
    y: NDArray[np.integer],
    p: NDArray[np.generic],
) -> Columns:
    """Cast decoded arrays to the column types (``p`` != 0 is ON)."""
    return (
        np.ascontiguousarray(t_ns, np.int64),
        np.ascontiguousarray(x, np.uint16),
        np.ascontiguousarray(y, np.uint16),
        (np.asarray(p) != 0).astype(np.uint8),
    )


def read_header(path: Path, *, limit: int = 1 << 16) -> tuple[list[str], int]:
    """Prophesee-style ``%`` header lines (without the ``%``) and the byte offset after them."""
    lines: list[str] = []
    offset = 0
    with open(path, "rb") as f:
        while offset < limit:
            line = f.readline()
            if not line.startswith(b"%"):
                break
            offset += len(line)
            text = line[1:].decode("latin-1").strip()
            lines.append(text)
            if text == "end":
                break
    return lines, offset


def size_from_header(lines: list[str]) -> tuple[int, int] | None:
    """Sensor (width, height) from ``geometry WxH``, ``format EVT3;height=H;width=W`` or
    ``Width``/``Height`` header lines; None when absent."""
    keys: dict[str, str] = {}
    for line in lines:
        name, _, value = line.partition(" ")
        keys[name.lower()] = value.strip()
        if name.lower() == "format":
            for part in value.split(";")[1:]:
                k, _, v = part.partition("=")
                keys[k.strip().lower()] = v.strip()
    try:
        if "geometry" in keys:
            w, h = keys["geometry"].lower().split("x")
            return int(w), int(h)
        if "width" in keys and "height" in keys:
            return int(keys["width"]), int(keys["height"])
    except ValueError:
        return None
    return None


class OrderCheck:
    """Raises :class:`DataError` naming file and time when event times go backwards, within a
    slice or across slices."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.last: int | None = None
        self.count = 0

    def __call__(self, t: NDArray[np.int64]) -> None:
        if len(t) == 0:
            return
        bad = np.flatnonzero(t[1:] < t[:-1])
        if self.last is not None and t[0] < self.last:
            i, before, at = 0, self.last, int(t[0])
        elif bad.size:
            i = int(bad[0]) + 1
            before, at = int(t[i - 1]), int(t[i])
        else:
            self.last = int(t[-1])
            self.count += len(t)
            return
        raise DataError(
            f"event times go backwards: event {self.count + i} at {at} ns comes after {before} ns",
            path=self.path,
            stream="evetac",
            time_ns=at,
            hint="event files must be sorted by time",
        )
