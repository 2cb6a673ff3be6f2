"""Expert-labelled policy rollouts (DAgger data): ``mitas record --policy RUN``.

A trained policy drives the simulated rig as in ``mitas eval RUN --sim``; every step's recorded
action is the privileged expert's action for the state the policy reached (Ross et al., 2011).
Trained on together with the demonstrations, these episodes teach the corrections from the
states the policy itself visits (a caught rim, a drifted approach) that clean demos never show.
This uses the privileged expert beyond behaviour cloning: report such runs apart from the
paper's comparison.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mitas_data.errors import OutputExistsError
from mitas_data.evaluation.closed_loop import PolicyActor
from mitas_data.evaluation.planners import load_planner


def record_dagger(
    run: str | Path,
    out: str | Path,
    *,
    task: str = "key_insertion",
    episodes: int,
    seed: int = 0,
    expert_mix: float = 0.0,
    n_act: int = 2,
    flow_steps: int = 10,
    overwrite: bool = False,
    threads: int | None = None,
    progress: Callable[[int, int, Any], None] | None = None,
) -> list[Any]:
    """Record ``episodes`` rollouts of ``run`` on ``task`` into ``out`` with the expert's
    actions as labels; ``expert_mix`` is the probability per step that the expert's action is
    executed instead (DAgger's beta). Returns the :class:`~mitas_data.sim.RecordResult` list."""
    from mitas_data.sim import ExpertLabels, make_env
    from mitas_data.sim.record import episode_file_name, episode_seed, record_sim_episode

    labels = ExpertLabels(expert_mix=expert_mix)  # validates before anything is written
    planner = load_planner(run, threads=threads)
    targets = [Path(out) / episode_file_name(i) for i in range(episodes)]
    if not overwrite:
        for p in targets:
            if p.exists():
                raise OutputExistsError(
                    "episode exists", path=p, hint="pass --overwrite to replace it"
                )
    env = make_env(task, seed=seed)
    cfg = env.config
    limit = np.array([cfg.hard_step_m] * 3 + [cfg.hard_step_rad])
    results = []
    for i, path in enumerate(targets):
        actor = PolicyActor(
            planner,
            event_hw=(cfg.evetac.height, cfg.evetac.width),
            n_act=n_act,
            flow_steps=flow_steps,
            seed=episode_seed(seed, i),
        )

        def act(result: Any, actor: PolicyActor = actor) -> np.ndarray:
            actor.observe(result.samples)
            return np.clip(actor.act(result.t_ns), -limit, limit)

        results.append(
            record_sim_episode(
                path,
                task=task,
                seed=seed,
                episode_index=i,
                overwrite=overwrite,
                env=env,
                act=act,
                operator=f"policy:{Path(run).name}+expert-labels",
                extra={"run": str(run)},
                labels=labels,
            )
        )
        if progress is not None:
            progress(i + 1, episodes, results[-1])
    return results
