"""Robots of the rig: the simulated 4-DoF arm (``kind = "sim"``) and a Franka through the
``franky`` client (``kind = "franka"``; ``pip install 'mitas[franka]'``). Both take bounded
end-effector deltas (the loop clips them first, to the paper's 0.075 m and 0.15 rad per step).
"""

from __future__ import annotations

import contextlib
from typing import Any

import numpy as np

from ..episode import codec
from ..errors import SimError
from .base import DeviceError, HostClock, RobotState, require
from .config import Table

ROBOT_KINDS = ("sim", "franka")


class SimRobot:
    """The simulated rig's arm: ``send`` runs one control period of the sim (its own sensors
    are not used: the rig's sources stand in for them); ``done`` when the task ends."""

    model = "sim-4dof"

    def __init__(self, t: Table, *, task: str, seed: int = 0) -> None:
        from ..sim import make_env

        self.task = t.get("task", str, task if task != "unknown" else "key_insertion")
        self.seed = t.get("seed", int, seed)
        self.device = f"robot (sim, task {self.task})"
        try:
            self.env = make_env(self.task, seed=self.seed)
        except SimError as err:
            raise t.error("task", err.message) from err
        self._episode = 0
        self._done: bool | None = None
        self._pose = np.zeros(4)
        self._width = float("nan")
        self._force = float("nan")

    def open(self, clock: HostClock) -> None:
        self._clock = clock
        from ..sim.record import episode_seed

        r = self.env.reset(seed=episode_seed(self.seed, self._episode))
        self._episode += 1
        self._done = None
        self._take(r.samples)

    def _take(self, samples: dict[str, list[tuple[int, np.ndarray]]]) -> None:
        if samples["ee_pose"]:
            self._pose = samples["ee_pose"][-1][1]
        if samples["gripper"]:
            g = samples["gripper"][-1][1]
            self._width, self._force = float(g[0]), float(g[1])

    def state(self) -> RobotState:
        q = np.asarray(codec.yaw_to_quaternion(float(self._pose[3])))
        return RobotState(self._clock.now(), self._pose[:3].copy(), q, self._width, self._force)

    def send(self, delta: np.ndarray) -> None:
        if self._done is not None:
            return
        r = self.env.step(np.asarray(delta, np.float64), render=False)  # sensors: the rig's
        self._take(r.samples)
        if r.done:
            self._done = r.success

    def expert_action(self) -> np.ndarray:
        """The sim's privileged scripted expert for the coming step (zeros once done)."""
        return np.zeros(4) if self._done is not None else self.env.expert_action()

    def close(self) -> None:
        pass

    @property
    def done(self) -> bool | None:
        return self._done


class FrankaRobot:
    """A Franka (Panda / FR3) through franky: the pose read from the current Cartesian state,
    each delta sent as an asynchronous relative Cartesian motion in the end-effector frame.
    Options: ``host`` (FCI address), ``dynamics`` (relative dynamics factor, default 0.1),
    ``gripper`` (read the Franka Hand's width, default true)."""

    model = "franka"

    def __init__(self, t: Table) -> None:
        self.host = t.get("host", str, required=True)
        self.model = t.get("model", str, "franka")
        self.dynamics = t.get("dynamics", float, 0.1)
        self.use_gripper = t.get("gripper", bool, True)
        self.device = f"robot (Franka, {self.host})"
        self._robot: Any = None
        self._gripper: Any = None

    def open(self, clock: HostClock) -> None:
        self._clock = clock
        self._franky = require("franky", device=self.device, extra="franka")
        try:
            self._robot = self._franky.Robot(self.host)
            self._robot.relative_dynamics_factor = self.dynamics
            if self.use_gripper:
                self._gripper = self._franky.Gripper(self.host)
        except Exception as err:  # franky raises its own (C++) exception types
            raise DeviceError(f"cannot connect: {err}", device=self.device) from err

    def state(self) -> RobotState:
        t = self._clock.now()
        pose = self._robot.current_cartesian_state.pose.end_effector_pose
        width = float(self._gripper.width) if self._gripper is not None else float("nan")
        return RobotState(
            t, np.asarray(pose.translation, float), np.asarray(pose.quaternion, float), width
        )

    def send(self, delta: np.ndarray) -> None:
        f = self._franky
        d = np.asarray(delta, float)
        half = d[3] / 2.0
        quat = [0.0, 0.0, float(np.sin(half)), float(np.cos(half))]  # yaw about the EE z axis
        motion = f.CartesianMotion(f.Affine(d[:3].tolist(), quat), f.ReferenceType.Relative)
        try:
            self._robot.move(motion, asynchronous=True)
        except Exception as err:
            raise DeviceError(f"motion refused: {err}", device=self.device) from err

    def close(self) -> None:
        if self._robot is not None:
            with contextlib.suppress(Exception):  # a robot that already stopped
                self._robot.join_motion(timeout=1.0)
        self._robot = None

    @property
    def done(self) -> bool | None:
        return None


def build_robot(t: Table, *, task: str) -> SimRobot | FrankaRobot:
    """The robot of a ``[robot]`` table (default: the simulated arm)."""
    kind = t.choice("kind", ROBOT_KINDS, "sim")
    robot: SimRobot | FrankaRobot = SimRobot(t, task=task) if kind == "sim" else FrankaRobot(t)
    return robot
