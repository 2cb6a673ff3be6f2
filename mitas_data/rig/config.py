"""Rig configuration files (TOML): the devices, their streams, rates, resolutions, serials or
paths, and calibration; the robot; the teleoperation device. See ``docs/rig.md`` and
``examples/rigs/``. Relative paths are relative to the config file.

    name = "dry-run"                      # the episode's ``rig``
    task = "key_insertion"
    [robot]    kind = "sim" | "franka" ...
    [teleop]   kind = "expert" | "replay" | "keyboard" | "spacemouse" | "none" ...
    [sources.wrist]     kind = "uvc" | "video" ...
    [sources.gelsight]  kind = "gelsight_mini" | "images" | "video" ...
    [sources.evetac]    kind = "dvs" | "event_file" ...
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from ..errors import ConfigError

T = TypeVar("T")

SOURCE_NAMES = ("wrist", "gelsight", "evetac")


class Table:
    """A TOML table with typed look-ups; every bad or unknown key is a ``ConfigError`` naming
    ``file: section.key``."""

    def __init__(self, data: dict[str, Any], *, section: str, path: Path | None) -> None:
        self.data = dict(data)
        self.section = section
        self.path = path
        self._used: set[str] = set()

    def _field(self, key: str) -> str:
        return f"{self.section}.{key}" if self.section else key

    def get(
        self, key: str, kind: type[T], default: T | None = None, *, required: bool = False
    ) -> T:
        self._used.add(key)
        if key not in self.data:
            if required or default is None:
                raise ConfigError("missing", field=self._field(key), path=self.path)
            return default
        value = self.data[key]
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise ConfigError(
                f"must be {kind.__name__}, got {value!r}", field=self._field(key), path=self.path
            )
        return value  # type: ignore[return-value]

    def opt(self, key: str, kind: type[T]) -> T | None:
        """The value, or None when absent."""
        if key not in self.data:
            self._used.add(key)
            return None
        return self.get(key, kind, required=True)

    def positive(self, key: str, kind: type[T], default: T | None = None) -> T:
        value = self.get(key, kind, default)
        if not value > 0:  # type: ignore[operator]
            raise ConfigError(f"must be > 0, got {value}", field=self._field(key), path=self.path)
        return value

    def path_of(self, key: str, *, base: Path, must_exist: bool = True) -> Path:
        raw = Path(self.get(key, str, required=True)).expanduser()
        p = raw if raw.is_absolute() else base / raw
        if must_exist and not p.exists():
            raise ConfigError(
                f"no such file or folder: {p}", field=self._field(key), path=self.path
            )
        return p

    def sub(self, key: str) -> Table:
        self._used.add(key)
        raw = self.data.get(key, {})
        if not isinstance(raw, dict):
            raise ConfigError("must be a table", field=self._field(key), path=self.path)
        return Table(raw, section=self._field(key), path=self.path)

    def choice(self, key: str, choices: tuple[str, ...], default: str | None = None) -> str:
        value = self.get(key, str, default)
        if value not in choices:
            raise ConfigError(
                f"{value!r} is not one of {', '.join(choices)}",
                field=self._field(key),
                path=self.path,
            )
        return value

    def error(self, key: str, message: str) -> ConfigError:
        """A ``ConfigError`` about ``key`` of this table."""
        return ConfigError(message, field=self._field(key), path=self.path)

    def check_unknown(self) -> None:
        unknown = sorted(set(self.data) - self._used)
        if unknown:
            raise ConfigError(
                f"unknown key(s) {', '.join(unknown)}", field=self.section or None, path=self.path
            )


@dataclass(frozen=True, slots=True)
class SourceConfig:
    """One ``[sources.NAME]`` table: ``name`` is the primary stream (wrist, gelsight, evetac)."""

    name: str
    kind: str
    table: Table = field(compare=False)


@dataclass(frozen=True, slots=True)
class RigConfig:
    """A parsed rig config; device tables are parsed by the device modules when built.

    Attributes:
        name: rig name (episode ``rig``); task: episode ``task``; path: the file.
        control_rate_hz: rate of the control loop (actions and poses), Hz.
        queue_s: each source's bounded queue holds this many seconds of its data.
        flush_interval_s: the writer's chunk flush period (wall and log time), s.
        jpeg_quality: wrist JPEG quality.
        sources: the sensors; robot, teleop: their tables.
        calibration: extra ``mitas.calibration`` entries (``[calibration]``).
    """

    name: str
    task: str
    path: Path
    control_rate_hz: float
    queue_s: float
    flush_interval_s: float
    jpeg_quality: int
    sources: tuple[SourceConfig, ...]
    robot: Table = field(compare=False)
    teleop: Table = field(compare=False)
    calibration: dict[str, str] = field(default_factory=dict)
    extra: dict[str, str] = field(default_factory=dict)

    @property
    def base(self) -> Path:
        return self.path.parent


def load_rig_config(path: str | os.PathLike[str]) -> RigConfig:
    """Parse a rig config file; any problem is a ``ConfigError`` naming the file and key."""
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text())
    except FileNotFoundError as err:
        raise ConfigError("no such rig config file", path=p) from err
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"cannot read the rig config: {err}", path=p) from err
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"not valid TOML: {err}", path=p) from err
    top = Table(raw, section="", path=p)
    name = top.get("name", str, required=True)
    task = top.get("task", str, "unknown")
    rate = top.positive("control_rate_hz", float, 15.0)
    rec = top.sub("recording")
    queue_s = rec.positive("queue_s", float, 2.0)
    flush = rec.positive("flush_interval_s", float, 1.0)
    quality = rec.get("jpeg_quality", int, 90)
    if not 1 <= quality <= 100:
        raise ConfigError(
            f"must be in 1..100, got {quality}", field="recording.jpeg_quality", path=p
        )
    rec.check_unknown()
    src = top.sub("sources")
    sources = []
    for key in list(src.data):
        if key not in SOURCE_NAMES:
            raise ConfigError(
                f"unknown source {key!r}; sources are named after their stream "
                f"({', '.join(SOURCE_NAMES)})",
                field="sources",
                path=p,
            )
        t = src.sub(key)
        kind = t.get("kind", str, required=True)
        sources.append(SourceConfig(key, kind, t))
    for needed in ("wrist", "gelsight", "evetac"):
        if needed not in {s.name for s in sources}:
            raise ConfigError("missing: every episode needs it", field=f"sources.{needed}", path=p)
    robot = top.sub("robot")
    teleop = top.sub("teleop")
    calib = {k: str(v) for k, v in top.sub("calibration").data.items()}
    extra = {k: str(v) for k, v in top.sub("episode").data.items()}
    top.check_unknown()
    return RigConfig(
        name=name,
        task=task,
        path=p,
        control_rate_hz=rate,
        queue_s=queue_s,
        flush_interval_s=flush,
        jpeg_quality=quality,
        sources=tuple(sources),
        robot=robot,
        teleop=teleop,
        calibration=calib,
        extra=extra,
    )
