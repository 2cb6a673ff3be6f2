"""Board wiping: press a felt eraser, held at a random in-hand pose, back and forth on a line.

The whiteboard is a wall (normal -x). The felt face (50 x 30 mm, 3.5 mm thick, 2 N/mm)
compresses; ink wears off by Archard's law (pressure x sliding distance): a point of the line
is wiped once the face passes over it have pressed it with 7 N in total (a forward and a back
stroke at 3.5 N or more; too little force leaves the mark). An in-hand offset along the finger
that is not corrected changes the felt's compression (force) by the same millimetres; an
uncorrected in-hand tilt crushes the felt at one edge until the block's hard edge drags on the
board (the arm yields: the felt's share of the force, which wipes, drops; friction jumps).
Friction and edge loading put a torque on the grasp, whose sign follows the stroke direction,
so on one of the two strokes the edge load adds to the friction torque, whatever the tilt's
sign: past 60 % of its friction limit the grasp micro-slips (event bursts, no visible pose
change), past 100 % it slips (the imprint rotates; kinetic friction is lower, so a slip tends
to run on), past 3 deg the grasp is lost.
Success: >= 90 % of the line wiped without the eraser slipping in the grasp.

The ink thins as it wears (revision 2): a point of the line is drawn with the ink's share of
its colour that is left, 1 - dose / 7 N, in steps of a quarter (ink fades in proportion to the
wear that removes it, as a marker line does under a dry eraser). A forward stroke at the 5 N
target leaves a half-faded track behind the felt, so the wrist camera shows which stroke is
under way. Revision 1 drew every point unchanged until it was wiped, so a forward and a back
stroke at the same place looked alike.
"""

from __future__ import annotations

import itertools
import math
from typing import TYPE_CHECKING

import numpy as np

from mitas_data.sim.tasks.base import Polygon, Task, Tick, rot, wrap

if TYPE_CHECKING:
    import trimesh

FACE_X_MM = 48.0  # felt face along the object axis
FACE_W_MM = 50.0
FACE_H_MM = 30.0
FELT_N_PER_MM = 2.0  # whole face, uniform compression
WIPE_DOSE_N = 7.0  # a point is wiped after face passes totalling 7 N (Archard wear dose)
FELT_MM = 3.5  # felt thickness: beyond this the block's hard edge meets the board
HARD_FRICTION = 0.5  # plastic edge on the board
KINETIC_RATIO = 0.7  # kinetic / static friction of the grasp
BOARD_FRICTION = 0.3
LINE_LEN_MM = 120.0
LINE_BINS = 240
SLIP_OUT_RAD = math.radians(3.0)  # gross slip beyond this loses the grasp
SUCCESS_COVERAGE = 0.9
BOARD_X_MM = 450.0
TARGET_FORCE_N = 5.0
SWEEP_MM = 4.0  # expert's stroke speed per control step (60 mm/s)
INK_LEVELS = 4  # the ink left is drawn in quarters (full, 3/4, 1/2, 1/4; wiped: not drawn)
INK_RGB = (30, 60, 160)
BOARD_RGB = (235, 235, 232)
STICK_SLIP_MM_S = 53.0  # stick-slip: kicks of sd 2 F min(v / 53 mm/s, 2) mm/s per tick (F in N)


def _contact(c0: float, a: float) -> tuple[float, float]:
    """Felt contact for centre compression ``c0`` mm and face slope ``a`` (compression = c0 - a s).

    Returns (force N, moment N mm about the face centre, along the face).
    """
    h = FACE_W_MM / 2
    kp = FELT_N_PER_MM / FACE_W_MM
    if abs(a) < 1e-9:
        lo, hi = (-h, h) if c0 > 0 else (0.0, 0.0)
    else:
        edge = c0 / a
        lo, hi = (-h, min(h, edge)) if a > 0 else (max(-h, edge), h)
        if hi <= lo:
            return 0.0, 0.0
    f = kp * ((c0 * hi - a * hi * hi / 2) - (c0 * lo - a * lo * lo / 2))
    m = kp * ((c0 * hi * hi / 2 - a * hi**3 / 3) - (c0 * lo * lo / 2 - a * lo**3 / 3))
    return f, m


