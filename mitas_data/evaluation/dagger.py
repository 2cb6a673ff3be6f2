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

from mitas_data.evaluation.closed_loop import (
    episode_targets,
    policy_actor,
    warn_if_not_trained_on,
)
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
    from mitas_data.sim.record import episode_seed, record_sim_episode

    labels = ExpertLabels(expert_mix=expert_mix)  # validates before anything is written
    planner = load_planner(run, threads=threads)
    targets = episode_targets(out, episodes, overwrite=overwrite)
    env = make_env(task, seed=seed)
    warn_if_not_trained_on(planner, run, task, env.task.revision, stacklevel=3)
    results = []
    for i, path in enumerate(targets):
        act = policy_actor(
            planner, env, n_act=n_act, flow_steps=flow_steps, seed=episode_seed(seed, i)
        )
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
