"""Typed views of the episode's metadata records (``mitas.episode``, ``mitas.sensors``, ...)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

from ..errors import EpisodeError
from .spec import EPISODE_KEYS, FORMAT_VERSION


@dataclass(frozen=True, slots=True)
class EpisodeInfo:
    """What an episode is: the ``mitas.episode`` record, written when recording starts.

    Attributes:
        task: task name, e.g. ``key_insertion``.
        episode_index: index of the episode within its dataset.
        operator: who or what produced the actions (``expert:sim``, a person, ``policy:RUN``).
        robot: robot model.
        rig: rig name (``sim`` or the rig config's name).
        control_rate_hz: rate of the ``action`` stream, Hz.
        extra: further string key-values (seed, notes, ...).
    """

    task: str
    episode_index: int
    operator: str = "unknown"
    robot: str = "unknown"
    rig: str = "unknown"
    control_rate_hz: float = 15.0
    extra: Mapping[str, str] = field(default_factory=dict)

    def to_record(self) -> dict[str, str]:
        """The metadata record as written to the file (format version included)."""
        record = {str(k): str(v) for k, v in self.extra.items()}
        record.update(
            format_version=FORMAT_VERSION,
            task=self.task,
            episode_index=str(self.episode_index),
            operator=self.operator,
            robot=self.robot,
            rig=self.rig,
            control_rate_hz=repr(float(self.control_rate_hz)),
        )
        return record

    @classmethod
    def from_record(cls, record: Mapping[str, str], *, path: str | None = None) -> EpisodeInfo:
        """Parse a ``mitas.episode`` record; missing or malformed keys raise ``EpisodeError``."""
        missing = [k for k in EPISODE_KEYS if k not in record]
        if missing:
            raise EpisodeError(
                f"metadata record mitas.episode lacks {', '.join(missing)}", path=path
            )
        try:
            index = int(record["episode_index"])
            rate = float(record["control_rate_hz"])
        except ValueError as err:
            raise EpisodeError(f"metadata record mitas.episode: {err}", path=path) from err
        extra = {k: v for k, v in record.items() if k not in EPISODE_KEYS}
        return cls(
            task=record["task"],
            episode_index=index,
            operator=record["operator"],
            robot=record["robot"],
            rig=record["rig"],
            control_rate_hz=rate,
            extra=extra,
        )


@dataclass(frozen=True, slots=True)
class SensorInfo:
    """One sensor (or stream source) of the rig, stored as ``<stream>.<field>``.

    Attributes:
        model: device model, e.g. ``GelSight Mini``.
        serial: serial number or device path; ``sim`` for the simulated rig.
        width: image or sensor width in pixels (0 when not an imaging sensor).
        height: image or sensor height in pixels.
        rate_hz: declared message rate, Hz (``validate`` checks the measured rate against it).
    """

    model: str
    serial: str = ""
    width: int = 0
    height: int = 0
    rate_hz: float = 0.0

    def to_items(self, stream: str) -> dict[str, str]:
        return {
            f"{stream}.model": self.model,
            f"{stream}.serial": self.serial,
            f"{stream}.width": str(int(self.width)),
            f"{stream}.height": str(int(self.height)),
            f"{stream}.rate_hz": repr(float(self.rate_hz)),
        }

    @classmethod
    def from_record(cls, record: Mapping[str, str], stream: str) -> SensorInfo | None:
        """The sensor of ``stream`` in a ``mitas.sensors`` record, or None when absent."""
        if f"{stream}.model" not in record:
            return None
        try:
            return cls(
                model=record[f"{stream}.model"],
                serial=record.get(f"{stream}.serial", ""),
                width=int(record.get(f"{stream}.width", "0")),
                height=int(record.get(f"{stream}.height", "0")),
                rate_hz=float(record.get(f"{stream}.rate_hz", "0")),
            )
        except ValueError as err:
            raise EpisodeError(f"metadata record mitas.sensors, {stream}: {err}") from err


def sensors_to_record(sensors: Mapping[str, SensorInfo]) -> dict[str, str]:
    """Flatten per-stream sensor infos into one ``mitas.sensors`` record."""
    record: dict[str, str] = {}
    for stream, info in sensors.items():
        record.update(info.to_items(stream))
    return record


def sensors_from_record(record: Mapping[str, str]) -> dict[str, SensorInfo]:
    """Inverse of :func:`sensors_to_record`."""
    streams = sorted({k.split(".", 1)[0] for k in record if k.endswith(".model")})
    out: dict[str, SensorInfo] = {}
    for stream in streams:
        info = SensorInfo.from_record(record, stream)
        if info is not None:
            out[stream] = info
    return out
