"""Normalisation statistics of a dataset: actions per dimension, images per channel.

Computed on a training split, stored as JSON (in the window cache, and ``stats.json`` in every
training run) and copied into every checkpoint. Loading is strict: missing or unknown keys,
wrong shapes or non-finite values raise :class:`~mitas_data.errors.StatsMismatchError`, never a
silent no-op.

Layout::

    {"format": "mitas.stats/1",
     "action": {"min": [4], "max": [4], "mean": [4], "std": [4]},
     "images": {"wrist": {"min": [3], "max": [3], "mean": [3], "std": [3]},
                "gelsight": {...[3]}, "evetac": {...[1]}},
     "meta": {"episodes": N, "windows": N, "fingerprint": "...", "config": {...}}}

Image statistics are in model-input units: ``[0, 1]`` for wrist and GelSight, ``[−½, ½]`` for
Evetac. A statistics object may cover more sensors than a dataset uses (one file serves every
sensor subset); it must cover every sensor used, with the right channel count.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mitas_data.errors import StatsMismatchError

STATS_FORMAT = "mitas.stats/1"
#: Channels per image key, as the model sees them.
IMAGE_CHANNELS: dict[str, int] = {"wrist": 3, "gelsight": 3, "evetac": 1}
ACTION_DIM = 4
_FIELDS = ("min", "max", "mean", "std")


@dataclass(frozen=True, slots=True)
class ChannelStats:
    """Per-channel (or per-dimension) min, max, mean and standard deviation, float32 ``[C]``."""

    min: NDArray[np.float32]
    max: NDArray[np.float32]
    mean: NDArray[np.float32]
    std: NDArray[np.float32]

    @property
    def channels(self) -> int:
        return int(self.mean.shape[0])

    def to_dict(self) -> dict[str, list[float]]:
        return {k: [float(v) for v in getattr(self, k)] for k in _FIELDS}

    @classmethod
    def from_dict(
        cls, d: Any, *, channels: int, where: str, path: Path | None = None
    ) -> ChannelStats:
        """Strict parse: exactly the keys min/max/mean/std, each ``channels`` finite numbers."""
        if not isinstance(d, Mapping):
            raise StatsMismatchError(f"{where} must be an object", path=path)
        keys = set(d)
        if keys != set(_FIELDS):
            missing, extra = sorted(set(_FIELDS) - keys), sorted(keys - set(_FIELDS))
            raise StatsMismatchError(
                f"{where} keys do not match: missing {missing}, unexpected {extra}", path=path
            )
        arrays: dict[str, NDArray[np.float32]] = {}
        for k in _FIELDS:
            try:
                a = np.asarray(d[k], dtype=np.float64)
            except (TypeError, ValueError) as err:
                raise StatsMismatchError(f"{where}.{k} is not numeric", path=path) from err
            if a.shape != (channels,):
                raise StatsMismatchError(
                    f"{where}.{k} has shape {list(a.shape)}, expected [{channels}]", path=path
                )
            if not np.all(np.isfinite(a)):
                raise StatsMismatchError(f"{where}.{k} is not finite", path=path)
            arrays[k] = a.astype(np.float32)
        if np.any(arrays["max"] < arrays["min"]) or np.any(arrays["std"] < 0):
            raise StatsMismatchError(f"{where}: max < min or std < 0", path=path)
        return cls(**arrays)


@dataclass(frozen=True, slots=True)
class NormStats:
    """Dataset normalisation statistics (see module docstring)."""

    action: ChannelStats
    images: dict[str, ChannelStats]
    meta: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": STATS_FORMAT,
            "action": self.action.to_dict(),
            "images": {k: v.to_dict() for k, v in sorted(self.images.items())},
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: Any, *, path: Path | None = None) -> NormStats:
        """Strict parse of :meth:`to_dict` output."""
        if not isinstance(d, Mapping):
            raise StatsMismatchError("statistics must be a JSON object", path=path)
        if d.get("format") != STATS_FORMAT:
            raise StatsMismatchError(
                f"statistics format {d.get('format')!r}, expected {STATS_FORMAT!r}", path=path
            )
        keys = set(d)
        want = {"format", "action", "images", "meta"}
        if keys != want:
            raise StatsMismatchError(
                f"statistics keys do not match: missing {sorted(want - keys)}, "
                f"unexpected {sorted(keys - want)}",
                path=path,
            )
        images = d["images"]
        if not isinstance(images, Mapping):
            raise StatsMismatchError("images must be an object", path=path)
        unknown = sorted(set(images) - set(IMAGE_CHANNELS))
        if unknown:
            raise StatsMismatchError(f"unknown image statistics {unknown}", path=path)
        meta = d["meta"]
        if not isinstance(meta, Mapping):
            raise StatsMismatchError("meta must be an object", path=path)
        return cls(
            action=ChannelStats.from_dict(
                d["action"], channels=ACTION_DIM, where="action", path=path
            ),
            images={
                k: ChannelStats.from_dict(
                    v, channels=IMAGE_CHANNELS[k], where=f"images.{k}", path=path
                )
                for k, v in images.items()
            },
            meta=dict(meta),
        )

    def check(self, sensors: Sequence[str], *, action_dim: int = ACTION_DIM) -> None:
        """Raise :class:`StatsMismatchError` unless these statistics cover ``sensors``."""
        missing = [s for s in sensors if s not in self.images]
        if missing:
            raise StatsMismatchError(
                f"statistics lack image keys {missing} (they cover {sorted(self.images)})",
                hint="recompute statistics for this sensor set",
            )
        if self.action.channels != action_dim:
            raise StatsMismatchError(
                f"action statistics have {self.action.channels} dimensions, need {action_dim}"
            )

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write JSON atomically (temp file + rename); returns the path."""
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent)
        with os.fdopen(fd, "w") as f:
            json.dump(self.to_dict(), f, indent=1, sort_keys=True)
            f.write("\n")
        os.replace(tmp, target)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> NormStats:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
        except FileNotFoundError as err:
            raise StatsMismatchError("no statistics file", path=p) from err
        except (OSError, json.JSONDecodeError) as err:
            raise StatsMismatchError(f"cannot read statistics: {err}", path=p) from err
        return cls.from_dict(d, path=p)


