"""Record expert episodes of the simulated rig into episode files (``mitas record --rig sim``).

Per-episode seeds derive from ``(seed, episode_index)``, and every time stamp from the sim's fixed
epoch, so the same arguments give byte-identical files.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from mitas_data.episode import EpisodeInfo, EpisodeWriter, SensorInfo, partial_path
from mitas_data.episode.spec import CONTACT_FORCE_KEY, TASK_REVISION_KEY
from mitas_data.errors import InterruptedByUserError, OutputExistsError, SimError
from mitas_data.sim.config import SimConfig
from mitas_data.sim.env import Samples, SimEnv, StepResult, make_env
from mitas_data.sim.tasks import DEFAULT_TASK, TASKS


@dataclass(frozen=True, slots=True)
class RecordResult:
    """One recorded episode."""

    path: Path
    task: str
    episode_index: int
    seed: int  # the episode's own seed (derived from the dataset seed and the index)
    success: bool
    steps: int  # control steps (1/15 s each)
    duration_s: float
    size_bytes: int
    counts: dict[str, int] = field(default_factory=dict)  # messages per stream
    events: int = 0  # raw Evetac events
    metrics: dict[str, str] = field(default_factory=dict)


#: ``progress(done, total, result)`` after each episode.
ProgressFn = Callable[[int, int, RecordResult], None]


def episode_file_name(index: int) -> str:
    """``episode_000000.mcap`` ..."""
    return f"episode_{index:06d}.mcap"


def episode_seed(seed: int, index: int) -> int:
    """Deterministic per-episode seed from the dataset ``seed`` and the episode ``index``."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, np.uint32)[0])


def sensor_infos(config: SimConfig) -> dict[str, SensorInfo]:
    """The ``mitas.sensors`` record of the simulated rig (resolutions are the sim's own)."""
    c = config
    rate = float(c.clock.control_rate_hz)
    return {
        "wrist": SensorInfo(
            "sim-rgb (wrist)",
            "sim",
            c.wrist.width,
            c.wrist.height,
            1000.0 / c.clock.wrist_period_ms,
        ),
        "gelsight": SensorInfo(
            "GelSight Mini (sim)",
            "sim",
            c.gelsight.width,
            c.gelsight.height,
            1000.0 / c.clock.gelsight_period_ms,
        ),
        "evetac": SensorInfo(
            "Evetac DVXplorer Mini (sim)",
            "sim",
            c.evetac.width,
            c.evetac.height,
            1e9 / c.clock.tick_ns,
        ),
        "evetac_frames": SensorInfo(
            "Evetac DVXplorer Mini (sim)",
            "sim",
            c.evetac.width,
            c.evetac.height,
            1000.0 / c.clock.event_frame_period_ms,
        ),
        "ee_pose": SensorInfo("sim-4dof", "sim", 0, 0, rate),
        "action": SensorInfo("expert:sim", "sim", 0, 0, rate),
        "gripper": SensorInfo("sim-parallel-gripper", "sim", 0, 0, rate),
    }


def calibration(config: SimConfig) -> dict[str, str]:
    """The ``mitas.calibration`` record: the sensor-model constants a user may need."""
    g, e = config.gelsight, config.evetac
    return {
        "gelsight.mm_per_px": f"{g.mm_per_px}",
        "gelsight.exposure_ms": f"{config.clock.gelsight_exposure_ms}",
        "evetac.mm_per_px": f"{e.mm_per_px}",
        "evetac.contrast_threshold": f"{e.contrast_threshold}",
        "evetac.refractory_ns": f"{e.refractory_ns}",
        "evetac.noise_rate_hz": f"{e.noise_rate_hz}",
        "evetac.frame_step": f"{e.frame_step}",
        "evetac.dots": f"{e.dots_x * e.dots_y}",
    }


