"""Event arrays in HDF5 (``h5py``) and NumPy ``.npz`` files: columns ``x``, ``y``, ``t``, ``p``.

The columns are found at the root or in a group ``events`` or ``CD`` (``t`` may be named ``ts``,
``timestamp(s)``; ``p`` may be ``polarity`` or ``pol``), or as one structured dataset with those
fields (``CD/events``, ``events``). Time unit: an attribute (HDF5) or array (npz) ``t_unit`` =
``s``, ``ms``, ``us`` or ``ns``; without it integer times are µs and float times seconds. A
``t_offset`` (same unit, as DSEC writes) is added. Sensor size: ``width`` and ``height`` (or
``sensor_size`` = (width, height)) as attributes or arrays; otherwise it is measured.
HDF5 is read in slices; ``.npz`` members are loaded whole (zip members cannot be sliced).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.errors import DataError

from .base import CHUNK_EVENTS, Columns, EventFileInfo, columns, missing_decoder

_NAMES = {
    "x": ("x",),
    "y": ("y",),
    "t": ("t", "ts", "timestamp", "timestamps"),
    "p": ("p", "polarity", "pol"),
}
_GROUPS = ("", "events", "CD")
_UNIT_NS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1000, "µs": 1000, "ns": 1}


def _text(v: Any) -> str:
    v = np.asarray(v).reshape(-1)[0] if np.ndim(v) else v
    return v.decode() if isinstance(v, bytes) else str(v)


def _unit_ns(path: Path, unit: str | None, t_dtype: np.dtype) -> int | float:
    if unit is None:
        return 1_000_000_000.0 if t_dtype.kind == "f" else 1000
    try:
        scale = _UNIT_NS[unit.strip().lower()]
    except KeyError:
        raise DataError(
            f"t_unit {unit!r} is not one of s, ms, us, ns", path=path, stream="evetac"
        ) from None
    return float(scale) if t_dtype.kind == "f" else scale


def _to_ns(t: np.ndarray, scale: int | float, offset: float) -> np.ndarray:
    if t.dtype.kind == "f" or isinstance(scale, float):
        return np.round((t.astype(np.float64) + offset) * scale).astype(np.int64)
    return (t.astype(np.int64) + int(offset)) * int(scale)


def _find(path: Path, get: Any, has: Any) -> tuple[str, dict[str, str] | None]:
    """(group prefix, column names) or (structured dataset name, None)."""
    for g in _GROUPS:
        pre = f"{g}/" if g else ""
        found: dict[str, str] = {}
        for col, names in _NAMES.items():
            hit = next((n for n in names if has(pre + n)), None)
            if hit is None:
                break
            found[col] = pre + hit
        if len(found) == 4:
            return pre, found
    for name in ("CD/events", "events", "CD"):
        if has(name):
            fields = getattr(getattr(get(name), "dtype", None), "names", None) or ()
            if {"x", "y", "t", "p"} <= set(fields):
                return name, None
    raise DataError(
        "no event columns x, y, t, p (at the root or in a group events or CD)",
        path=path,
        stream="evetac",
        hint="store the events as arrays named x, y, t, p",
    )


class Hdf5File:
    """Events stored as HDF5 datasets."""

    def __init__(self, path: Path, *, chunk_events: int = CHUNK_EVENTS) -> None:
        self.path = path
        self.chunk_events = chunk_events
        with self._open() as f:
            found = _find(path, lambda n: f[n], lambda n: n in f)
            self.where: str = found[0]
            self.cols: dict[str, str] | None = found[1]
            t = f[self.cols["t"]] if self.cols else f[self.where]
            group = f[self.where.rstrip("/")] if self.cols and self.where else f
            attrs: dict[str, Any] = {**f.attrs, **group.attrs, **t.attrs}
            t_dtype = t.dtype if self.cols else t.dtype["t"]
            unit = attrs.get("t_unit", attrs.get("time_unit"))
            self.scale = _unit_ns(path, None if unit is None else _text(unit), t_dtype)
            off = f"{self.where}t_offset" if self.cols else "t_offset"
            self.offset = float(np.asarray(f[off][()]).reshape(-1)[0]) if off in f else 0.0
            self.n = len(t)
            size = _size(attrs, {k: f[k][()] for k in ("width", "height", "sensor_size") if k in f})
        self.info = EventFileInfo(format="HDF5", sensor_size=size)

    def _open(self) -> Any:
        try:
            import h5py
        except ImportError:
            raise missing_decoder(self.path, "HDF5", "h5py") from None
        try:
            return h5py.File(self.path, "r")
        except OSError as err:
            raise DataError(f"cannot read HDF5 file: {err}", path=self.path) from err

    def chunks(self) -> Iterator[Columns]:
        with self._open() as f:
            for s in range(0, self.n, self.chunk_events):
                e = min(self.n, s + self.chunk_events)
                try:
                    if self.cols:
                        x, y, t, p = (f[self.cols[c]][s:e] for c in "xytp")
                    else:
                        rows = f[self.where][s:e]
                        x, y, t, p = rows["x"], rows["y"], rows["t"], rows["p"]
                except (OSError, ValueError) as err:
                    raise DataError(
                        f"cannot read events {s}..{e}: {err}",
                        path=self.path,
                        stream="evetac",
                        hint="compressed with a plugin filter (e.g. Prophesee ECF)?",
                    ) from err
                _check_lengths(self.path, x, y, t, p)
                yield columns(_to_ns(t, self.scale, self.offset), x, y, p)


class NpzFile:
    """Events stored as ``.npz`` arrays (``np.savez``)."""

    def __init__(self, path: Path, *, chunk_events: int = CHUNK_EVENTS) -> None:
        self.path = path
        self.chunk_events = chunk_events
        try:
            self._npz = np.load(path, allow_pickle=False)
        except Exception as err:  # OSError, ValueError, zipfile.BadZipFile
            raise DataError(f"cannot read npz file: {err}", path=path) from err
        keys = set(self._npz.files)
        found = _find(path, lambda n: self._load(n), lambda n: n in keys)
        self.where: str = found[0]
        self.cols: dict[str, str] | None = found[1]
        extra = {k: self._load(k) for k in ("width", "height", "sensor_size") if k in keys}
        self.info = EventFileInfo(format="NPZ", sensor_size=_size({}, extra))

    def _load(self, name: str) -> np.ndarray:
        try:
            return np.asarray(self._npz[name])
        except Exception as err:  # BadZipFile, zlib.error, ValueError on truncated members
            raise DataError(
                f"cannot read array {name!r}: {err}", path=self.path, stream="evetac"
            ) from err

    def chunks(self) -> Iterator[Columns]:
        if self.cols:
            x, y, t, p = (self._load(self.cols[c]) for c in "xytp")
        else:
            rows = self._load(self.where)
            x, y, t, p = rows["x"], rows["y"], rows["t"], rows["p"]
        _check_lengths(self.path, x, y, t, p)
        unit = _text(self._load("t_unit")) if "t_unit" in self._npz.files else None
        scale = _unit_ns(self.path, unit, t.dtype)
        offset = (
            float(self._load("t_offset").reshape(-1)[0]) if "t_offset" in self._npz.files else 0.0
        )
        for s in range(0, len(t), self.chunk_events):
            e = s + self.chunk_events
            yield columns(_to_ns(t[s:e], scale, offset), x[s:e], y[s:e], p[s:e])


def _check_lengths(path: Path, *cols: np.ndarray) -> None:
    shapes = [c.shape for c in cols]
    if any(len(s) != 1 for s in shapes) or len({s[0] for s in shapes}) != 1:
        raise DataError(
            f"event columns x, y, t, p must be 1-D and equally long, got shapes {shapes}",
            path=path,
            stream="evetac",
        )


def _size(attrs: Mapping[str, Any], arrays: Mapping[str, Any]) -> tuple[int, int] | None:
    src = {**attrs, **arrays}
    try:
        if "width" in src and "height" in src:
            w = int(np.asarray(src["width"]).reshape(-1)[0])
            h = int(np.asarray(src["height"]).reshape(-1)[0])
            return (w, h) if w > 0 and h > 0 else None
        if "sensor_size" in src:
            v = np.asarray(src["sensor_size"]).reshape(-1)
            return (int(v[0]), int(v[1])) if len(v) >= 2 and v[0] > 0 and v[1] > 0 else None
    except (TypeError, ValueError):
        return None
    return None