class RunningStats:
    """Accumulates per-channel count, sum, sum of squares, min and max (float64)."""

    def __init__(self, channels: int) -> None:
        self.n = 0
        self.sum = np.zeros(channels)
        self.sumsq = np.zeros(channels)
        self.min = np.full(channels, np.inf)
        self.max = np.full(channels, -np.inf)

    def update(self, values: ArrayLike, *, channel_axis: int = -1) -> None:
        """Add samples; ``values`` has the channel axis at ``channel_axis``."""
        a = np.asarray(values)
        v = np.moveaxis(a if a.dtype in (np.float32, np.float64) else a.astype(np.float32),
                        channel_axis, -1)  # fmt: skip
        v = v.reshape(-1, v.shape[-1])
        if v.shape[-1] != self.sum.shape[0]:
            raise StatsMismatchError(f"{v.shape[-1]} channels, expected {self.sum.shape[0]}")
        if v.shape[0] == 0:
            return
        self.n += v.shape[0]
        self.sum += v.sum(axis=0, dtype=np.float64)
        self.sumsq += np.square(v).sum(axis=0, dtype=np.float64)
        self.min = np.minimum(self.min, v.min(axis=0))
        self.max = np.maximum(self.max, v.max(axis=0))

    def result(self, *, what: str) -> ChannelStats:
        if self.n == 0:
            raise StatsMismatchError(f"no samples to compute {what} statistics from")
        mean = self.sum / self.n
        var = np.maximum(self.sumsq / self.n - np.square(mean), 0.0)
        return ChannelStats(
            min=self.min.astype(np.float32),
            max=self.max.astype(np.float32),
            mean=mean.astype(np.float32),
            std=np.sqrt(var).astype(np.float32),
        )


def compute_stats(
    actions: Iterable[ArrayLike],
    images: Mapping[str, Iterable[ArrayLike]],
    *,
    meta: Mapping[str, Any] | None = None,
) -> NormStats:
    """Statistics from action arrays ``[M, 4]`` and per-key image arrays ``[..., C]``.

    Image arrays are in model-input units with channels last (``[N, H, W, 3]`` for RGB,
    ``[N, ...]`` for Evetac, one channel: pass any shape, it is treated as one channel).
    """
    acc = RunningStats(ACTION_DIM)
    for a in actions:
        acc.update(np.asarray(a, np.float64).reshape(-1, ACTION_DIM))  # float64: small
    out: dict[str, ChannelStats] = {}
    for key, arrays in images.items():
        c = IMAGE_CHANNELS.get(key)
        if c is None:
            raise StatsMismatchError(f"unknown image key {key!r}")
        img = RunningStats(c)
        for arr in arrays:
            x = np.asarray(arr)
            img.update(x.reshape(-1, 1) if c == 1 else x)
        out[key] = img.result(what=key)
    return NormStats(action=acc.result(what="action"), images=out, meta=dict(meta or {}))
