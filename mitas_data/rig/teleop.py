"""Where a recording's actions come from: the sim's scripted expert (``kind = "expert"``), a
replay of recorded actions (``replay``), the keyboard (``keyboard``), a 3Dconnexion SpaceMouse
(``spacemouse``; ``pip install 'mitas[spacemouse]'``) or nothing (``none``: zero deltas).

Keys (when the recorder runs in a terminal): episode control ``space`` start / stop,
``y`` stop and mark success, ``n`` stop and mark failure, ``x`` discard, ``q`` stop and quit;
keyboard teleop ``w``/``s`` ±x, ``a``/``d`` ±y, ``r``/``f`` ±z, ``z``/``c`` ±yaw (one step per
press, in the end-effector frame).
"""

from __future__ import annotations

import contextlib
import os
import queue
import threading
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ConfigError, SimError
from .base import DeviceError, RobotState, require
from .config import Table

TELEOP_KINDS = ("expert", "replay", "keyboard", "spacemouse", "none")
CONTROL_KEYS = {" ": "toggle", "y": "success", "n": "failure", "x": "discard", "q": "quit"}
MOTION_KEYS = {
    "w": (0, 1.0),
    "s": (0, -1.0),
    "a": (1, 1.0),
    "d": (1, -1.0),
    "r": (2, 1.0),
    "f": (2, -1.0),
    "z": (3, 1.0),
    "c": (3, -1.0),
}


class KeyInput:
    """Single key presses from a file descriptor (the terminal, in cbreak mode while it runs, or
    any pipe), read in a daemon thread. Control keys go to :meth:`control`; motion keys to the
    keyboard teleop's :meth:`motion`."""

    def __init__(self, fd: int) -> None:
        self.fd = fd
        self._control: queue.Queue[str] = queue.Queue()
        self._motion: queue.Queue[str] = queue.Queue()
        self._saved: Any = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="mitas-keys", daemon=True)

    def __enter__(self) -> KeyInput:
        if os.isatty(self.fd):
            import termios
            import tty

            self._saved = termios.tcgetattr(self.fd)
            tty.setcbreak(self.fd)
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._saved is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = os.read(self.fd, 32)
            except OSError:
                return
            if not data:
                return
            for ch in data.decode(errors="ignore"):
                if ch in CONTROL_KEYS:
                    self._control.put(CONTROL_KEYS[ch])
                elif ch in MOTION_KEYS:
                    self._motion.put(ch)

    def control(self, timeout: float = 0.0) -> str | None:
        """The next control command (``toggle``, ``success``, ``failure``, ``discard``,
        ``quit``), waiting up to ``timeout`` s; None if there is none."""
        try:
            return self._control.get(timeout=timeout) if timeout > 0 else self._control.get_nowait()
        except queue.Empty:
            return None

    def motion(self) -> list[str]:
        """Motion keys pressed since the last call."""
        out = []
        while True:
            try:
                out.append(self._motion.get_nowait())
            except queue.Empty:
                return out


class ZeroTeleop:
    """``kind = "none"``: zero deltas (sensors recorded while a person moves the arm by hand)."""

    operator = "none"

    def open(self) -> None:
        pass

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        return np.zeros(4)

    def close(self) -> None:
        pass


class ExpertTeleop(ZeroTeleop):
    """``kind = "expert"``: the simulated robot's privileged scripted expert; ``style`` and
    ``push_mm`` choose which of the task's experts and its push in contact
    (``Task.configure_expert``, as ``mitas record --expert/--expert-push-mm``)."""

    operator = "expert:sim"

    def __init__(self, robot: Any, t: Table) -> None:
        if not hasattr(robot, "expert_action"):
            raise ConfigError(
                "the expert needs the simulated robot ([robot] kind = 'sim')", field="teleop.kind"
            )
        self.robot = robot
        style, push_mm = t.opt("style", str), t.opt("push_mm", float)
        try:
            robot.env.task.configure_expert(style=style, push_mm=push_mm)
        except SimError as err:
            raise ConfigError(err.message, field="teleop", path=t.path) from err

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        return np.asarray(self.robot.expert_action(), np.float64)