def write_samples(w: EpisodeWriter, samples: Samples) -> int:
    """Write one step's samples; returns the number of raw events written."""
    n_events = 0
    for t, img in samples["wrist"]:
        w.write_image("wrist", t, img)
    for t, img in samples["gelsight"]:
        w.write_image("gelsight", t, img)
    for t, ev in samples["evetac"]:
        w.write_events(t, ev)
        n_events += len(ev)
    for t, img in samples["evetac_frames"]:
        w.write_image("evetac_frames", t, img)
    for t, p in samples["ee_pose"]:
        w.write_pose(t, position_m=p[:3], yaw_rad=float(p[3]))
    for t, g in samples["gripper"]:
        w.write_gripper(t, width_m=float(g[0]), force_n=float(g[1]))
    for t, a in samples["action"]:
        w.write_action(t, a)
    return n_events


#: ``act(result) -> action (4,)``: called with the reset's and every step's result; the default
#: is the privileged expert.
Actor = Callable[[StepResult], np.ndarray]


def _lateral(mm: float, deg: float) -> NDArray[np.float64]:
    """(0, mm, mm, deg) in action units (dx, dy, dz m; dyaw rad): dx left alone."""
    return np.array([0.0, mm / 1000.0, mm / 1000.0, math.radians(deg)])


@dataclass(frozen=True, slots=True)
class DemoNoise:
    """DART-style demonstrations: Gaussian noise added to the expert's action before it is
    executed, while the recorded ``action`` stays the expert's own. The demos then visit (and
    label the correction of) states a little off the expert's path, which a cloned policy
    reaches when it errs. Zero noise is the plain expert.

    ``kick_rate`` adds rare large perturbations: at each step, with that probability, one more
    Gaussian kick of std ``kick_mm`` (lateral and vertical only: dy, dz) and ``kick_deg`` (dyaw).
    The steps after a kick show a clearly misaligned state and the expert's correction of it,
    which the small per-step noise alone shows only at the first steps of an episode.

    ``aim_mm`` / ``aim_deg`` add a first-approach aiming error: per episode, one constant offset
    (Gaussian, std ``aim_mm`` on dy and dz, ``aim_deg`` on dyaw) is added to every executed
    action until the tool first touches something (the task's contact force > 0), as a hand
    that misjudges where the target is until it feels it. The expert's servo (gain 0.8) then
    settles 1.25 times the offset away from its goal, so the tool often meets the target
    misaligned (a key: on the rim), and the demos label what the expert does there (a key:
    back off, re-align), which the white noise and the kicks rarely reach.

    ``late_steps`` adds a late reaction to touch: at each onset of contact (the task's contact
    force rising from 0), the action executed at the onset is repeated for ``late_steps`` more
    control steps, as a hand that keeps moving until it notices the contact. A key the rim
    has caught is then pushed on into the rim, and the demos label the expert's back-off from
    that state, which a cloned policy that pushes on reaches and the prompt expert never does.
    With ``late_press`` only the onset action's advance along the task's ``press_axis`` (a
    key: into the wall) is held, without sideways, vertical or yaw motion, until the reaction:
    the hand keeps pressing where it touched, and its sideways correction, itself a reaction,
    waits as well. (Repeating the onset's full action instead repeats its sideways servo step
    too, which sweeps a caught key across the lock face, often into the keyway.)"""

    mm: float = 0.0  # std of the dx, dy, dz noise, mm
    deg: float = 0.0  # std of the dyaw noise, degrees
    kick_rate: float = 0.0  # probability per control step of a kick, in [0, 1]
    kick_mm: float = 0.0  # std of a kick's dy, dz, mm
    kick_deg: float = 0.0  # std of a kick's dyaw, degrees
    aim_mm: float = 0.0  # std of the per-episode dy, dz offset until first contact, mm per step
    aim_deg: float = 0.0  # the same for dyaw, degrees per step
    late_steps: int = 0  # control steps the onset's action is held after each contact onset
    late_press: bool = False  # hold only the onset's press along the task's press_axis

    def __post_init__(self) -> None:
        vals: tuple[float, ...] = (self.mm, self.deg, self.kick_rate, self.kick_mm, self.kick_deg)
        vals += (self.aim_mm, self.aim_deg, self.late_steps)
        if not all(math.isfinite(v) and v >= 0 for v in vals) or self.kick_rate > 1:
            raise SimError(
                f"demo noise must be finite and >= 0 (kick rate <= 1), got {self.mm} mm, "
                f"{self.deg} deg, kicks {self.kick_rate} per step of {self.kick_mm} mm, "
                f"{self.kick_deg} deg, aim {self.aim_mm} mm, {self.aim_deg} deg, "
                f"late by {self.late_steps} steps"
            )
        if int(self.late_steps) != self.late_steps:
            raise SimError(f"late_steps must be a whole number of steps, got {self.late_steps}")
        if self.late_press and self.late_steps == 0:
            raise SimError("late_press holds the press of a late reaction: give late_steps > 0")

    @property
    def kicks(self) -> bool:
        return self.kick_rate > 0 and (self.kick_mm > 0 or self.kick_deg > 0)

    @property
    def aims(self) -> bool:
        return self.aim_mm > 0 or self.aim_deg > 0

    @property
    def active(self) -> bool:
        return self.mm > 0 or self.deg > 0 or self.kicks or self.aims or self.late_steps > 0

    def std(self) -> NDArray[np.float64]:
        """Per-step noise std in action units (dx, dy, dz m; dyaw rad)."""
        return np.array([self.mm / 1000.0] * 3 + [math.radians(self.deg)])

    def kick_std(self) -> NDArray[np.float64]:
        """A kick's std in action units (dx is never kicked)."""
        return _lateral(self.kick_mm, self.kick_deg)

    def aim_std(self) -> NDArray[np.float64]:
        """The aiming offset's std in action units (dx is never offset)."""
        return _lateral(self.aim_mm, self.aim_deg)

    def metadata(self) -> dict[str, str]:
        """Episode metadata keys (none for the plain expert)."""
        if not self.active:
            return {}
        out = {"demo_noise_mm": f"{self.mm:g}", "demo_noise_deg": f"{self.deg:g}"}
        if self.kicks:
            out |= {
                "demo_kick_rate": f"{self.kick_rate:g}",
                "demo_kick_mm": f"{self.kick_mm:g}",
                "demo_kick_deg": f"{self.kick_deg:g}",
            }
        if self.aims:
            out |= {"demo_aim_mm": f"{self.aim_mm:g}", "demo_aim_deg": f"{self.aim_deg:g}"}
        if self.late_steps > 0:
            out["demo_late_steps"] = str(int(self.late_steps))
            if self.late_press:
                out["demo_late_hold"] = "press"
        return out


