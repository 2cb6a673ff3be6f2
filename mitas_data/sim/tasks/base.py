"""What every simulated task shares: in-hand kinematics, the grasp's elastic shear, a vibration
oscillator, and the per-tick state the sensors render from.

World frame (mm): x towards the wall the task happens on, y left, z up; the end effector's tool
axis is horizontal, the fingers close vertically (pads horizontal: GelSight on the upper finger,
Evetac on the lower one), so the in-hand pose ``(u, v, theta)`` lies in the pad plane and the
4-DoF yaw can correct the in-hand yaw.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from mitas_data.errors import SimError

if TYPE_CHECKING:
    import trimesh

#: Colour (RGB) and world-frame polygon (N, 3) mm drawn by the wrist camera, back to front.
Polygon = tuple[np.ndarray, tuple[int, int, int]]


@dataclass(frozen=True, slots=True)
class GraspConfig:
    """Grasp mechanics shared by the tasks."""

    shear_stiffness_n_per_mm: float = 8.0  # gel + pad tangential stiffness
    rot_stiffness_nmm_per_rad: float = 4000.0
    friction: float = 0.8  # object / gel Coulomb friction
    torque_radius_mm: float = 3.2  # effective radius of the pad contact for torsional friction
    robot_stiffness_n_per_mm: float = 1.0  # Cartesian impedance of the arm
    vib_freq_hz: float = 180.0  # dominant mode of finger + object (pins, stick-slip)
    vib_damping: float = 0.06


class Oscillator:
    """Damped oscillator advanced exactly at a fixed tick; ``kick`` adds velocity (mm/s)."""

    def __init__(self, freq_hz: float, damping: float, dt_s: float) -> None:
        w = 2 * math.pi * freq_hz
        wd = w * math.sqrt(1 - damping**2)
        e = math.exp(-damping * w * dt_s)
        c, s = math.cos(wd * dt_s), math.sin(wd * dt_s)
        z = damping * w
        self._a = (e * (c + z / wd * s), e * s / wd, -e * (w * w) / wd * s, e * (c - z / wd * s))
        self.q = 0.0  # displacement, mm
        self.v = 0.0  # velocity, mm/s

    def kick(self, dv_mm_s: float) -> None:
        self.v += dv_mm_s

    def step(self) -> float:
        a, b, c, d = self._a
        self.q, self.v = a * self.q + b * self.v, c * self.q + d * self.v
        return self.q


@dataclass(slots=True)
class Tick:
    """State at one 1 ms physics tick (what sensors and logs need)."""

    ee: tuple[float, float, float, float]  # actual EE pose x, y, z mm, yaw rad
    in_hand: tuple[float, float, float]  # gross in-hand pose u, v mm, theta rad
    shear: tuple[float, float, float]  # elastic object-vs-pad displacement du, dv mm, dtheta rad
    micro: float  # incipient (edge) slip amplitude, mm
    grip_n: float  # grip force, N
    force_n: float  # external contact force magnitude, N


def rot(yaw: float, x: float, y: float) -> tuple[float, float]:
    """Rotate (x, y) by ``yaw`` about z."""
    c, s = math.cos(yaw), math.sin(yaw)
    return c * x - s * y, s * x + c * y


def wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class Task(ABC):
    """A simulated task: scene, contact physics at 1 kHz, success, and a privileged expert."""

    name: str = ""
    description: str = ""
    max_steps: int = 150
    #: In-hand pose (u, v mm, theta rad) the wrist camera draws the held object at: the grasp
    #: itself is hidden from the camera (SIM.md), so the randomised in-hand pose and its shear
    #: reach a policy only through the tactile sensors.
    nominal_in_hand: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: World direction (unit x, y, z) in which the held object presses into what it touches,
    #: for a late reaction that keeps pressing (``DemoNoise.late_press``); None: not defined.
    press_axis: tuple[float, float, float] | None = None
    #: The task's revision, raised when a change of its physics or of what its sensors see
    #: changes outcomes; recorded in every sim episode (``mitas.episode`` key
    #: ``task_revision``) and in a run's checkpoint, so that ``mitas eval --sim`` warns when a
    #: run meets a task it was not trained on. Episodes recorded before the key existed are
    #: revision 1.
    revision: int = 1

    def __init__(self, *, grip_n: float, dt_s: float, grasp: GraspConfig | None = None) -> None:
        self.grasp = grasp or GraspConfig()
        self.grip_n = grip_n
        self.dt_s = dt_s
        self.osc = Oscillator(self.grasp.vib_freq_hz, self.grasp.vib_damping, dt_s)
        self.ee = (0.0, 0.0, 0.0, 0.0)
        self.in_hand = (0.0, 0.0, 0.0)
        self.in_hand0 = (0.0, 0.0, 0.0)
        self.shear = (0.0, 0.0, 0.0)
        self.micro = 0.0
        self.force_n = 0.0
        self.slipped_out = False

    # --- scene -------------------------------------------------------------------------------
    @abstractmethod
    def mesh(self) -> trimesh.Trimesh:
        """Mesh of the gripped part of the object (object frame, mm)."""

    @abstractmethod
    def outline(self) -> list[np.ndarray]:
        """Top-face outlines (N, 2) mm in the object frame, for the wrist camera."""

    @abstractmethod
    def reset(self, rng: np.random.Generator, in_hand: tuple[float, float, float] | None) -> None:
        """Randomise the scene, the in-hand pose (unless given) and the start pose."""

    @abstractmethod
    def tick(self, cmd: tuple[float, float, float, float], rng: np.random.Generator) -> Tick:
        """Advance one physics tick towards the commanded EE pose ``cmd`` (mm, rad)."""

    @abstractmethod
    def polygons(self) -> list[Polygon]:
        """World-frame scene polygons for the wrist camera, back to front."""

    @abstractmethod
    def success(self) -> bool:
        """Whether the task is achieved now."""

    def failed(self) -> bool:
        """Whether the episode cannot succeed any more (object slipped out of the grasp)."""
        return self.slipped_out

    @abstractmethod
    def metrics(self) -> dict[str, str]:
        """Outcome figures for the episode's metadata (numbers as text)."""

    @abstractmethod
    def expert(self, rng: np.random.Generator, *, know_in_hand: bool) -> np.ndarray:
        """Privileged expert's next action (4,) in the EE frame: dx, dy, dz mm, dyaw rad."""

    def expert_metadata(self) -> dict[str, str]:
        """Which expert (and its settings) acts, for a demo's metadata; none for a task with one."""
        return {}

    def configure_expert(self, *, style: str | None = None, push_mm: float | None = None) -> None:
        """Choose the expert (``style``) and its in-contact push per step (mm), where the task
        has several; a task with one expert refuses any option."""
        if style is not None or push_mm is not None:
            raise SimError(f"task {self.name!r} has one expert and no expert options")

    # --- shared mechanics ----------------------------------------------------------------------
    def object_pose(self, ee: tuple[float, float, float, float]) -> tuple[float, float, float]:
        """World (x, y, yaw) of the object frame for EE pose ``ee`` incl. elastic shear."""
        u, v, th = self.in_hand
        du, dv, dth = self.shear
        ox, oy = rot(ee[3], u + du, v + dv)
        return ee[0] + ox, ee[1] + oy, ee[3] + th + dth

    def apply_load(self, fx: float, fy: float, px: float, py: float) -> float:
        """Elastic grasp response to a world force (fx, fy) N at world point (px, py) mm.

        Sets ``shear`` (object displacement relative to the pads, EE frame) and returns the
        grasp load ratio (1 = at the friction limit).
        """
        g = self.grasp
        ee = self.ee
        cyaw, syaw = math.cos(-ee[3]), math.sin(-ee[3])
        fu, fv = cyaw * fx - syaw * fy, syaw * fx + cyaw * fy
        rx, ry = px - ee[0], py - ee[1]
        torque = rx * fy - ry * fx  # N mm about z through the pad centre
        k = g.shear_stiffness_n_per_mm
        self.shear = (fu / k, fv / k, torque / g.rot_stiffness_nmm_per_rad)
        self.force_n = math.hypot(fx, fy)
        cap_f = g.friction * 2.0 * self.grip_n
        cap_t = cap_f * g.torque_radius_mm
        return max(math.hypot(fu, fv) / cap_f, abs(torque) / cap_t)

    def incipient_slip(self, load: float, rng: np.random.Generator) -> None:
        """Edge micro-slips past 60 % of the friction limit (events, no visible pose change)."""
        self.micro *= 0.97
        if load > 0.6 and rng.random() < min((load - 0.6) * 0.6, 0.4):
            self.micro += float(rng.normal(0.0, 0.04))

    def state(self) -> Tick:
        du, dv, dth = self.shear
        return Tick(
            self.ee, self.in_hand, (du + self.osc.q, dv, dth), self.micro, self.grip_n, self.force_n
        )

    @staticmethod
    def approach(cur: float, goal: float, gain: float, limit: float) -> float:
        """Proportional step towards ``goal`` clipped to ``limit``."""
        return max(-limit, min(limit, gain * (goal - cur)))

    def press_action(self, action: np.ndarray) -> np.ndarray:
        """The part of an EE-frame ``action`` (dx, dy, dz, dyaw) that presses along
        ``press_axis`` (the same units, EE frame, no dyaw)."""
        if self.press_axis is None:
            raise SimError(f"task {self.name!r} defines no press direction for a late press")
        yaw = self.ee[3]
        wx, wy = rot(yaw, float(action[0]), float(action[1]))
        n = np.asarray(self.press_axis, np.float64)
        along = float(np.dot([wx, wy, float(action[2])], n))
        px, py = rot(-yaw, along * n[0], along * n[1])
        return np.array([px, py, along * n[2], 0.0])

    def ee_action(
        self,
        target: tuple[float, float, float, float],
        *,
        gain: float,
        lim_mm: float,
        lim_rad: float,
    ) -> np.ndarray:
        """Action (EE frame) moving the EE towards world ``target`` (x, y, z mm, yaw rad)."""
        x, y, z, yaw = self.ee
        dx = self.approach(x, target[0], gain, 1e9)
        dy = self.approach(y, target[1], gain, 1e9)
        n = math.hypot(dx, dy)
        if n > lim_mm:
            dx, dy = dx * lim_mm / n, dy * lim_mm / n
        dz = self.approach(z, target[2], gain, lim_mm)
        dyaw = self.approach(0.0, wrap(target[3] - yaw), gain, lim_rad)
        lx, ly = rot(-yaw, dx, dy)
        return np.array([lx, ly, dz, dyaw])
