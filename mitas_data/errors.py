"""The mitas error hierarchy.

Every error raised on purpose by mitas derives from :class:`MitasError` and carries structured
fields (``path``, ``stream``, ``time_ns``) so that the command line can render one clear message
naming the file, stream and time, and a next step (``hint``). Foreign errors are re-raised
``from err``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def format_time_ns(time_ns: int) -> str:
    """Render int nanoseconds as seconds with millisecond precision, e.g. ``12.345 s``."""
    return f"{time_ns / 1e9:.3f} s"


class MitasError(Exception):
    """Base class of every error mitas raises on purpose.

    Attributes:
        message: what went wrong, one sentence.
        path: the file concerned, if any.
        stream: the episode stream concerned (``wrist``, ``evetac``, ...), if any.
        time_ns: the log time concerned, int nanoseconds, if any.
        hint: what the user can do next, if anything useful can be said.
    """

    exit_code: int = 1

    def __init__(
        self,
        message: str,
        *,
        path: str | Path | None = None,
        stream: str | None = None,
        time_ns: int | None = None,
        hint: str | None = None,
    ) -> None:
        self.message = message
        self.path = Path(path) if path is not None else None
        self.stream = stream
        self.time_ns = time_ns
        self.hint = hint
        super().__init__(self.render())

    def render(self) -> str:
        """One line: ``FILE: stream S at T s: message``."""
        where = []
        if self.path is not None:
            where.append(str(self.path))
        if self.stream is not None:
            where.append(f"stream {self.stream}")
        if self.time_ns is not None:
            where.append(f"at {format_time_ns(self.time_ns)}")
        prefix = ": ".join([", ".join(where)]) + ": " if where else ""
        return prefix + self.message


class ConfigError(MitasError):
    """A configuration value is invalid; ``field`` names it."""

    exit_code = 2

    def __init__(self, message: str, *, field: str | None = None, **kwargs: object) -> None:
        self.field = field
        if field is not None:
            message = f"{field}: {message}"
        super().__init__(message, **kwargs)  # type: ignore[arg-type]


class UsageError(MitasError):
    """The user asked for something that cannot be done as asked (bad option combination)."""

    exit_code = 2


class InterruptedByUserError(MitasError):
    """The user interrupted a command (Ctrl-C); the message says what was kept and what
    happened to the work in progress."""

    exit_code = 130


class EpisodeError(MitasError):
    """An episode file cannot be read as a mitas episode."""


class NotAnEpisodeError(EpisodeError):
    """The file is not MCAP, or is MCAP of another profile."""


class TruncatedEpisodeError(EpisodeError):
    """The file ends before its footer: the writer died. ``mitas recover`` can salvage it."""


class FormatVersionError(EpisodeError):
    """The file's format version is newer than this mitas understands."""


class MissingStreamError(EpisodeError):
    """A stream the caller needs is absent from the episode."""


class EpisodeWriteError(MitasError):
    """An episode cannot be written (output exists, folder unwritable, bad sample)."""


class OutputExistsError(EpisodeWriteError, UsageError):
    """An output already exists and replacing it was not asked for (``--overwrite``): a usage
    mistake (exit code 2), and nothing was written."""

    exit_code = 2


class SimError(MitasError):
    """The simulated rig was asked for something it cannot do (unknown task, bad step)."""


class DataError(MitasError):
    """Arrays handed to a kernel are malformed (unsorted events, wrong shape, empty)."""


class StatsMismatchError(MitasError):
    """Normalisation statistics do not match what they are applied to (keys or shapes)."""


class CheckpointError(MitasError):
    """A checkpoint is corrupt, foreign, or made for another model or sensor set."""


class ExportError(MitasError):
    """A policy cannot be exported, or an exported policy file cannot be loaded (not ONNX,
    not made by mitas, a newer format)."""


class DeviceError(MitasError):
    """A device of the rig cannot be opened or read (absent, unplugged, missing driver).

    ``device`` names it as the rig config does (e.g. ``gelsight (GelSight Mini, /dev/video2)``).
    """

    def __init__(self, message: str, *, device: str, **kwargs: Any) -> None:
        self.device = device
        super().__init__(f"{device}: {message}", **kwargs)
