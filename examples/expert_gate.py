"""Does the key expert's alignment gate survive a perception error? (``KeyInsertion.expert_style``)

Runs the key expert's state-feedback law (physics only, no rendering) with its reading of the
keyway position and of the in-hand yaw perturbed the way a learnt policy's is: a per-episode bias
plus per-step jitter. ``feedback`` holds in front of the wall until aligned to 0.15 mm / 0.5 deg;
``steady`` advances whatever the alignment and backs off only when the rim catches the tip.
``--push-mm``: the advance per step with the blade in the keyway (``expert_push_mm``). Prints
success, the fraction of episodes that entered the keyway, and mean steps.

    PYTHONPATH=. .venv/bin/python examples/expert_gate.py --episodes 60
"""

from __future__ import annotations

import argparse
import math
from typing import cast

import numpy as np

from mitas_data.sim import make_env
from mitas_data.sim.tasks.key_insertion import KeyInsertion

#: (bias mm, jitter mm, bias deg, jitter deg) of the perceived keyway (y, z) and in-hand yaw
ERRORS = ((0.0, 0.0, 0.0, 0.0), (0.3, 0.15, 1.0, 0.5), (0.5, 0.3, 2.0, 1.0), (0.8, 0.4, 2.0, 1.0))


def perceived_action(
    task: KeyInsertion, lock: tuple[float, float, float], yaw: float, *, gate: bool
) -> np.ndarray:
    """The expert's action (m, m, m, rad) computed from a perceived keyway and in-hand yaw."""
    true_lock, true_ih = task.lock, task.in_hand
    task.lock, task.in_hand = lock, (true_ih[0], true_ih[1], yaw)
    try:
        a = task._expert_feedback(know_in_hand=True, gate=gate)
    finally:
        task.lock, task.in_hand = true_lock, true_ih
    return np.array([a[0] / 1000.0, a[1] / 1000.0, a[2] / 1000.0, a[3]])


def run(
    style: str,
    error: tuple[float, float, float, float],
    *,
    episodes: int,
    seed: int,
    push_mm: float = KeyInsertion.expert_push_mm,
) -> tuple[float, float, float]:
    """Success rate, entered fraction and mean steps of ``style`` under ``error``."""
    sb, sj, sb_deg, sj_deg = error
    env = make_env("key_insertion", seed=seed)
    env.task.configure_expert(push_mm=push_mm)
    rng = np.random.default_rng(seed)
    wins = entered = 0
    steps: list[int] = []
    for i in range(episodes):
        env.reset(seed=seed * 1000 + i)
        task = cast(KeyInsertion, env.task)
        bias = rng.normal(0.0, sb, 2)
        bias_yaw = math.radians(rng.normal(0.0, sb_deg))
        while True:
            j = rng.normal(0.0, sj, 2)
            lock = (task.lock[0], task.lock[1] + bias[0] + j[0], task.lock[2] + bias[1] + j[1])
            yaw = task.in_hand[2] + bias_yaw + math.radians(rng.normal(0.0, sj_deg))
            r = env.step(perceived_action(task, lock, yaw, gate=style == "feedback"), render=False)
            if r.done:
                break
        wins += r.success
        entered += task.max_depth > 0
        steps.append(env.step_index)
    return wins / episodes, entered / episodes, float(np.mean(steps))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument(
        "--push-mm", default="0.7,2.0", help="in-keyway advances per step to compare, mm"
    )
    args = ap.parse_args()
    print("style     push_mm bias_mm jitter_mm bias_deg jitter_deg  success entered steps")
    for push in (float(p) for p in args.push_mm.split(",")):
        for style in ("feedback", "steady"):
            for err in ERRORS:
                ok, ent, st = run(style, err, episodes=args.episodes, seed=args.seed, push_mm=push)
                print(
                    f"{style:9s} {push:7.1f} {err[0]:7.2f} {err[1]:9.2f} {err[2]:8.1f} "
                    f"{err[3]:10.1f} {ok:8.0%} {ent:7.0%} {st:5.0f}"
                )


if __name__ == "__main__":
    main()
