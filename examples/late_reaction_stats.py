"""What a late reaction to touch puts in the demos: catches, slide-ins, caught steps.

Runs the key-insertion expert (DART noise 0.2 mm / 0.3°, kicks 0.1 / 0.6 mm / 4°, as the
evidence recipes) on the same resets for each late-reaction setting, without writing files, and
counts per setting: successes, episodes whose key the rim caught, catches, *slide-ins* (a caught
key that drops into the keyway while still pressed, i.e. swept across the lock face into the
entry) and the control steps spent caught (the states whose labels are the expert's back-off).

Run: ``PYTHONPATH=. .venv/bin/python examples/late_reaction_stats.py --episodes 100``.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from mitas_data.sim import DemoNoise
from mitas_data.sim.record import _run_episode, episode_seed, make_env

SETTINGS = {  # name: (late_steps, late_press)
    "prompt": (0, False),
    "late2": (2, False),
    "late6": (6, False),
    "press6": (6, True),
    "press8": (8, True),
}


def stats(name: str, episodes: int, seed: int) -> dict[str, Any]:
    late, press = SETTINGS[name]
    noise = DemoNoise(
        mm=0.2,
        deg=0.3,
        kick_rate=0.1,
        kick_mm=0.6,
        kick_deg=4.0,
        late_steps=late,
        late_press=press,
    )
    env = make_env("key_insertion", seed=seed)
    step = env.step
    n = {"catches": 0, "slide_ins": 0, "caught_steps": 0}

    def counted(action: np.ndarray, **kw: bool) -> Any:
        before = env.task.mode  # type: ignore[attr-defined]
        out = step(action, **kw)
        after = env.task.mode  # type: ignore[attr-defined]
        n["caught_steps"] += after == "caught"
        n["slide_ins"] += before == "caught" and after == "inserted"
        n["catches"] += before != "caught" and after == "caught"
        return out

    env.step = counted  # type: ignore[method-assign]
    ok = caught_eps = 0
    steps = []
    for i in range(episodes):
        c0 = n["catches"]
        success, k, _ = _run_episode(env, None, episode_seed(seed, i), None, None, noise, None)
        ok += success
        caught_eps += n["catches"] > c0
        steps.append(k)
    return {
        "setting": name,
        "success": ok,
        "episodes_caught": caught_eps,
        **n,
        "median_steps": float(np.median(steps)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0, help="dataset seed of the resets (0)")
    ap.add_argument("--settings", default=",".join(SETTINGS))
    args = ap.parse_args()
    print(
        f"| setting | success | episodes caught | catches | slide-ins | caught steps | "
        f"median steps |  ({args.episodes} resets, seed {args.seed})"
    )
    print("|---|---|---|---|---|---|---|")
    for name in args.settings.split(","):
        s = stats(name, args.episodes, args.seed)
        print(
            f"| {name} | {s['success']}/{args.episodes} | {s['episodes_caught']} | "
            f"{s['catches']} | {s['slide_ins']} | {s['caught_steps']} | {s['median_steps']:g} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
