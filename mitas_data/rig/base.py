"""The rig's small protocols: a sensor source, a robot, a teleoperation device, and the host clock.

Every sample carries two int-ns times on ONE host clock (see :class:`HostClock`): ``log_ns``, when
the recorder received it, and ``publish_ns``, the sensor's own time for it mapped to the host
clock. Payloads are numpy: images uint8 (H, W, 3) RGB or (H, W) mono, events ``EVENT_DTYPE``.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..episode import SensorInfo
from ..errors import DeviceError


def require(module: str, *, device: str, extra: str) -> ModuleType:
    """Import an optional driver lazily; a missing one is a :class:`DeviceError` naming the
    device and the extra that installs it."""
    try:
        return importlib.import_module(module)
    except ImportError as err:
        raise DeviceError(
            f"the driver module {module!r} is not installed ({err}); install mitas[{extra}]",
            device=device,
            hint=f"pip install 'mitas[{extra}]'",
        ) from err


class HostClock:
    """One host clock for every stream of an episode: ``time.monotonic_ns`` (never jumps) shifted
    once, at :meth:`start`, onto the Unix epoch. The offset is a whole microsecond, so event times
    mapped with it stay on whole microseconds (the format's event resolution)."""

    def __init__(self) -> None:
        self.offset_ns = 0
        self.start()

    def start(self) -> int:
        """Fix the monotonic → epoch offset (call at every episode start); returns now, ns."""
        offset = time.time_ns() - time.monotonic_ns()
        self.offset_ns = offset - offset % 1000
        return self.now()

    def now(self) -> int:
        """Host time, int ns since the Unix epoch."""
        return time.monotonic_ns() + self.offset_ns

    def to_host(self, monotonic_ns: int) -> int:
        """A ``time.monotonic_ns`` reading as host time."""
        return monotonic_ns + self.offset_ns


@dataclass(frozen=True, slots=True)
class Sample:
    """One message for the writer: ``stream``, receive time ``log_ns``, sensor time
    ``publish_ns`` (both host clock, int ns) and the payload."""

    stream: str
    log_ns: int
    publish_ns: int
    payload: Any


@runtime_checkable
class Source(Protocol):
    """A sensor feeding one or more streams, read in its own thread.

    ``open`` may block (device start-up, reference frames); ``read`` blocks for at most about
    one sample period and returns the samples that arrived (possibly none); ``close`` releases
    the device. Within a stream, ``log_ns`` and ``publish_ns`` strictly increase.
    """

    device: str  # name used in errors and reports
    streams: tuple[str, ...]

    def open(self, clock: HostClock) -> None: ...

    def read(self) -> list[Sample]: ...

    def close(self) -> None: ...

    def sensor_infos(self) -> dict[str, SensorInfo]:
        """``mitas.sensors`` entries of this source's streams (valid after ``open``)."""
        ...

    def references(self) -> dict[str, np.ndarray]:
        """No-contact reference frames captured at ``open`` (``gelsight`` RGB, ``evetac`` mono)."""
        ...

    def calibration(self) -> dict[str, str]:
        """``mitas.calibration`` entries (``<sensor>.<name>`` → number as text)."""
        ...

    def sensor_drops(self) -> dict[str, int]:
        """Samples the sensor side lost so far, per stream (sequence gaps, skipped frames)."""
        ...

    @property
    def finished(self) -> bool:
        """True once a finite source (a file that does not loop) has nothing more to give."""
        ...


@dataclass(frozen=True, slots=True)
class RobotState:
    """End-effector pose in the robot base frame: ``position`` (3,) m, ``orientation`` (4,) xyzw;
    gripper ``width`` m and ``force`` N (NaN when not measured), and the host time it was read."""

    t_ns: int
    position: np.ndarray
    orientation: np.ndarray
    width_m: float = float("nan")
    force_n: float = float("nan")


class Robot(Protocol):
    """An arm taking bounded end-effector deltas (dx, dy, dz m, dyaw rad, in the EE frame)."""

    device: str
    model: str

    def open(self, clock: HostClock) -> None: ...

    def state(self) -> RobotState: ...

    def send(self, delta: np.ndarray) -> None:
        """Command one control step's delta (already clipped to the rig's limits)."""
        ...

    def close(self) -> None: ...

    @property
    def done(self) -> bool | None:
        """None while running; True/False when the robot itself ends the episode (the sim's task
        succeeded or failed); real robots return None."""
        ...


class Teleop(Protocol):
    """Where actions come from: a person's device, a script, or a policy."""

    operator: str  # written as the episode's ``operator``

    def open(self) -> None: ...

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        """The delta (4,) to issue at host time ``t_ns`` (clipped afterwards by the loop)."""
        ...

    def close(self) -> None: ...