@dataclass(frozen=True, slots=True)
class ExpertLabels:
    """Record the privileged expert's action as the label of every step a policy executes
    (DAgger: the policy's own states, the expert's corrections). ``expert_mix`` is the
    probability per step that the expert's action is executed instead of the policy's."""

    expert_mix: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.expert_mix) and 0.0 <= self.expert_mix <= 1.0):
            raise SimError(f"expert_mix must be in [0, 1], got {self.expert_mix}")

    def metadata(self) -> dict[str, str]:
        """Episode metadata keys saying whose actions the labels are."""
        return {"action_labels": "expert", "expert_mix": f"{self.expert_mix:g}"}


def _run_episode(
    env: SimEnv,
    w: EpisodeWriter | None,
    seed: int,
    act: Actor | None = None,
    max_steps: int | None = None,
    noise: DemoNoise | None = None,
    labels: ExpertLabels | None = None,
) -> tuple[bool, int, int]:
    """Reset ``env`` with ``seed`` and run ``act`` (default: the expert, perturbed by ``noise``
    with the clean expert action recorded) to the end of the episode or ``max_steps``, writing
    to ``w`` if given. With ``labels`` (and ``act``), every recorded action is the expert's for
    the state, whatever was executed. Returns (success, steps, events)."""
    r = env.reset(seed=seed)
    n_events = 0
    if w is not None:
        n_events += write_samples(w, r.samples)
        w.add_reference("gelsight", env.gelsight_reference())
        w.add_reference("evetac", env.evetac_reference())
    dart = noise if noise is not None and noise.active and act is None else None
    lim = np.array([env.config.hard_step_m] * 3 + [env.config.hard_step_rad])
    rng = np.random.default_rng([seed, 0xDA27])  # the noise: a function of the episode seed
    aim = None  # the first approach's aiming offset, its own stream (the others stay as they were)
    if dart is not None and dart.aims:
        aim = np.random.default_rng([seed, 0xA1A]).normal(0.0, dart.aim_std())
    relabel = labels is not None and act is not None
    mix = labels.expert_mix if labels is not None else 0.0
    late = int(dart.late_steps) if dart is not None else 0
    held: np.ndarray | None = None  # the action held after a contact onset (late reaction)
    hold = 0  # steps it is still held
    touching = False
    steps = 0
    while True:
        # DAgger: the expert's action for the state, taken before the actor's step
        label = env.expert_action() if relabel else None
        action = env.expert_action() if act is None else act(r)
        if label is not None and mix > 0 and rng.random() < mix:
            action = label
        if dart is not None:
            delta = rng.normal(0.0, dart.std())
            if dart.kicks and rng.random() < dart.kick_rate:
                delta += rng.normal(0.0, dart.kick_std())
            if aim is not None:
                delta += aim
            label, action = action, np.clip(action + delta, -lim, lim)
            if hold > 0 and held is not None:  # not yet reacting to the contact
                action, hold = held, hold - 1
        elif relabel:
            action = np.clip(action, -lim, lim)
        r = env.step(action)
        touch = env.task.force_n > 0.0
        if aim is not None and touch:
            aim = None  # touched: the hand now knows where the target is
        if late and touch and not touching and hold == 0:
            held, hold = np.array(action, np.float64), late  # the onset: keep moving `late` steps
            if dart is not None and dart.late_press:  # keep pressing into what it touched;
                held = env.task.press_action(held)  # the sideways servo waits too
        touching = touch
        if label is not None:
            t_action, _ = r.samples["action"][0]
            r.samples["action"][0] = (t_action, np.asarray(label, np.float64))  # the label
        steps += 1
        if w is not None:
            n_events += write_samples(w, r.samples)
        else:
            n_events += sum(len(ev) for _, ev in r.samples["evetac"])
        if r.done or (max_steps is not None and steps >= max_steps):
            return r.success, steps, n_events


