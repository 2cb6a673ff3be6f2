"""The simulated rig as an environment: ``make_env(task, seed=...)``, ``reset``, ``step``.

One ``step(action)`` advances one control period (1/15 s) in 1 ms physics ticks and returns every
sensor sample stamped during it. Payloads (all numpy): ``wrist``/``gelsight`` (H, W, 3) uint8 RGB;
``evetac`` an ``EVENT_DTYPE`` array per 1 ms packet (stamp = packet start, events in
[stamp, stamp + 1 ms)); ``evetac_frames`` (H, W) uint8 (stamp = end of its 5 ms window);
``ee_pose`` (4,) float64 x, y, z [m], yaw [rad] in frame ``base``; ``gripper`` (2,) width [m],
force [N]; ``action`` (4,) dx, dy, dz [m], dyaw [rad] in the EE frame, stamped when applied.
Times are int ns from ``SIM_EPOCH_NS``; no wall clock enters the data.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from mitas_data.errors import SimError
from mitas_data.sim.camera import WristCamera
from mitas_data.sim.config import NS_PER_MS, NS_PER_S, SIM_EPOCH_NS, SimConfig
from mitas_data.sim.evetac_stream import EvetacStream
from mitas_data.sim.gelsight import GelSightRenderer
from mitas_data.sim.meshes import HeightMapCaster, PadGrid
from mitas_data.sim.tasks import DEFAULT_TASK, TASKS, Task
from mitas_data.sim.tasks.base import Tick

Samples = dict[str, list[tuple[int, np.ndarray]]]
STREAM_NAMES = ("wrist", "gelsight", "evetac", "evetac_frames", "ee_pose", "gripper", "action")


@dataclass(frozen=True, slots=True)
class StepResult:
    """What one control period produced."""

    samples: Samples  # stream -> [(t_ns, payload)], increasing t within a stream
    done: bool  # success, failure (object lost) or time limit
    success: bool
    t_ns: int  # end of the period
    metrics: dict[str, str] = field(default_factory=dict)


class SimEnv:
    """A task on the simulated rig. Use :func:`make_env`."""

    def __init__(self, task: str, *, seed: int, config: SimConfig | None = None) -> None:
        if task not in TASKS:
            raise SimError(f"unknown task {task!r}", hint=f"choose one of: {', '.join(TASKS)}")
        self.config = cfg = config or SimConfig()
        self.task: Task = TASKS[task](grip_n=cfg.grip_force_n, dt_s=cfg.clock.tick_ns / NS_PER_S)
        gs = cfg.gelsight
        self._caster = HeightMapCaster(self.task.mesh(), PadGrid(gs.width, gs.height, gs.mm_per_px))
        self._gelsight = GelSightRenderer(gs)
        self._camera = WristCamera(cfg.wrist)
        self._evetac = EvetacStream(
            cfg.evetac,
            self._caster,
            gelsight_indent=gs.indent_mm,
            frame_period_ns=cfg.clock.event_frame_period_ms * NS_PER_MS,
        )
        self._seeds = np.random.SeedSequence(seed)
        self._obj_top = float(self.task.mesh().bounds[1, 2])
        self._started = False
        self._forces: list[float] = []  # contact force (N) at each /ee_pose sample

    # --- properties ---------------------------------------------------------------------------
    @property
    def task_name(self) -> str:
        return self.task.name

    @property
    def t_ns(self) -> int:
        """Time of the current control step's start (int ns)."""
        return self._step_t(self._k)

    @property
    def step_index(self) -> int:
        return self._k

    def gelsight_reference(self) -> np.ndarray:
        """No-contact GelSight frame (H, W, 3) uint8."""
        return self._gelsight.reference()

    def evetac_reference(self) -> np.ndarray:
        """Evetac gel image at rest (H, W) uint8."""
        return self._evetac.pattern.image_u8()

    def metrics(self) -> dict[str, str]:
        """Task figures (text) for the episode's outcome record."""
        return self.task.metrics()

    def contact_forces(self) -> list[float]:
        """The external contact force (N) on the held object at each logged pose of this
        episode so far (the reset's, then one per control step): privileged, as the in-hand
        pose (``contact_force_n`` of the outcome record, read by ``mitas probe``)."""
        return list(self._forces)

    # --- time -------------------------------------------------------------------------------
    def _step_t(self, k: int) -> int:
        return SIM_EPOCH_NS + k * NS_PER_S // self.config.clock.control_rate_hz

    def _tick_t(self, j: int) -> int:
        return SIM_EPOCH_NS + j * self.config.clock.tick_ns

    def _last_tick(self, k: int) -> int:
        """Index of the last physics tick at or before the start of step k."""
        return (self._step_t(k) - SIM_EPOCH_NS) // self.config.clock.tick_ns

    # --- API --------------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, in_hand: tuple[float, float, float] | None = None
    ) -> StepResult:
        """Start an episode; ``in_hand`` = (u mm, v mm, theta rad) overrides the random grasp.

        Returns the samples at the first instant (wrist frame, pose, gripper).
        """
        ss = np.random.SeedSequence(seed) if seed is not None else self._seeds.spawn(1)[0]
        scene, expert = ss.spawn(2)
        self._rng = np.random.default_rng(scene)
        self._expert_rng = np.random.default_rng(expert)
        self.task.reset(self._rng, in_hand)
        self._k = 0
        self._j = 0
        self._done = False
        self._history: deque[Tick] = deque(maxlen=self.config.clock.gelsight_exposure_ms)
        st = self.task.state()
        self._history.append(st)
        self._height = self._caster.height(st.in_hand)
        self._height_pose = st.in_hand
        self._evetac.reset(st, self._tick_t(0))
        self._started = True
        self._forces = []
        out: Samples = {name: [] for name in STREAM_NAMES}
        out["wrist"].append((self._tick_t(0), self._render_wrist(st)))
        self._log_pose(out, self._step_t(0), st)
        return StepResult(out, False, False, self._step_t(0), {})

    def expert_action(self, *, know_in_hand: bool = True) -> np.ndarray:
        """Privileged scripted expert's action (4,) [m, m, m, rad] for the coming step.

        ``know_in_hand=False`` replays the expert believing the object sits at its nominal grasp
        (what a policy without GelSight would know)."""
        self._check_running()
        a = self.task.expert(self._expert_rng, know_in_hand=know_in_hand)
        return np.array([a[0] / 1000.0, a[1] / 1000.0, a[2] / 1000.0, a[3]])

    def step(self, action: np.ndarray, *, render: bool = True) -> StepResult:
        """Apply ``action`` (4,) = dx, dy, dz [m], dyaw [rad] in the EE frame over one period.

        ``render=False`` runs the physics only: no wrist, GelSight or Evetac samples (for a rig
        whose sensors come from elsewhere, e.g. the dry-run rig's files); pose, gripper and
        action are logged as always.
        """
        self._check_running()
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (4,) or not np.all(np.isfinite(a)):
            raise SimError(f"action must be 4 finite numbers, got shape {a.shape}", stream="action")
        cfg = self.config
        if np.abs(a[:3]).max() > cfg.hard_step_m or abs(a[3]) > cfg.hard_step_rad:
            raise SimError(
                f"action {a.tolist()} exceeds the hard limit ({cfg.hard_step_m} m, "
                f"{cfg.hard_step_rad} rad per step)",
                stream="action",
                time_ns=self.t_ns,
            )
        out: Samples = {name: [] for name in STREAM_NAMES}
        out["action"].append((self._step_t(self._k), a.copy()))
        x, y, z, yaw = self.task.ee
        lim = cfg.max_step_mm
        d = np.clip(a[:3] * 1000.0, -lim, lim)
        dyaw = float(np.clip(a[3], -cfg.max_step_rad, cfg.max_step_rad))
        c, s = math.cos(yaw), math.sin(yaw)
        target = (x + c * d[0] - s * d[1], y + s * d[0] + c * d[1], z + d[2], yaw + dyaw)
        start = self.task.ee
        j0, j1 = self._last_tick(self._k) + 1, self._last_tick(self._k + 1)
        n = j1 - j0 + 1
        clock = cfg.clock
        ticks: list[Tick] = []
        for i, j in enumerate(range(j0, j1 + 1)):
            f = (i + 1) / n
            cmd = tuple(p + f * (q - p) for p, q in zip(start, target, strict=True))
            st = self.task.tick(cmd, self._rng)  # type: ignore[arg-type]
            ticks.append(st)
            self._history.append(st)
            ms = j * clock.tick_ns // NS_PER_MS
            if not render:
                continue
            if ms % clock.wrist_period_ms == 0:
                out["wrist"].append((self._tick_t(j), self._render_wrist(st)))
            if ms % clock.gelsight_period_ms == clock.gelsight_phase_ms:
                out["gelsight"].append((self._tick_t(j), self._render_gelsight()))
        if render:
            t_ticks = np.array([self._tick_t(j) for j in range(j0, j1 + 1)], np.int64)
            packets, frames = self._evetac.step(t_ticks, ticks, self._rng)
            out["evetac"], out["evetac_frames"] = packets, frames
        self._k += 1
        self._j = j1
        t_end = self._step_t(self._k)
        self._log_pose(out, t_end, ticks[-1])
        success = bool(self.task.success())  # a task may compute it with numpy scalars
        self._done = success or self.task.failed() or self._k >= self.task.max_steps
        return StepResult(
            out, self._done, success, t_end, self.task.metrics() if self._done else {}
        )

    # --- internals ---------------------------------------------------------------------------
    def _check_running(self) -> None:
        if not self._started:
            raise SimError("call reset() before step()")
        if self._done:
            raise SimError("episode is done; call reset()", time_ns=self.t_ns)

    def _log_pose(self, out: Samples, t: int, st: Tick) -> None:
        self._forces.append(float(st.force_n))
        x, y, z, yaw = st.ee
        out["ee_pose"].append((t, np.array([x / 1000.0, y / 1000.0, z / 1000.0, yaw])))
        width = self.config.gripper_width_mm / 1000.0
        out["gripper"].append((t, np.array([width, st.grip_n])))

    def _render_wrist(self, st: Tick) -> np.ndarray:
        # The held object is drawn at the task's nominal grasp, never at ``st.in_hand``: the
        # camera cannot see inside the grasp, so the in-hand pose is tactile-only (SIM.md).
        return self._camera.render(
            st.ee,
            self.task.polygons(),
            self.task.outline(),
            self.task.nominal_in_hand,
            self._obj_top,
            self._rng,
        )

    def _render_gelsight(self) -> np.ndarray:
        hist = list(self._history)
        cur = hist[-1]
        pose = cur.in_hand
        if pose != self._height_pose:  # gross slip: cast the new in-hand pose
            self._height = self._caster.height(pose)
            self._height_pose = pose
        k = self.config.gelsight.exposure_samples
        idx = np.linspace(0, len(hist) - 1, k).round().astype(int)
        shear = np.array([hist[i].shear for i in idx])
        grip = cur.grip_n / self.config.gelsight.nominal_grip_n
        return self._gelsight.render(self._height, shear, grip, self._rng, pose_key=pose)


def make_env(task: str = DEFAULT_TASK, *, seed: int, config: SimConfig | None = None) -> SimEnv:
    """A ready environment for ``task``; call ``reset()`` to start each episode."""
    return SimEnv(task, seed=seed, config=config)
