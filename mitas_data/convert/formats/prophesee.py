"""Prophesee event files: EVT 2.0 / EVT 3.0 ``.raw`` and ``.dat``.

Times are the camera's µs since it started streaming (relative). The encoding of a ``.raw``
file comes from its header (``% evt 3.0`` or ``% format EVT3;...``), the sensor size from
``% geometry WxH`` or the ``format`` line when present.

EVT 2.0 and DAT are decoded by ``expelliarmus``. EVT 3.0 is decoded by mitas' own numpy
decoder (:mod:`mitas_data.convert.evt3`), with expelliarmus only as a fallback: expelliarmus
1.1 adds 4096 µs whenever a TIME_LOW is below the previous one even right after a new
TIME_HIGH, so it misreads EVT 3.0 as sensors write it (a TIME_HIGH per 4096 µs step); its own
writer sends a single TIME_HIGH, which the reference decoder in turn reads as time going
backwards (and the conversion refuses).
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.errors import DataError

from .base import (
    CHUNK_EVENTS,
    Columns,
    EventFileInfo,
    columns,
    missing_decoder,
    read_header,
    size_from_header,
)

#: Bytes per word of each encoding (a file whose data is not a whole number is truncated).
_WORD = {"EVT2": 4, "EVT3": 2, "DAT": 8}


def raw_encoding(path: Path, lines: list[str]) -> str:
    """``EVT2`` or ``EVT3`` from a ``.raw`` header."""
    for line in lines:
        name, _, value = line.partition(" ")
        value = value.strip().upper().replace(" ", "")
        if name.lower() == "evt":
            value = "EVT" + value.replace(".0", "")
        elif name.lower() == "format":
            value = value.split(";")[0]
        else:
            continue
        if value in ("EVT2", "EVT3"):
            return value
        raise DataError(
            f"Prophesee encoding {value} is not supported (EVT2 and EVT3 are)", path=path
        )
    raise DataError(
        "the .raw header names no encoding (`% evt 3.0` or `% format EVT3`)",
        path=path,
        hint="is this a Prophesee .raw file?",
    )


class PropheseeFile:
    """A Prophesee ``.raw`` (EVT 2.0 / 3.0) or ``.dat`` file."""

    def __init__(self, path: Path, *, chunk_events: int = CHUNK_EVENTS) -> None:
        self.path = path
        self.chunk_events = chunk_events
        lines, self.data_offset = read_header(path)
        self.encoding = "DAT" if path.suffix.lower() == ".dat" else raw_encoding(path, lines)
        if self.encoding == "DAT":
            self.data_offset += 2  # event type and event size bytes
        keys = {ln.partition(" ")[0].lower(): ln.partition(" ")[2].strip() for ln in lines}
        model = keys.get("plugin_name") or keys.get("integrator_name") or "Prophesee"
        self.info = EventFileInfo(
            format=self.encoding,
            sensor_size=size_from_header(lines),
            model=model,
            serial=keys.get("serial_number", ""),
        )
        data = path.stat().st_size - self.data_offset
        word = _WORD[self.encoding]
        if data < 0 or data % word:
            raise DataError(
                f"truncated {self.encoding} file: {data % word if data >= 0 else data} bytes "
                f"after the last whole {word}-byte word",
                path=path,
                stream="evetac",
            )

    def chunks(self) -> Iterator[Columns]:
        if self.encoding == "EVT3":
            try:
                from mitas_data.convert import evt3
            except ImportError:  # pragma: no cover - the module ships with mitas
                pass
            else:
                yield from self._own_evt3(evt3)
                return
        try:
            from expelliarmus import Wizard
        except ImportError:
            raise missing_decoder(self.path, self.encoding, "expelliarmus") from None
        wizard: Any = Wizard(encoding=self.encoding, fpath=self.path, chunk_size=self.chunk_events)
        last_t: int | None = None
        for arr in wizard.read_chunk():
            if len(arr):
                last_t = int(arr["t"][-1]) * 1000
                yield columns(arr["t"] * 1000, arr["x"], arr["y"], arr["p"])
        if not wizard.cargo.events_info.finished:
            raise DataError(
                f"cannot decode {self.encoding} data after byte "
                f"{int(wizard.cargo.events_info.start_byte)} (corrupt file?)",
                path=self.path,
                stream="evetac",
                time_ns=last_t,
            )

    def _own_evt3(self, evt3: Any) -> Iterator[Columns]:
        state = evt3.Evt3State()
        words_per_chunk = 2 * self.chunk_events
        offset = self.data_offset
        end = self.path.stat().st_size
        while offset < end:
            n = min(words_per_chunk, (end - offset) // 2)
            words = np.fromfile(self.path, "<u2", count=n, offset=offset)
            offset += 2 * n
            t_us, x, y, p = evt3.decode_evt3(words.astype(np.uint16), state=state)
            yield columns(t_us * 1000, x, y, p)
