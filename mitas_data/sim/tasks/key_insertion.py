"""Key in lock: align a key whose in-hand pose only GelSight sees with a lock the camera sees.

The lock sits in a wall (normal -x) with a horizontal keyway, 0.25 mm clearance per side and a
0.4 mm entry chamfer. Arriving outside the chamfer catches the rim (force rises, no progress, an
impact burst in the events); five spring pins click as the bitting slides past them. Success: tip
depth >= 12 mm with the key's yaw error < 2 deg.

The keyway walls are rigid: a blade d mm in turns at most atan(0.25 / d) in it (1.19 deg at the
success depth). A commanded yaw beyond that twists the gel (the grasp's rotational stiffness,
4,000 N mm/rad), and the couple of wall forces that holds the twist rubs against the push: a
twisted blade jams, harder the shallower it is. Past the grasp's torsional friction limit (102 N mm
at 20 N grip: 1.47 deg of twist) the key turns in the fingers; the in-hand yaw changes and GelSight
casts the new grasp (``metrics()["in_hand_slip_deg"]``). See ``KeyInsertion._wall_twist``.

Until 2026-12-24 the walls were soft (10 N per mm of blade-wall interference) and the key followed
the arm's yaw through them: a blade 12 mm in could sit 5 deg off, 0.8 mm inside the steel, and the
success check read that yaw. Changed because steel does not give 0.8 mm: in a real lock the grasp is
the compliant part. Measured with the change on the same 50 resets (seed 777000), the committed
checkpoints of docs/evidence/key_insertion-push1600-warm, trained on demos of the soft walls: V 4 ->
6/50, V+G 39 -> 42/50, V+G+E 29 -> 40/50; the expert 100/100 on resets 0-99 either way, and run
blind (the nominal grasp) 18 -> 15/200 on resets 100-299.

The wall is tiled (25 mm tiles, grout lines fixed in the world, not to the lock). A flat,
featureless wall would make the wrist camera's yaw nearly unobservable: a pan of the camera moves
the lock in the image almost exactly as a sideways shift does, and the policy is given no robot
state (paper, Sec. III). Real walls, doors and cabinets have edges and texture whose perspective
gives the yaw away. Measured (the tiny wrist stem trained by direct regression on 2,000 rendered
frames along expert paths, 300 held out): EE yaw read to 2.99 deg rms (R^2 0.81) on the flat wall,
1.21 deg (R^2 0.97) on the tiled one. The grasp stays invisible to the camera either way.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from mitas_data.errors import SimError
from mitas_data.sim.tasks.base import Polygon, Task, Tick, rot, wrap

if TYPE_CHECKING:
    import trimesh

TIP_MM = 28.0  # tip along the key axis, from the key origin (shoulder)
CLEARANCE_MM = 0.25  # per side, lateral and vertical
CHAMFER_MM = 0.4
ENTRY_YAW_RAD = math.radians(5.0)
SUCCESS_DEPTH_MM = 12.0
SUCCESS_YAW_RAD = math.radians(2.0)
SLIDE_FRICTION = 0.5
PIN_FORCE_N = 0.35  # spring pins' sliding resistance
PIN_DEPTHS_MM = (2.5, 5.5, 8.5, 11.5, 14.5)
PIN_KICK_MM_S = 110.0
WALL_X_MM = 450.0
EXPERT_STYLES = ("steady", "feedback", "scripted")  # see KeyInsertion.expert_style
TILE_MM = 25.0  # wall tile pitch; grout lines 1.6 mm wide
GROUT_MM = 1.6
_WALL_GROUT_RGB = (120, 116, 108)


def _circle(cx: float, cy: float, cz: float, r: float, n: int = 28) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([np.full(n, cx), cy + r * np.cos(a), cz + r * np.sin(a)], axis=1)


def _rect(x: float, y0: float, y1: float, z0: float, z1: float) -> np.ndarray:
    return np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]], float)


def _wall_tiles() -> list[Polygon]:
    """Grout lines of the tiled wall (world frame, just in front of the wall plane)."""
    x, g = WALL_X_MM - 0.05, GROUT_MM / 2
    rows = [
        (_rect(x, -260.0, 260.0, zz - g, zz + g), _WALL_GROUT_RGB)
        for zz in np.arange(0.0, 400.0, TILE_MM)
    ]
    cols = [
        (_rect(x, yy - g, yy + g, 0.0, 400.0), _WALL_GROUT_RGB)
        for yy in np.arange(-250.0, 251.0, TILE_MM)
    ]
    return rows + cols


class KeyInsertion(Task):
    name = "key_insertion"
    nominal_in_hand = (4.0, 0.0, 0.0)  # centre of the reset distribution
    description = (
        "insert a key into a lock; in-hand offset/yaw seen only by GelSight, rim catches and "
        "pin clicks in the events"
    )
    max_steps = 150
    #: 1: soft keyway walls (until 2026-12-24); 2: rigid walls, gel twist and slip in the grasp
    revision = 2

    def mesh(self) -> trimesh.Trimesh:
        from mitas_data.sim.meshes import key_mesh  # trimesh loads on first use

        return key_mesh()

    def outline(self) -> list[np.ndarray]:
        a = np.linspace(0, 2 * np.pi, 20, endpoint=False)
        bow = np.stack([-9.0 + 9.0 * np.cos(a), 9.0 * np.sin(a)], axis=1)
        blade = np.array(
            [[0.0, -3.5], [TIP_MM, -3.5], [TIP_MM + 1.0, 0.0], [TIP_MM, 3.5], [0.0, 3.5]]
        )
        return [bow, blade]

    def reset(self, rng: np.random.Generator, in_hand: tuple[float, float, float] | None) -> None:
        self.lock = (WALL_X_MM, float(rng.uniform(-30, 30)), float(rng.uniform(150, 200)))
        if in_hand is None:
            in_hand = (
                4.0 + float(rng.uniform(-3, 3)),
                float(rng.uniform(-1.0, 1.0)),
                math.radians(float(rng.uniform(-12, 12))),
            )
        self.in_hand = self.in_hand0 = in_hand
        self.shear, self.micro, self.force_n = (0.0, 0.0, 0.0), 0.0, 0.0
        self.osc.q = self.osc.v = 0.0
        self.mode = "free"  # free | caught | inserted
        self.depth = 0.0
        self.twist = 0.0  # gel twist against the keyway walls, rad (see _wall_twist)
        self.catches = 0
        self.max_depth = 0.0
        self.slipped_out = False
        # start: tip 60-100 mm before the wall, offset from the lock (placed for the nominal
        # grasp, so the start pose says nothing about the in-hand pose)
        yaw = float(rng.uniform(-0.15, 0.15))
        tx, ty = self._tip_offset(yaw, self.nominal_in_hand)
        gap = float(rng.uniform(60, 100))
        self.ee = (
            WALL_X_MM - gap - tx,
            self.lock[1] + float(rng.uniform(-25, 25)) - ty,
            self.lock[2] + float(rng.uniform(-15, 15)),
            yaw,
        )
        self._polys_lock: tuple[float, float, float] | None = None
        self._polys: list[Polygon] = []
        self._expert_phase = "align"
        self._aim = (0.0, 0.0, 0.0)
        self._attempt = 0
        self._retreat_to = 0.0
        self._stall = 0
        self._last_depth = 0.0

    # --- kinematics ----------------------------------------------------------------------------
    @staticmethod
    def _tip_offset(yaw: float, ih: tuple[float, float, float]) -> tuple[float, float]:
        u, v, th = ih
        return rot(yaw, u + TIP_MM * math.cos(th), v + TIP_MM * math.sin(th))

    def errors(self, ee: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
        """Rigid-tip depth, lateral, vertical (mm) and yaw (rad) errors w.r.t. the keyway."""
        tx, ty = self._tip_offset(ee[3], self.in_hand)
        return (
            ee[0] + tx - self.lock[0],
            ee[1] + ty - self.lock[1],
            ee[2] - self.lock[2],
            wrap(ee[3] + self.in_hand[2]),
        )

    def tick(self, cmd: tuple[float, float, float, float], rng: np.random.Generator) -> Tick:
        g = self.grasp
        k_eff = 1.0 / (1.0 / g.robot_stiffness_n_per_mm + 1.0 / g.shear_stiffness_n_per_mm)
        d_cmd, ey, ez, eyaw = self.errors(cmd)
        fx = fy = fz = 0.0
        bind_torque = 0.0
        self.twist = 0.0
        entry = CLEARANCE_MM + CHAMFER_MM
        aligned = abs(ey) <= entry and abs(ez) <= entry and abs(eyaw) <= ENTRY_YAW_RAD
        if self.mode == "free" and d_cmd > 0.0:
            speed = max(d_cmd, 0.0) / self.dt_s
            self.osc.kick(-min(6.0 * speed, 400.0) - 60.0)  # impact
            if aligned:
                self.mode, self.depth = "inserted", 0.0
            else:
                self.mode = "caught"
                self.catches += 1
        if self.mode == "caught":
            if d_cmd <= 0.0:
                self.mode = "free"
            elif aligned:
                self.mode, self.depth = "inserted", 0.0
                self.osc.kick(-150.0)  # drops into the keyway: a click
            else:
                fx = k_eff * d_cmd  # the rim stops the tip
                vy = cmd[1] - self.ee[1]
                fy = -SLIDE_FRICTION * fx * (1.0 if vy > 0 else -1.0) if abs(vy) > 1e-6 else 0.0
        if self.mode == "inserted":
            lat = max(abs(ey) - CLEARANCE_MM, 0.0)
            ver = max(abs(ez) - CLEARANCE_MM, 0.0)
            fy = -k_eff * lat * math.copysign(1.0, ey)
            fz = -k_eff * ver * math.copysign(1.0, ez)
            reach = min(max(self.depth, 0.0), TIP_MM)
            bind, twist = self._wall_twist(eyaw, reach)
            resist = PIN_FORCE_N + SLIDE_FRICTION * (bind + abs(fy) + abs(fz))
            prev = self.depth
            if d_cmd >= prev:
                new = max(prev, d_cmd - resist / k_eff)
            else:
                new = min(prev, d_cmd + resist / k_eff)
            fx = k_eff * (d_cmd - new)
            bind_torque = twist * g.rot_stiffness_nmm_per_rad
            for p in PIN_DEPTHS_MM:
                if (prev < p <= new) or (new < p <= prev):
                    self.osc.kick(PIN_KICK_MM_S * (1.0 if new > prev else -1.0))
            if new > prev:  # sliding friction excites the finger mode
                self.osc.kick(float(rng.normal(0.0, 6.0)))
            self.depth = new
            self.max_depth = max(self.max_depth, new)
            if new <= 0.0 and d_cmd <= 0.0:
                self.mode, self.depth = "free", 0.0
            self.twist = twist
        # the wall's force on the object is (-fx, fy, fz) at the tip; the arm yields along it
        kr = g.robot_stiffness_n_per_mm
        self.ee = (cmd[0] - fx / kr, cmd[1] + fy / kr, cmd[2] + fz / kr, cmd[3])
        tx, ty = self._tip_offset(self.ee[3], self.in_hand)
        load = self.apply_load(-fx, fy, self.ee[0] + tx, self.ee[1] + ty)
        if bind_torque:
            du, dv, dth = self.shear
            self.shear = (du, dv, dth + bind_torque / g.rot_stiffness_nmm_per_rad)
        self.incipient_slip(load, rng)
        self.osc.step()
        return self.state()

    def _wall_twist(self, eyaw: float, reach: float) -> tuple[float, float]:
        """The keyway walls' hold on a blade ``reach`` mm deep whose commanded yaw error is
        ``eyaw`` rad: (wall normal force N, gel twist rad).

        The walls are rigid: the blade turns at most ``atan(CLEARANCE_MM / reach)`` in the
        keyway. A commanded yaw beyond that twists the gel (the grasp's rotational stiffness)
        until its torque reaches the grasp's torsional friction limit; past it the key turns in
        the fingers (gross slip: ``in_hand`` yaw changes, GelSight sees the new pose). The torque
        is held by a couple of wall forces ``reach / 2`` apart, whose friction resists the push.
        """
        g = self.grasp
        limit = math.atan2(CLEARANCE_MM, reach)
        excess = abs(eyaw) - limit
        if excess <= 0.0 or reach <= 0.0:  # at the mouth the walls hold nothing
            return 0.0, 0.0
        sign = math.copysign(1.0, eyaw)
        cap = g.friction * 2.0 * self.grip_n * g.torque_radius_mm / g.rot_stiffness_nmm_per_rad
        if excess > cap:  # the key turns in the fingers
            u, v, th = self.in_hand
            self.in_hand = (u, v, th - sign * (excess - cap))
            excess = cap
        torque = g.rot_stiffness_nmm_per_rad * excess
        return torque / (0.5 * reach), -sign * excess

    def key_yaw_error(self) -> float:
        """The key's yaw error w.r.t. the keyway, rad: the arm's and grasp's, less the gel's
        twist against the keyway walls."""
        return wrap(self.errors(self.ee)[3] + self.twist)

    # --- outcome -------------------------------------------------------------------------------
    def success(self) -> bool:
        return (
            self.mode == "inserted"
            and self.depth >= SUCCESS_DEPTH_MM
            and abs(self.key_yaw_error()) < SUCCESS_YAW_RAD
        )

    def metrics(self) -> dict[str, str]:
        return {
            "inserted_depth_mm": f"{self.depth:.2f}",
            "max_depth_mm": f"{self.max_depth:.2f}",
            "yaw_error_deg": f"{math.degrees(self.key_yaw_error()):.2f}",
            "rim_catches": str(self.catches),
            "in_hand_u_mm": f"{self.in_hand0[0]:.3f}",
            "in_hand_v_mm": f"{self.in_hand0[1]:.3f}",
            "in_hand_yaw_deg": f"{math.degrees(self.in_hand0[2]):.3f}",
            "in_hand_slip_deg": f"{math.degrees(self.in_hand[2] - self.in_hand0[2]):.3f}",
        }

    def polygons(self) -> list[Polygon]:
        if self._polys_lock != self.lock:  # static scene: built once per reset
            self._polys = self._scene()
            self._polys_lock = self.lock
        return self._polys

    def _scene(self) -> list[Polygon]:
        x, y, z = self.lock
        return [
            *_wall_tiles(),
            (_rect(x, y - 22, y + 22, z - 35, z + 30), (150, 150, 158)),  # escutcheon plate
            (_circle(x - 2.0, y, z, 11.0), (190, 160, 70)),  # brass cylinder face
            (_circle(x - 2.2, y, z, 8.0), (170, 140, 60)),
            (_rect(x - 2.4, y - 3.9, y + 3.9, z - 1.25, z + 1.25), (25, 22, 20)),  # keyway
            (_circle(x - 0.5, y, z - 25, 2.5, 10), (90, 90, 95)),  # screw
            (_circle(x - 0.5, y, z + 22, 2.5, 10), (90, 90, 95)),
        ]

    # --- privileged expert ---------------------------------------------------------------------
    #: Which privileged expert demonstrates the task:
    #: ``"steady"`` (default): the memoryless state-feedback law of ``_expert_feedback`` without
    #: its alignment gate: within 10 mm of the wall it advances 0.7 mm per step whatever the
    #: alignment (the 0.4 mm chamfer and the rim do the rest) and backs off only when the rim has
    #: caught the tip, which touch senses. Near the wall its advance does not depend on a
    #: sub-millimetre quantity a camera cannot read, so a policy can copy it. Measured (the law run
    #: with a perception error, 60 resets each; examples/expert_gate.py): with a 0.5 mm / 2 deg
    #: bias and 0.3 mm / 1 deg jitter in its reading of the keyway and grasp, 37 % success against
    #: 0 % for the gated law (which waits in front of the wall for an alignment it never reads),
    #: and 75 % with the firmer push in the keyway (``expert_push_mm`` 2.0 instead of 0.7: a push
    #: of up to 1.78 N pushes a blade through at 12 mm with up to 1.47 deg of yaw error, the walls'
    #: 1.19 deg plus the gel's twist, where 0.7 mm stalls from 1.26 deg); with the exact state
    #: 100 %, no rim catch, 34 steps (61 at 0.7 mm). Run blind (the nominal grasp) 7.5 % (200
    #: resets). Figures of task revision 2 (rigid keyway walls); under revision 1: 45 %, 78 %,
    #: 2.5 deg, 1.45 deg and 10 %.
    #: ``"feedback"``: the same law with the gate: hold in front of the wall until aligned to
    #: 0.15-0.3 mm and 0.5-1 deg. Measured (200 resets, push 0.7): 100 %, 0 rim catches, 61 steps;
    #: run blind (the nominal grasp, all a camera can know) 5 %. A 2×256 MLP cloned from 200 of
    #: its demos on ideal features reaches 100/100 with the exact grasp and 82/100 with a 1° /
    #: 0.15 mm grasp-read error. Policies cloned from it by `mitas train` hover in front of the
    #: wall: 25 of the 33 failures of docs/evidence/key_insertion-paced's V+G+E never enter the
    #: keyway (the 9 traced wait 5-12 mm before the wall, 1-7 mm off, until the time limit).
    #: ``"scripted"``: the earlier expert with hidden phases (align / insert / back off, random
    #: re-aims per attempt): 100 % success itself, but the same observation maps to different
    #: actions by phase, and the same MLP clones it only to 62/100 even with the exact grasp.
    expert_style = "steady"
    press_axis = (1.0, 0.0, 0.0)  # into the wall, along the keyway
    #: The feedback experts' advance per step with the blade in the keyway, mm (the arm's
    #: impedance turns it into the push: 0.89 N per mm of command beyond the pose it reached).
    expert_push_mm = 2.0

    def expert_metadata(self) -> dict[str, str]:
        return {"expert_style": self.expert_style, "expert_push_mm": f"{self.expert_push_mm:g}"}

    def configure_expert(self, *, style: str | None = None, push_mm: float | None = None) -> None:
        if style is not None:
            if style not in EXPERT_STYLES:
                raise SimError(
                    f"unknown key_insertion expert {style!r}",
                    hint=f"choose one of: {', '.join(EXPERT_STYLES)}",
                )
            self.expert_style = style
        if push_mm is not None:
            if not (math.isfinite(push_mm) and 0.0 < push_mm <= 9.0):
                raise SimError(f"expert push must be in (0, 9] mm per step, got {push_mm}")
            self.expert_push_mm = push_mm

    def expert(self, rng: np.random.Generator, *, know_in_hand: bool) -> np.ndarray:
        if self.expert_style in ("steady", "feedback"):
            return self._expert_feedback(
                know_in_hand=know_in_hand, gate=self.expert_style == "feedback"
            )
        ih = self.in_hand if know_in_hand else (4.0, 0.0, 0.0)
        lx, ly, lz = self.lock
        yaw_goal = -ih[2] + self._aim[2]
        tx, ty = self._tip_offset(yaw_goal, ih)
        lateral = ly + self._aim[0] - ty
        height = lz + self._aim[1]
        phase = self._expert_phase
        if phase == "align":
            if self._attempt == 0 and self._aim == (0.0, 0.0, 0.0):
                self._new_aim(rng, first=True)
            goal = (lx - 10.0 - tx, lateral, height, yaw_goal)
            a = self.ee_action(goal, gain=0.6, lim_mm=9.0, lim_rad=0.09)
            err = np.abs([goal[0] - self.ee[0], goal[1] - self.ee[1], goal[2] - self.ee[2]])
            if err.max() < 0.12 and abs(wrap(goal[3] - self.ee[3])) < math.radians(0.3):
                self._expert_phase = "insert"
            return a
        if phase == "insert":
            goal = (self.ee[0] + 0.7, lateral, height, yaw_goal)
            a = self.ee_action(goal, gain=1.0, lim_mm=0.9, lim_rad=0.02)
            # progress: deeper than a step ago (a bound blade stops short of the success depth)
            progress = self.mode == "inserted" and self.depth > self._last_depth + 0.05
            self._last_depth = self.depth
            self._stall = 0 if (progress or self.mode == "free") else self._stall + 1
            if self.mode == "caught" or self._stall > 4:
                self._expert_phase = "back_off"
                self._retreat_to = self.ee[0] - 4.0 - max(self.depth, 0.0)
            return a
        # back off, then re-align with a fresh (better) aim
        goal = (self._retreat_to, self.ee[1], self.ee[2], self.ee[3])
        a = self.ee_action(goal, gain=0.8, lim_mm=2.0, lim_rad=0.02)
        if self.ee[0] <= self._retreat_to + 0.2:
            self._attempt += 1
            self._new_aim(rng, first=False)
            self._expert_phase = "align"
            self._stall = 0
        return a

    def _new_aim(self, rng: np.random.Generator, *, first: bool) -> None:
        """The expert's aiming error: a human-like first try, then a careful correction."""
        s_mm, s_rad = (0.35, math.radians(0.6)) if first else (0.12, math.radians(0.25))
        self._aim = (
            float(rng.normal(0, s_mm)),
            float(rng.normal(0, s_mm * 0.6)),
            float(rng.normal(0, s_rad)),
        )

    def _expert_feedback(self, *, know_in_hand: bool, gate: bool = False) -> np.ndarray:
        """Memoryless expert: the action is a function of the current state only (no phase, no
        random aim), so that every demo state has one action a policy can copy from what its
        sensors show: the lock (camera), the in-hand pose and contact (GelSight), the catch
        (force / events). Servo lateral, vertical and yaw onto the keyway at every step; advance
        fast far from the wall, 0.7 mm per step once within 10 mm (with ``gate``: only while
        aligned, holding otherwise); when the rim has caught the tip, back off 1.5 mm (the servo
        then re-aligns)."""
        ih = self.in_hand if know_in_hand else self.nominal_in_hand
        lx, ly, lz = self.lock
        x, y, z, yaw = self.ee
        tx, ty = self._tip_offset(yaw, ih)
        depth = x + tx - lx  # tip depth (mm, < 0 before the wall)
        ey, ez = y + ty - ly, z - lz
        eyaw = wrap(yaw + ih[2])
        yaw_goal = -ih[2]
        _, gy = self._tip_offset(yaw_goal, ih)
        wy = 0.8 * (ly - gy - y)
        wz = 0.8 * (lz - z)
        wyaw = max(-0.09, min(0.09, 0.8 * wrap(yaw_goal - yaw)))
        misalign = (
            max(abs(ey) / 0.15, abs(ez) / 0.15, abs(eyaw) / math.radians(0.5)) if gate else 0.0
        )
        if self.mode == "caught":
            wx = -1.5
        elif self.mode == "inserted" or depth > -10.5:
            gated = 0.7 * min(1.0, max(0.0, 2.0 - misalign))
            wx = gated if self.mode != "inserted" else self.expert_push_mm
        else:
            wx = min(9.0, 0.6 * (-10.0 - depth))
        n = math.hypot(wx, wy)
        if n > 9.0:
            wx, wy = wx * 9.0 / n, wy * 9.0 / n
        wz = max(-9.0, min(9.0, wz))
        lxe, lye = rot(-yaw, wx, wy)
        return np.array([lxe, lye, wz, wyaw])
