"""A trained policy closed-loop on a rig (``mitas eval RUN --rig FILE.toml``).

The policy is the rig's teleop: the writer thread hands it every sample it writes (the same
:class:`~mitas_data.data.live.ObservationBuffer` the sim rollouts use cuts the model input from
them), and at each 15 Hz control step it returns the next action of its current plan, replanning
(K Euler steps) when the plan is used up. The loop clips every action to the rig's limits and
records each rollout as an episode (operator ``policy:RUN``).
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.rig.base import RobotState, Sample
from mitas_data.rig.config import RigConfig
from mitas_data.rig.loop import RigEpisode, record_rig
from mitas_data.rig.teleop import KeyInput


class PolicyTeleop:
    """A policy actor as a teleop: ``observe`` (writer thread) and ``action`` (control loop)."""

    def __init__(self, actor: Any, *, run: Path) -> None:
        self.actor = actor
        self.operator = f"policy:{run.name}"
        self._inbox: list[Sample] = []
        self._lock = threading.Lock()
        planner = actor.planner
        self._streams = {planner.window.stream_of(s) for s in planner.sensors} | {"action"}

    def open(self) -> None:
        """Run one plan on a blank observation, so the first real plan is not the slow one
        (the runtime's first call)."""
        from mitas_data.data.live import ObservationBuffer
        from mitas_data.episode.spec import EVENT_DTYPE

        planner = self.actor.planner
        hw = self.actor.buffer.event_hw
        buf = ObservationBuffer(planner.window, planner.sensors, event_hw=hw)
        t = 10**9
        rgb = np.zeros((120, 160, 3), np.uint8)
        buf.add(
            {
                "wrist": [(t, rgb)],
                "gelsight": [(t, rgb)],
                "evetac_frames": [(t, np.full((120, 160), 127, np.uint8))],
                "evetac": [(t, np.zeros(0, EVENT_DTYPE))],
            }
        )
        planner.plan(buf.observation(t), seed=0, index=0, flow_steps=self.actor.flow_steps)

    def observe(self, sample: Sample) -> None:
        if sample.stream in self._streams:
            with self._lock:
                self._inbox.append(sample)

    def action(self, t_ns: int, state: RobotState) -> np.ndarray:
        with self._lock:
            inbox, self._inbox = self._inbox, []
        samples: dict[str, list[tuple[int, Any]]] = {}
        for s in inbox:
            samples.setdefault(s.stream, []).append((s.publish_ns, s.payload))
        self.actor.observe(samples)
        return np.asarray(self.actor.act(t_ns), np.float64)

    def close(self) -> None:
        pass


@dataclass(frozen=True, slots=True)
class RigEvaluation:
    """Closed-loop rollouts of one run on one rig; ``successes`` counts known successes."""

    run: Path
    rig: str
    episodes: list[RigEpisode] = field(default_factory=list)
    noise_scale: float = 1.0  # the flow's start noise x0 times this (1: sampled as trained)

    @property
    def successes(self) -> int:
        return sum(1 for e in self.episodes if e.success)

    @property
    def known(self) -> int:
        return sum(1 for e in self.episodes if e.success is not None)

    def to_json(self) -> dict[str, Any]:
        return {
            "run": str(self.run),
            "rig": self.rig,
            "episodes": len(self.episodes),
            "successes": self.successes,
            "outcomes_known": self.known,
            "noise_scale": self.noise_scale,
            "rollouts": [
                {
                    "path": str(e.path),
                    "success": e.success,
                    "duration_s": e.duration_s,
                    "stop_reason": e.stop_reason,
                    "late_steps": e.late_steps,
                    "clipped": e.clipped,
                    "dropped": {k: v.dropped for k, v in e.streams.items()},
                }
                for e in self.episodes
            ],
        }


def evaluate_rig(
    run: str | os.PathLike[str],
    config: RigConfig,
    *,
    episodes: int,
    out: str | os.PathLike[str],
    duration_s: float | None,
    keys: KeyInput | None = None,
    n_act: int = 2,
    flow_steps: int = 10,
    seed: int = 0,
    device: str = "cpu",
    threads: int | None = 1,
    runtime: str | None = None,
    overwrite: bool = False,
    noise_scale: float = 1.0,
    on_episode: Callable[[RigEpisode], None] | None = None,
    status: Callable[[str], None] | None = None,
) -> RigEvaluation:
    """Run ``episodes`` closed-loop rollouts of ``run`` on the rig of ``config``; episode files
    and ``eval_rig.json`` go to ``out``. Outcomes come from keys (``y``/``n``) or, on the
    simulated robot, from its task. ``threads``: the policy runtime's CPU threads (default 1:
    intra-op threads spinning beside the recorder's threads slow a CPU plan down by 10-100×;
    None keeps the runtime's setting; ``runtime``: an exported policy's runtime, see
    :func:`~mitas_data.evaluation.planners.load_planner`; ``noise_scale``: the flow's start
    noise times this, as in :func:`~mitas_data.evaluation.closed_loop.evaluate_sim`)."""
    from mitas_data.evaluation.closed_loop import PolicyActor
    from mitas_data.evaluation.planners import check_noise_scale, load_planner
    from mitas_data.sim.record import episode_seed

    check_noise_scale(noise_scale)  # before the policy loads and anything is recorded
    planner = load_planner(Path(run), device=device, threads=threads, runtime=runtime)
    ev = next((s for s in config.sources if s.name == "evetac"), None)
    hw = (0, 0)
    if ev is not None:
        t = ev.table.data
        hw = (int(t.get("height", 0)), int(t.get("width", 0)))
    if not all(hw):  # the event file knows its sensor size
        from mitas_data.rig.sources import build_source

        src = build_source(ev, base=config.base) if ev is not None else None
        w = int(getattr(src, "width", 0) or 0)
        h = int(getattr(src, "height", 0) or 0)
        hw = (h, w)
    results: list[RigEpisode] = []
    for i in range(episodes):
        actor = PolicyActor(
            planner,
            event_hw=hw,
            n_act=n_act,
            flow_steps=flow_steps,
            seed=episode_seed(seed, i),
            noise_scale=noise_scale,
        )
        teleop = PolicyTeleop(actor, run=Path(run))
        results += record_rig(
            config,
            out,
            episodes=1,
            duration_s=duration_s,
            keys=keys,
            overwrite=overwrite,
            first_index=i,
            teleop=teleop,
            extra={"run": str(run)},
            on_episode=on_episode,
            status=status,
        )
    result = RigEvaluation(Path(run), config.name, results, noise_scale)
    Path(out).mkdir(parents=True, exist_ok=True)
    (Path(out) / "eval_rig.json").write_text(json.dumps(result.to_json(), indent=2))
    return result