def _expert_metadata(env: SimEnv, act: Actor | None, labels: ExpertLabels | None) -> dict[str, str]:
    """Which of the task's experts acted or labelled, and its settings."""
    return env.task.expert_metadata() if act is None or labels is not None else {}


def record_sim_episode(
    path: str | os.PathLike[str],
    *,
    task: str = DEFAULT_TASK,
    seed: int,
    episode_index: int = 0,
    overwrite: bool = False,
    config: SimConfig | None = None,
    env: SimEnv | None = None,
    act: Actor | None = None,
    operator: str = "expert:sim",
    max_steps: int | None = None,
    extra: dict[str, str] | None = None,
    noise: DemoNoise | None = None,
    labels: ExpertLabels | None = None,
) -> RecordResult:
    """Record one episode of ``task`` to ``path``; ``seed`` is the dataset seed.

    ``act`` replaces the expert (e.g. a policy in closed loop, ``operator`` then names it);
    ``max_steps`` cuts the episode short of the task's time limit; ``noise`` perturbs the
    executed expert actions (:class:`DemoNoise`, recorded in the metadata); ``labels`` (with
    ``act``) records the expert's action for every state the actor visits (DAgger data).
    """
    if labels is not None and act is None:
        raise SimError("expert labels relabel an actor's steps: pass act as well")
    if task not in TASKS:
        raise SimError(f"unknown task {task!r}", hint=f"choose one of: {', '.join(TASKS)}")
    cfg = config or (env.config if env is not None else SimConfig())
    env = env if env is not None else make_env(task, seed=seed, config=cfg)
    ep_seed = episode_seed(seed, episode_index)
    info = EpisodeInfo(
        task=task,
        episode_index=episode_index,
        operator=operator,
        robot="sim-4dof",
        rig="sim",
        control_rate_hz=float(cfg.clock.control_rate_hz),
        extra={
            "seed": str(ep_seed),
            "dataset_seed": str(seed),
            TASK_REVISION_KEY: str(env.task.revision),
            **(noise.metadata() if noise is not None and act is None else {}),
            **(labels.metadata() if labels is not None else {}),
            **_expert_metadata(env, act, labels),
            **(extra or {}),
        },
    )
    if noise is not None and noise.late_press and env.task.press_axis is None:
        raise SimError(f"task {env.task.name!r} defines no press direction for a late press")
    with EpisodeWriter(
        path,
        info=info,
        sensors=sensor_infos(cfg),
        calibration=calibration(cfg),
        overwrite=overwrite,
    ) as w:
        success, steps, n_events = _run_episode(env, w, ep_seed, act, max_steps, noise, labels)
        metrics = env.metrics()
        forces = ",".join(f"{f:.3g}" for f in env.contact_forces())  # N, one per /ee_pose
        w.set_outcome(
            success=success, extra={**metrics, "steps": str(steps), CONTACT_FORCE_KEY: forces}
        )
        counts = dict(w.counts)
    out = Path(path)
    return RecordResult(
        path=out,
        task=task,
        episode_index=episode_index,
        seed=ep_seed,
        success=success,
        steps=steps,
        duration_s=steps / cfg.clock.control_rate_hz,
        size_bytes=out.stat().st_size,
        counts=counts,
        events=n_events,
        metrics=metrics,
    )


