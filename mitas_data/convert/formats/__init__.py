"""Readers of event-camera files (one module per format) and of image sources.

:func:`open_event_file` picks the reader by suffix; every reader yields bounded slices of
``(t_ns, x, y, p)`` columns (see :mod:`.base`). Decoders are optional extras
(``pip install 'mitas[events]'``): ``aedat`` (AEDAT4), ``expelliarmus`` (Prophesee EVT2, EVT3,
DAT), ``h5py`` (HDF5); ``.npz`` needs only numpy.
"""

from __future__ import annotations

from pathlib import Path

from mitas_data.errors import DataError

from .aedat4 import Aedat4File
from .arrays import Hdf5File, NpzFile
from .base import CHUNK_EVENTS, Columns, EventFileInfo, EventSource
from .images import ImageSource, open_images
from .prophesee import PropheseeFile

#: Suffix → reader.
READERS: dict[str, type[Aedat4File] | type[PropheseeFile] | type[Hdf5File] | type[NpzFile]] = {
    ".aedat4": Aedat4File,
    ".raw": PropheseeFile,
    ".dat": PropheseeFile,
    ".h5": Hdf5File,
    ".hdf5": Hdf5File,
    ".npz": NpzFile,
}


def open_event_file(path: Path, *, chunk_events: int = CHUNK_EVENTS) -> EventSource:
    """Open an event file by its suffix; raises :class:`DataError` for unknown suffixes or
    unreadable headers, ``UsageError`` when its decoder is not installed."""
    path = Path(path)
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise DataError(
            f"unknown event file type {path.suffix!r} (known: {', '.join(READERS)})", path=path
        )
    if not path.is_file():
        raise DataError("no such file", path=path)
    return reader(path, chunk_events=chunk_events)


__all__ = [
    "CHUNK_EVENTS",
    "READERS",
    "Columns",
    "EventFileInfo",
    "EventSource",
    "ImageSource",
    "open_event_file",
    "open_images",
]