class Wiping(Task):
    name = "wiping"
    description = (
        "wipe a marked line back and forth with an eraser held at a random in-hand offset and "
        "tilt; keep the force in band, slip shows in the events first"
    )
    max_steps = 150
    #: 1: the ink drawn unchanged until wiped (until 2026-12-24); 2: the ink fades as it wears
    revision = 2

    def mesh(self) -> trimesh.Trimesh:
        from mitas_data.sim.meshes import eraser_mesh  # trimesh loads on first use

        return eraser_mesh()

    def outline(self) -> list[np.ndarray]:
        handle = np.array([[-12.0, -6.0], [22.0, -6.0], [22.0, 6.0], [-12.0, 6.0]])
        block = np.array([[22.0, -25.0], [FACE_X_MM, -25.0], [FACE_X_MM, 25.0], [22.0, 25.0]])
        return [handle, block]

    def reset(self, rng: np.random.Generator, in_hand: tuple[float, float, float] | None) -> None:
        self.line = (BOARD_X_MM, float(rng.uniform(-40, -10)), float(rng.uniform(140, 200)))
        if in_hand is None:
            tilt = math.radians(float(rng.uniform(3, 12))) * (1 if rng.random() < 0.5 else -1)
            in_hand = (float(rng.uniform(-3, 3)), float(rng.uniform(-0.5, 0.5)), tilt)
        self.in_hand = self.in_hand0 = in_hand
        self.shear, self.micro, self.force_n = (0.0, 0.0, 0.0), 0.0, 0.0
        self.osc.q = self.osc.v = 0.0
        self._dose = np.zeros(LINE_BINS)  # accumulated pressure x sliding distance, N
        self._wear: list[tuple[float, float, float, float, float]] = []  # ticks not yet in _dose
        self._polys_key: bytes | None = None
        self._polys: list[Polygon] = []
        self._bin_y = self.line[1] + (np.arange(LINE_BINS) + 0.5) * LINE_LEN_MM / LINE_BINS
        self._face_y = math.nan
        self.slipped_out = False
        self.max_force = 0.0
        self.slip_rad = 0.0
        self._sliding = False
        yaw = float(rng.uniform(-0.12, 0.12))
        fx, fy = self._face_offset(yaw, self.nominal_in_hand)  # says nothing of the grasp
        self.ee = (
            BOARD_X_MM - float(rng.uniform(50, 90)) - fx,
            self.line[1] + float(rng.uniform(-30, 10)) - fy,
            self.line[2] + float(rng.uniform(-15, 15)),
            yaw,
        )
        self._expert_phase = "approach"
        self._press_steps = 0

    @staticmethod
    def _face_offset(yaw: float, ih: tuple[float, float, float]) -> tuple[float, float]:
        u, v, th = ih
        return rot(yaw, u + FACE_X_MM * math.cos(th), v + FACE_X_MM * math.sin(th))

    def tick(self, cmd: tuple[float, float, float, float], rng: np.random.Generator) -> Tick:
        prev_y = self.ee[1]
        ox, oy, oyaw = self.object_pose(cmd)
        cx, cy = ox + FACE_X_MM * math.cos(oyaw), oy + FACE_X_MM * math.sin(oyaw)
        c0 = cx - BOARD_X_MM
        a = math.sin(oyaw)  # compression(s) = c0 - s sin(yaw) along the face
        # the felt is far softer than the arm, so the EE tracks its command, until the felt is
        # crushed and the block's hard edge meets the board: then the arm yields
        edge = c0 + FACE_W_MM / 2 * abs(a)
        hard = k_hard = 0.0
        if edge > FELT_MM:
            hard = edge - FELT_MM
            k_hard = self.grasp.robot_stiffness_n_per_mm * hard
            c0 -= hard
            cmd = (cmd[0] - hard, cmd[1], cmd[2], cmd[3])
            cx -= hard
        self.ee = cmd
        f, m = _contact(c0, a) if c0 + FACE_W_MM / 2 * abs(a) > 0 else (0.0, 0.0)
        fx = fy = 0.0
        px, py = cx, cy
        if f > 0:
            s_edge = -math.copysign(FACE_W_MM / 2, a) if k_hard else 0.0
            s_c = (m + k_hard * s_edge) / (f + k_hard)  # centroid along the face
            px, py = cx - s_c * math.sin(oyaw), cy + s_c * math.cos(oyaw)
            vy = (cmd[1] - prev_y) / self.dt_s
            fx = -(f + k_hard)
            if abs(vy) > 1.0:
                fric = BOARD_FRICTION * f + HARD_FRICTION * k_hard
                fy = -fric * math.copysign(1.0, vy)
                scale = min(abs(vy) / STICK_SLIP_MM_S, 2.0)
                self.osc.kick(float(rng.normal(0.0, 2.0 * f)) * scale)
            dy = abs(cy - self._face_y)
            if abs(cmd[2] - self.line[2]) < FACE_H_MM / 2 - 3.0 and dy > 0:
                # Archard wear: ink removed ~ pressure x sliding distance, per point of the line
                self._wear.append((cy, max(math.cos(oyaw), 0.5), c0, a, dy))
        self._face_y = cy
        if self.force_n == 0.0 and f > 0:
            self.osc.kick(-80.0)  # touch-down
        load = self.apply_load(fx, fy, px, py)
        self.max_force = max(self.max_force, f + k_hard)
        # gross rotational slip; once sliding, kinetic friction (70 % of static) must hold it
        limit = KINETIC_RATIO if self._sliding else 1.0
        self._sliding = load > limit
        if self._sliding:
            du, dv, dth = self.shear
            excess = dth * (1.0 - 0.95 * limit / load)
            u, v, th = self.in_hand
            self.in_hand = (u, v, th + excess)
            self.shear = (du, dv, dth - excess)
            self.slip_rad = abs(wrap(self.in_hand[2] - self.in_hand0[2]))
            self.osc.kick(float(rng.normal(0.0, 300.0)))
            self.micro += float(rng.normal(0.0, 0.08))
            if self.slip_rad > SLIP_OUT_RAD:
                self.slipped_out = True
        self.incipient_slip(load, rng)
        self.osc.step()
        return self.state()

    @property
    def dose(self) -> np.ndarray:
        """Wear dose (N) per bin of the line: the felt's pressure integrated over its sliding."""
        if self._wear:  # the ticks since the last read, at once (same sums, in tick order)
            cy, cos, c0, a, dy = (np.array(c)[:, None] for c in zip(*self._wear, strict=True))
            sf = (self._bin_y[None] - cy) / cos
            comp = np.clip(c0 - a * sf, 0.0, FELT_MM) * (np.abs(sf) <= FACE_W_MM / 2)
            wear = (FELT_N_PER_MM / FACE_W_MM) * comp * dy
            self._dose = np.add.accumulate(np.vstack([self._dose[None], wear]), axis=0)[-1]
            self._wear.clear()
        return self._dose

    @property
    def wiped(self) -> np.ndarray:
        """Which bins of the line are wiped (a dose of WIPE_DOSE_N or more)."""
        return self.dose >= WIPE_DOSE_N

    def coverage(self) -> float:
        return float(self.wiped.mean())

    def success(self) -> bool:
        return not self.slipped_out and self.coverage() >= SUCCESS_COVERAGE

    def metrics(self) -> dict[str, str]:
        return {
            "coverage": f"{self.coverage():.3f}",
            "max_force_n": f"{self.max_force:.2f}",
            "in_hand_slip_deg": f"{math.degrees(self.slip_rad):.2f}",
            "slipped_out": "true" if self.slipped_out else "false",
            "in_hand_u_mm": f"{self.in_hand0[0]:.3f}",
            "in_hand_tilt_deg": f"{math.degrees(self.in_hand0[2]):.3f}",
        }

    def ink_left(self) -> np.ndarray:
        """The ink left per bin of the line as drawn, in quarters: INK_LEVELS (full), 0 (wiped)."""
        dose = self.dose
        left = np.ceil(INK_LEVELS * (1.0 - np.minimum(dose / WIPE_DOSE_N, 1.0)) - 1e-9)
        return np.where(dose >= WIPE_DOSE_N, 0, np.clip(left, 1, INK_LEVELS)).astype(np.int8)

    def polygons(self) -> list[Polygon]:
        ink = self.ink_left()
        key = ink.tobytes()
        if self._polys_key != key:  # the board changes only where ink wears off
            self._polys = self._scene(ink)
            self._polys_key = key
        return self._polys

    def _scene(self, ink: np.ndarray) -> list[Polygon]:
        x, y0, z = self.line
        board = np.array(
            [
                [x + 1, y0 - 60, z - 70],
                [x + 1, y0 + 180, z - 70],
                [x + 1, y0 + 180, z + 70],
                [x + 1, y0 - 60, z + 70],
            ],
            float,
        )
        inner = board.copy()
        inner[:, 0] = x + 0.5
        inner[:, 1] += np.array([4, -4, -4, 4])
        inner[:, 2] += np.array([4, 4, -4, -4])
        polys: list[Polygon] = [(board, (160, 160, 165)), (inner, BOARD_RGB)]
        edges = np.flatnonzero(np.diff(np.r_[-1, ink, -1]))  # runs of one ink level
        step = LINE_LEN_MM / LINE_BINS
        for b0, b1 in itertools.pairwise(edges):
            if ink[b0] == 0:  # wiped: the board shows
                continue
            ya, yb = y0 + b0 * step, y0 + b1 * step
            seg = np.array([[x, ya, z - 3], [x, yb, z - 3], [x, yb, z + 3], [x, ya, z + 3]])
            q = float(ink[b0]) / INK_LEVELS
            rgb = tuple(round(q * i + (1 - q) * b) for i, b in zip(INK_RGB, BOARD_RGB, strict=True))
            polys.append((seg, (rgb[0], rgb[1], rgb[2])))
        return polys

    # --- privileged expert ---------------------------------------------------------------------
    def expert(self, rng: np.random.Generator, *, know_in_hand: bool) -> np.ndarray:
        ih = self.in_hand if know_in_hand else (0.0, 0.0, 0.0)
        x, y0, z = self.line
        yaw_goal = -ih[2]
        fx, fy = self._face_offset(yaw_goal, ih)
        # centre compression giving the target force, the grasp's elastic give included
        comp = TARGET_FORCE_N / FELT_N_PER_MM
        comp += TARGET_FORCE_N / self.grasp.shear_stiffness_n_per_mm
        press_x = x + comp - fx
        phase = self._expert_phase
        if phase == "approach":
            goal = (x - 8.0 - fx, y0 - FACE_W_MM / 2 - 6.0 - fy, z, yaw_goal)
            a = self.ee_action(goal, gain=0.6, lim_mm=9.0, lim_rad=0.09)
            if (
                max(abs(goal[0] - self.ee[0]), abs(goal[1] - self.ee[1]), abs(goal[2] - self.ee[2]))
                < 0.5
                and abs(wrap(goal[3] - self.ee[3])) < 0.01
            ):
                self._expert_phase = "press"
            return a
        if phase == "press":
            goal = (press_x, y0 - FACE_W_MM / 2 - 6.0 - fy, z, yaw_goal)
            a = self.ee_action(goal, gain=0.7, lim_mm=1.5, lim_rad=0.02)
            self._press_steps += 1
            if abs(goal[0] - self.ee[0]) < 0.1 or self._press_steps > 8:
                self._expert_phase = "sweep"
            return a
        if phase == "sweep":  # forward stroke
            end = y0 + LINE_LEN_MM + FACE_W_MM / 2 + 6.0 - fy
            goal = (press_x, min(self.ee[1] + SWEEP_MM, end), z, yaw_goal)
            if self.ee[1] >= end - 0.1:
                self._expert_phase = "sweep_back"
            return self.ee_action(goal, gain=1.0, lim_mm=SWEEP_MM, lim_rad=0.02)
        if phase == "sweep_back":  # and back: the friction torque on the grasp reverses
            start = y0 - FACE_W_MM / 2 - 6.0 - fy
            goal = (press_x, max(self.ee[1] - SWEEP_MM, start), z, yaw_goal)
            if self.ee[1] <= start + 0.1:
                self._expert_phase = "retract"
            return self.ee_action(goal, gain=1.0, lim_mm=SWEEP_MM, lim_rad=0.02)
        goal = (x - 30.0 - fx, self.ee[1], z, self.ee[3])
        return self.ee_action(goal, gain=0.6, lim_mm=6.0, lim_rad=0.02)