def record_sim(
    out_dir: str | os.PathLike[str],
    *,
    task: str = DEFAULT_TASK,
    episodes: int,
    seed: int = 0,
    overwrite: bool = False,
    progress: ProgressFn | None = None,
    config: SimConfig | None = None,
    noise: DemoNoise | None = None,
    expert_style: str | None = None,
    expert_push_mm: float | None = None,
) -> list[RecordResult]:
    """Record ``episodes`` expert episodes into ``out_dir/episode_000000.mcap`` ...

    ``expert_style`` / ``expert_push_mm`` choose the task's expert and its push in contact
    (``Task.configure_expert``; recorded in each episode's metadata).

    Refuses to start (before writing anything) if any target exists and ``overwrite`` is off.
    """
    if task not in TASKS:
        raise SimError(f"unknown task {task!r}", hint=f"choose one of: {', '.join(TASKS)}")
    if episodes < 1:
        raise SimError(f"episodes must be >= 1, got {episodes}")
    root = Path(out_dir)
    targets = [root / episode_file_name(i) for i in range(episodes)]
    if not overwrite:
        for p in targets:
            if p.exists():
                raise OutputExistsError(
                    "episode exists", path=p, hint="pass --overwrite to replace it"
                )
    env = make_env(task, seed=seed, config=config)
    env.task.configure_expert(style=expert_style, push_mm=expert_push_mm)
    results: list[RecordResult] = []
    for i, p in enumerate(targets):
        try:
            results.append(
                record_sim_episode(
                    p,
                    task=task,
                    seed=seed,
                    episode_index=i,
                    overwrite=overwrite,
                    env=env,
                    noise=noise,
                )
            )
            if progress is not None:
                progress(i + 1, episodes, results[-1])
        except KeyboardInterrupt as err:
            # a sim episode is re-recorded exactly from its seed: drop the unfinished one
            partial_path(p).unlink(missing_ok=True)
            current = "" if len(results) > i else f"; the unfinished {p.name} was removed"
            raise InterruptedByUserError(
                f"kept {len(results)} finished episode(s){current}",
                path=root,
                hint=f"--seed {seed} --episodes {episodes} --overwrite records them all again",
            ) from err
    return results


def run_expert(
    task: str, *, seed: int, know_in_hand: bool = True, config: SimConfig | None = None
) -> tuple[bool, int]:
    """Run the expert once without writing (``know_in_hand=False``: the GelSight-blind replay).

    Returns (success, steps).
    """
    env = make_env(task, seed=seed, config=config)
    env.reset(seed=seed)
    steps = 0
    while True:
        r = env.step(env.expert_action(know_in_hand=know_in_hand))
        steps += 1
        if r.done:
            return r.success, steps