class ReplayTeleop(ZeroTeleop):
    """``kind = "replay"``: the actions of an episode file (``.mcap``) or an NPZ with an
    ``action`` (N, 4) array, one per control step, then zeros."""

    def __init__(self, t: Table, *, base: Path) -> None:
        path = t.path_of("path", base=base)
        self.operator = t.get("operator", str, f"replay:{path.name}")
        if path.suffix == ".mcap":
            from ..episode import EpisodeReader

            with EpisodeReader(path) as ep:
                self.actions = ep.read_actions().delta.astype(np.float64)
        else:
            try:
                with np.load(path, allow_pickle=False) as z:
                    self.actions = np.asarray(z["action"], np.float64)
            except (OSError, KeyError, ValueError) as err:
                raise t.error("path", f"cannot read actions from {path}: {err}") from err
        if self.actions.ndim != 2 or self.actions.shape[1] != 4:
            raise t.error("path", f"actions must be (N, 4), got {self.actions.shape}")
        self._i = 0

    def open(self) -> None:
        self._i = 0

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        if self._i >= len(self.actions):
            return np.zeros(4)
        self._i += 1
        return self.actions[self._i - 1]


class KeyboardTeleop(ZeroTeleop):
    """``kind = "keyboard"``: each motion key press moves ``step_m`` / ``step_rad`` next step."""

    operator = "keyboard"

    def __init__(self, t: Table, keys: KeyInput | None) -> None:
        self.step_m = t.positive("step_m", float, 0.005)
        self.step_rad = t.positive("step_rad", float, 0.05)
        self.operator = t.get("operator", str, "keyboard")
        if keys is None:
            raise DeviceError(
                "keyboard teleop needs a terminal (stdin is not one)",
                device="teleop (keyboard)",
                hint="run in a terminal, or use teleop kind 'expert', 'replay' or 'spacemouse'",
            )
        self.keys = keys

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        a = np.zeros(4)
        for ch in self.keys.motion():
            axis, sign = MOTION_KEYS[ch]
            a[axis] += sign * (self.step_rad if axis == 3 else self.step_m)
        return a


class SpaceMouseTeleop(ZeroTeleop):
    """``kind = "spacemouse"``: a 3Dconnexion SpaceMouse via pyspacemouse; full deflection
    (±1) moves ``scale_m`` per step in x, y, z and ``scale_rad`` in yaw; values under
    ``deadzone`` count as 0."""

    operator = "spacemouse"

    def __init__(self, t: Table) -> None:
        self.scale_m = t.positive("scale_m", float, 0.01)
        self.scale_rad = t.positive("scale_rad", float, 0.1)
        self.deadzone = t.get("deadzone", float, 0.05)
        self.operator = t.get("operator", str, "spacemouse")
        self.device = "teleop (SpaceMouse)"
        self._mouse: Any = None

    def open(self) -> None:
        mod = require("pyspacemouse", device=self.device, extra="spacemouse")
        try:
            ok = mod.open()
        except Exception as err:  # HID errors of the backend
            raise DeviceError(f"cannot open: {err}", device=self.device) from err
        if not ok:
            raise DeviceError("no SpaceMouse found (plugged in? udev rules?)", device=self.device)
        self._mouse = mod

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        s = self._mouse.read()
        v = np.array([s.x, s.y, s.z, s.yaw], np.float64)
        v[np.abs(v) < self.deadzone] = 0.0
        return v * np.array([self.scale_m] * 3 + [self.scale_rad])

    def close(self) -> None:
        if self._mouse is not None:
            with contextlib.suppress(Exception):  # the device may be gone already
                self._mouse.close()
            self._mouse = None


def build_teleop(t: Table, *, robot: Any, base: Path, keys: KeyInput | None) -> ZeroTeleop:
    """The teleop of a ``[teleop]`` table (default: the sim expert on the sim robot, else none)."""
    default = "expert" if hasattr(robot, "expert_action") else "none"
    kind = t.choice("kind", TELEOP_KINDS, default)
    if kind == "expert":
        return ExpertTeleop(robot, t)
    if kind == "replay":
        return ReplayTeleop(t, base=base)
    if kind == "keyboard":
        return KeyboardTeleop(t, keys)
    if kind == "spacemouse":
        return SpaceMouseTeleop(t)
    return ZeroTeleop()
