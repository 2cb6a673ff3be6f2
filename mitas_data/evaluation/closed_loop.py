"""Closed-loop evaluation of a trained policy in the simulated rig (``mitas eval RUN --sim``).

Each rollout resets the task with a per-episode seed, feeds every sensor sample into an
:class:`~mitas_data.data.live.ObservationBuffer`, and at 15 Hz control asks the policy for an action
chunk (K Euler steps) whenever the previous plan is used up, executing its first ``n_act``
actions (the paper replans after 1-3). The policy waits (zero action) until every stream it reads
has delivered a frame. Every rollout is written as an episode file (operator ``policy:RUN``), so
``validate``, ``viz`` and ``attention-report`` work on it.
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.data.live import ObservationBuffer
from mitas_data.errors import ConfigError, OutputExistsError
from mitas_data.evaluation.planners import Planner, check_noise_scale, load_planner


@dataclass(frozen=True, slots=True)
class Rollout:
    """One closed-loop episode."""

    path: Path
    task: str
    seed: int
    success: bool
    steps: int
    metrics: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True, slots=True)
class SimEvaluation:
    """Success over ``episodes`` rollouts with a 95 % Wilson score interval."""

    run: Path
    task: str
    episodes: int
    successes: int
    ci95: tuple[float, float]
    rollouts: list[Rollout]
    noise_scale: float = 1.0  # the flow's start noise x0 times this (1: sampled as trained)
    n_act: int = 2  # actions executed per plan
    flow_steps: int = 10  # Euler steps K per plan
    seed: int = 0  # the rollouts' reset and noise seed (--seed)

    @property
    def success_rate(self) -> float:
        return self.successes / self.episodes if self.episodes else 0.0

    def to_json(self) -> dict[str, Any]:
        return {
            "run": str(self.run),
            "task": self.task,
            "episodes": self.episodes,
            "successes": self.successes,
            "success_rate": self.success_rate,
            "ci95": list(self.ci95),
            "noise_scale": self.noise_scale,
            "n_act": self.n_act,
            "flow_steps": self.flow_steps,
            "seed": self.seed,
            "rollouts": [
                {
                    "path": str(r.path),
                    "seed": r.seed,
                    "success": r.success,
                    "steps": r.steps,
                    **{k: _number(v) for k, v in r.metrics.items()},
                }
                for r in self.rollouts
            ],
        }


def _number(text: str) -> int | float | str:
    """A task metric (recorded as text in the episode's metadata) as a JSON number if it is one."""
    for kind in (int, float):
        try:
            value = kind(text)
        except ValueError:
            continue
        return value if math.isfinite(value) else text  # JSON has no NaN or infinity
    return text


def wilson_interval(successes: int, n: int, *, z: float = 1.959964) -> tuple[float, float]:
    """95 % Wilson score interval of a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


class PolicyActor:
    """Turns sensor samples into actions with a planner (receding-horizon chunks)."""

    def __init__(
        self,
        planner: Planner,
        *,
        event_hw: tuple[int, int],
        n_act: int,
        flow_steps: int,
        seed: int,
        noise_scale: float = 1.0,
    ) -> None:
        check_noise_scale(noise_scale)
        self.planner = planner
        if not 1 <= n_act <= self.planner.horizon:
            raise ConfigError(f"must be in 1..{planner.horizon}, got {n_act}", field="n_act")
        self.buffer = ObservationBuffer(planner.window, planner.sensors, event_hw=event_hw)
        self.n_act, self.flow_steps, self.seed = n_act, flow_steps, seed
        self.noise_scale = noise_scale  # the flow's start noise x0 times this (1: as trained)
        self._plan: list[np.ndarray] = []
        self._plans = 0

    def observe(self, samples: dict[str, list[tuple[int, Any]]]) -> None:
        self.buffer.add(samples)

    def act(self, t_ns: int) -> np.ndarray:
        """The action (4,) [m, m, m, rad] to issue at ``t_ns``."""
        if not self.buffer.ready():
            return np.zeros(4)
        if not self._plan:
            acts = self.planner.plan(
                self.buffer.observation(t_ns),
                seed=self.seed,
                index=self._plans,
                flow_steps=self.flow_steps,
                noise_scale=self.noise_scale,
            )
            self._plans += 1
            self._plan = list(acts[: self.n_act])
        return self._plan.pop(0)


def episode_targets(out: str | Path, episodes: int, *, overwrite: bool) -> list[Path]:
    """The rollout files ``out/episode_NNNNNN.mcap``; refused before anything is written if one
    exists and ``overwrite`` is off."""
    from mitas_data.sim.record import episode_file_name

    targets = [Path(out) / episode_file_name(i) for i in range(episodes)]
    if not overwrite:
        for p in targets:
            if p.exists():
                raise OutputExistsError(
                    "episode exists", path=p, hint="pass --overwrite to replace it"
                )
    return targets


def policy_actor(
    planner: Planner,
    env: Any,
    *,
    n_act: int,
    flow_steps: int,
    seed: int,
    noise_scale: float = 1.0,
) -> Callable[[Any], np.ndarray]:
    """One rollout's actor for ``record_sim_episode``: feeds every step's samples to a
    :class:`PolicyActor` and returns its action clipped to the sim's hard per-step limits."""
    cfg = env.config
    limit = np.array([cfg.hard_step_m] * 3 + [cfg.hard_step_rad])
    actor = PolicyActor(
        planner,
        event_hw=(cfg.evetac.height, cfg.evetac.width),
        n_act=n_act,
        flow_steps=flow_steps,
        seed=seed,
        noise_scale=noise_scale,
    )

    def act(result: Any) -> np.ndarray:
        actor.observe(result.samples)
        return np.clip(actor.act(result.t_ns), -limit, limit)

    return act


def revision_mismatch(trained: dict[str, list[str]] | None, task: str, current: int) -> str:
    """Why a run trained on sim episodes of ``trained`` revisions (per task; None: not
    recorded) may not meet its figures on ``task`` at revision ``current``; "" when it should."""
    if trained is None:
        if current == 1:
            return ""
        return (
            f"the checkpoint does not record the {task} revision of its training episodes "
            f"(runs trained before 2026-12-24 do not); the sim's {task} is at revision "
            f"{current}, and a run trained on an earlier one may score differently "
            f"(see the task's docstring)"
        )
    seen = trained.get(task)
    if seen is None or seen == [str(current)]:
        return ""
    return (
        f"trained on {task} episodes of revision {', '.join(seen)}; the sim's {task} is at "
        f"revision {current} (see the task's docstring)"
    )


def warn_if_not_trained_on(
    planner: Planner, run: str | Path, task: str, revision: int, *, stacklevel: int = 2
) -> None:
    """Warn (``UserWarning``, naming ``run``) when ``planner`` was trained on sim episodes of
    other tasks than ``task``, or of another revision than ``revision`` of it."""
    seen = planner.trained_tasks
    if seen and task not in seen:
        warnings.warn(
            f"{run}: evaluating on {task!r}, a task this run was never trained on "
            f"(trained on {', '.join(seen)})",
            stacklevel=stacklevel,
        )
    mismatch = revision_mismatch(planner.trained_revisions, task, revision)
    if mismatch:
        warnings.warn(f"{run}: {mismatch}", stacklevel=stacklevel)


def evaluate_sim(
    run: str | Path,
    *,
    task: str = "key_insertion",
    episodes: int = 10,
    out: Path,
    seed: int = 0,
    n_act: int = 2,
    flow_steps: int = 10,
    overwrite: bool = False,
    device: str = "cpu",
    max_steps: int | None = None,
    threads: int | None = None,
    runtime: str | None = None,
    noise_scale: float = 1.0,
    progress: Callable[[int, int, Rollout], None] | None = None,
) -> SimEvaluation:
    """Run ``episodes`` closed-loop rollouts of ``run`` on ``task``; episodes and a JSON summary
    (``eval_sim.json``) go to ``out``. ``max_steps`` cuts rollouts shorter than the task's own
    time limit (a cut rollout that has not succeeded counts as a failure). ``run`` may be a run
    folder or an exported ``.onnx`` policy (``threads``: the runtime's CPU threads, see
    :func:`~mitas_data.evaluation.planners.load_planner`; ``runtime``: the exported policy's
    runtime, as there). ``noise_scale`` multiplies the flow's start noise of every plan (1: as
    trained; 0: the flow from x0 = 0, so a policy repeats itself where its observation does)."""
    from mitas_data.sim import make_env
    from mitas_data.sim.record import episode_seed, record_sim_episode

    check_noise_scale(noise_scale)

    planner = load_planner(run, device=device, threads=threads, runtime=runtime)
    env = make_env(task, seed=seed)
    warn_if_not_trained_on(planner, run, task, env.task.revision, stacklevel=3)
    targets = episode_targets(out, episodes, overwrite=overwrite)
    rollouts: list[Rollout] = []
    for i, path in enumerate(targets):
        act = policy_actor(
            planner,
            env,
            n_act=n_act,
            flow_steps=flow_steps,
            seed=episode_seed(seed, i),
            noise_scale=noise_scale,
        )
        rec = record_sim_episode(
            path,
            task=task,
            seed=seed,
            episode_index=i,
            overwrite=overwrite,
            env=env,
            act=act,
            operator=f"policy:{Path(run).name}",
            max_steps=max_steps,
            extra={"run": str(run)},
        )
        rollouts.append(Rollout(path, task, rec.seed, rec.success, rec.steps, rec.metrics))
        if progress is not None:
            progress(i + 1, episodes, rollouts[-1])
    wins = sum(r.success for r in rollouts)
    result = SimEvaluation(
        Path(run),
        task,
        episodes,
        wins,
        wilson_interval(wins, episodes),
        rollouts,
        noise_scale,
        n_act=n_act,
        flow_steps=flow_steps,
        seed=seed,
    )
    (Path(out) / "eval_sim.json").write_text(json.dumps(result.to_json(), indent=2))
    return result
