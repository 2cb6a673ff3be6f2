"""What does Evetac make a V+G+E policy do when the rim has caught the key?

Replays the first ``--episodes`` failed (``--succeeded``: successful) rollouts of a run's
``eval_sim.json`` (the same resets and flow noise as ``mitas eval RUN --sim``, whose ``--seed``
and ``--n-act`` it is given), and at every plan also plans from the same observation with the
Evetac frames zeroed (no events), with the same flow noise. It prints, per sim contact mode
(free, caught, inserted), the mean forward step of the plan's first action, the share of
plans that back off (forward step < 0) and the mean |yaw step| of the plan's first action,
with and without the events, and the median number of events in the Evetac window. With
``--zeroed N`` it instead runs the table's first N rollouts closed loop with the Evetac frames
zeroed at every plan (the same resets and flow noise) and prints their success rate: how much
the policy's closed-loop behaviour rests on its events.
Rollout files go to a temporary folder.

Run (from the repository root)::

    PYTHONPATH=. .venv/bin/python examples/evetac_counterfactual.py \
        docs/evidence/key_insertion-push800/V+G+E
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mitas_data.evaluation.closed_loop import policy_actor
from mitas_data.evaluation.planners import Planner, load_planner
from mitas_data.functional.events import DEFAULT_EVENT_SCALE
from mitas_data.sim import make_env
from mitas_data.sim.record import episode_seed, record_sim_episode


class Zeroed:
    """A planner that plans from every observation with the Evetac frames zeroed."""

    def __init__(self, planner: Planner) -> None:
        self.planner = planner
        self.sensors, self.window = planner.sensors, planner.window
        self.horizon, self.trained_tasks = planner.horizon, planner.trained_tasks
        self.trained_revisions = planner.trained_revisions

    def plan(self, obs: dict[str, Any], **how: Any) -> Any:
        """The wrapped planner's chunk for ``obs`` with Evetac zeroed; ``how``: the keyword
        options of :meth:`Planner.plan` (seed, index, flow_steps, noise_scale), passed on."""
        quiet = {**obs, "evetac": np.zeros_like(obs["evetac"])}
        return self.planner.plan(quiet, **how)


def zeroed_success(planner: Planner, task: str, *, seed: int, n_act: int, n: int) -> int:
    """Successes of the first ``n`` rollouts (resets ``seed``) with Evetac zeroed at every plan."""
    env, wins = make_env(task, seed=seed), 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(n):
            act = policy_actor(
                Zeroed(planner), env, n_act=n_act, flow_steps=10, seed=episode_seed(seed, i)
            )
            rec = record_sim_episode(
                Path(tmp) / f"z{i}.mcap",
                task=task,
                seed=seed,
                episode_index=i,
                env=env,
                act=act,
                operator="zeroed-evetac",
            )
            wins += bool(rec.success)
    return wins


class Counterfactual(Zeroed):
    """A planner that also plans without events, and logs both first actions by sim mode."""

    def __init__(self, planner: Planner, env: Any) -> None:
        super().__init__(planner)
        self.env = env
        self.log: list[tuple[str, float, float, float, float, float]] = []

    def plan(self, obs: dict[str, Any], **how: Any) -> Any:
        acts = self.planner.plan(obs, **how)
        alt = super().plan(obs, **how)  # Evetac zeroed
        events = float(np.abs(obs["evetac"]).sum() / DEFAULT_EVENT_SCALE)
        yaw, alt_yaw = abs(np.degrees(acts[0, 3])), abs(np.degrees(alt[0, 3]))
        self.log.append(
            (self.env.task.mode, acts[0, 0] * 1e3, alt[0, 0] * 1e3, events, yaw, alt_yaw)
        )
        return acts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a V+G+E run folder with eval_sim.json")
    ap.add_argument("--episodes", type=int, default=4, help="rollouts to replay (4)")
    ap.add_argument("--succeeded", action="store_true", help="replay successes, not failures")
    ap.add_argument("--seed", type=int, default=777000, help="the eval's --seed (the table's)")
    ap.add_argument("--n-act", type=int, default=2, help="the eval's --n-act (2)")
    ap.add_argument(
        "--zeroed", type=int, default=0, metavar="N", help="N closed-loop rollouts, Evetac zeroed"
    )
    args = ap.parse_args()
    torch.set_num_threads(1)
    summary = json.loads((args.run / "eval_sim.json").read_text())
    seed, n_act = args.seed, args.n_act
    rollouts = summary["rollouts"]
    failed = [i for i, r in enumerate(rollouts) if r["success"] == args.succeeded][: args.episodes]
    planner = load_planner(args.run, device="cpu", threads=1)
    if "evetac" not in planner.sensors:
        ap.error(f"{args.run}: the policy reads no Evetac ({', '.join(planner.sensors)})")
    if args.zeroed:
        wins = zeroed_success(planner, summary["task"], seed=seed, n_act=n_act, n=args.zeroed)
        table = sum(bool(r["success"]) for r in rollouts[: args.zeroed])
        print(
            f"{args.run}: Evetac zeroed at every plan, {wins}/{args.zeroed} successes "
            f"(reset seed {seed}, n_act {n_act}); with the events (eval_sim.json): "
            f"{table}/{args.zeroed}"
        )
        return
    env = make_env(summary["task"], seed=seed)
    spy = Counterfactual(planner, env)
    with tempfile.TemporaryDirectory() as tmp:
        for i in failed:
            act = policy_actor(spy, env, n_act=n_act, flow_steps=10, seed=episode_seed(seed, i))
            rec = record_sim_episode(
                Path(tmp) / f"e{i}.mcap",
                task=summary["task"],
                seed=seed,
                episode_index=i,
                env=env,
                act=act,
                operator="counterfactual",
            )
            if rec.seed != summary["rollouts"][i]["seed"]:
                ap.error(f"rollout {i} was reset from another seed: pass the eval's --seed")
            print(f"rollout {i}: success {rec.success}, rim catches {rec.metrics['rim_catches']}")
    kind = "successful" if args.succeeded else "failed"
    print(f"{args.run}: {len(failed)} {kind} rollouts (reset seed {seed}, n_act {n_act})")
    head = "| mode | plans | forward step, mm (events / zeroed) | back off (events / zeroed) "
    print(head + "| abs yaw step, ° (events / zeroed) | events |")
    print("|---|---|---|---|---|---|")
    for mode in ("free", "caught", "inserted"):
        rows = np.array([r[1:] for r in spy.log if r[0] == mode], float).reshape(-1, 5)
        if len(rows):
            print(
                f"| {mode} | {len(rows)} | {rows[:, 0].mean():.2f} / {rows[:, 1].mean():.2f} | "
                f"{np.mean(rows[:, 0] < 0):.0%} / {np.mean(rows[:, 1] < 0):.0%} | "
                f"{rows[:, 3].mean():.2f} / {rows[:, 4].mean():.2f} | "
                f"{np.median(rows[:, 2]):.0f} |"
            )


if __name__ == "__main__":
    main()
