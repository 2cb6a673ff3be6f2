"""Where does each approach of a key-insertion rollout meet the lock, and what follows?

Replays every episode file in each ``FOLDER`` (rollouts of ``mitas eval RUN --sim``: the
recorded actions are the executed ones) in a fresh simulated rig reset with the episode's seed,
which reproduces it exactly (the replayed outcome and rim-catch count are checked against the
recorded ones), and reads the privileged state the files do not hold. Each arrival of the key
at the wall is an *attempt*: its tip's lateral error and yaw error w.r.t. the keyway at the
first contact, and whether it entered. Printed per folder: attempts per rollout, the share of
first and of later attempts that enter, and the median |lateral| and |yaw| error at the first
contact (the key enters only within ``CLEARANCE_MM + CHAMFER_MM`` = 0.65 mm and 5°).

A second table follows what happens inside the keyway, over the rollouts whose key entered:
how many succeed, the median |yaw error| at entry and at its largest while inserted, the median
yaw the policy commanded while inserted (the sum of |dyaw|), and how many turned the key past
5° there (success needs < 2° at 12 mm depth).

Run: ``PYTHONPATH=. .venv/bin/python examples/contact_trace.py FOLDER [FOLDER ...]``.
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mitas_data.episode.reader import EpisodeReader
from mitas_data.sim import make_env
from mitas_data.sim.tasks.key_insertion import CHAMFER_MM, CLEARANCE_MM, KeyInsertion


@dataclass
class Attempt:
    """One arrival at the wall: tip errors at the first contact (mm, deg) and its outcome."""

    lateral_mm: float
    yaw_deg: float
    entered: bool


@dataclass
class Trace:
    success: bool
    attempts: list[Attempt] = field(default_factory=list)
    entry_yaw_deg: float = math.nan  # |yaw error| when the key first entered
    max_yaw_inside_deg: float = 0.0  # largest |yaw error| while inserted
    dyaw_inside_deg: float = 0.0  # sum of |commanded dyaw| on steps that began inserted


def replay(path: Path) -> Trace:
    """Replay one rollout file; a :class:`Trace` of its attempts."""
    with EpisodeReader(path) as ep:
        seed = int(ep.info.extra["seed"])
        actions = ep.read_actions()
        success, outcome = bool(ep.success), dict(ep.outcome or {})
    env = make_env("key_insertion", seed=0)
    env.reset(seed=seed)
    task = env.task
    if not isinstance(task, KeyInsertion):
        raise SystemExit(f"{path}: not a key_insertion episode")
    trace, touching = Trace(success), False
    for a in actions.delta:
        mode_before = task.mode
        if mode_before == "inserted":
            trace.dyaw_inside_deg += abs(math.degrees(float(a[3])))
        env.step(a)
        if task.mode == "inserted":
            yaw_now = abs(math.degrees(task.errors(task.ee)[3]))
            if math.isnan(trace.entry_yaw_deg):
                trace.entry_yaw_deg = yaw_now
            trace.max_yaw_inside_deg = max(yaw_now, trace.max_yaw_inside_deg)
        touch = task.mode != "free"
        if touch and not touching:  # an arrival: the first contact of this attempt
            _, ey, _, eyaw = task.errors(task.ee)
            trace.attempts.append(Attempt(abs(ey), abs(math.degrees(eyaw)), False))
        if task.mode == "inserted" and mode_before != "inserted" and trace.attempts:
            trace.attempts[-1].entered = True
        touching = touch
    if str(task.catches) != outcome.get("rim_catches") or task.success() != success:
        raise SystemExit(f"{path}: the replay diverged from the recording (catches or outcome)")
    return trace


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", type=Path, nargs="+")
    args = ap.parse_args(argv)
    entry = CLEARANCE_MM + CHAMFER_MM
    print(
        "| folder | rollouts | successes | attempts per rollout | first attempts entering "
        "| later attempts entering | first contact: median abs lateral mm (within "
        f"{entry:g}) | median abs yaw ° |"
    )
    print("|---|---|---|---|---|---|---|---|")
    inside: list[str] = []
    for folder in args.folders:
        traces = [replay(p) for p in sorted(folder.glob("*.mcap"))]
        went_in = [t for t in traces if not math.isnan(t.entry_yaw_deg)]
        if went_in:
            med = {
                k: float(np.median([getattr(t, k) for t in went_in]))
                for k in ("entry_yaw_deg", "max_yaw_inside_deg", "dyaw_inside_deg")
            }
            turned = sum(t.max_yaw_inside_deg > 5.0 for t in went_in)
            inside.append(
                f"| {folder} | {len(went_in)} | {sum(t.success for t in went_in)} "
                f"| {med['entry_yaw_deg']:.2f} | {med['max_yaw_inside_deg']:.2f} "
                f"| {med['dyaw_inside_deg']:.1f} | {turned} |"
            )
        first = [t.attempts[0] for t in traces if t.attempts]
        later = [a for t in traces for a in t.attempts[1:]]
        lat = np.array([a.lateral_mm for a in first])
        yaw = np.array([a.yaw_deg for a in first])
        n_att = sum(len(t.attempts) for t in traces)

        def share(xs: list[Attempt]) -> str:
            return f"{sum(a.entered for a in xs)}/{len(xs)}"

        print(
            f"| {folder} | {len(traces)} | {sum(t.success for t in traces)} "
            f"| {n_att / max(len(traces), 1):.2f} | {share(first)} | {share(later)} "
            f"| {np.median(lat):.2f} ({np.mean(lat <= entry):.2f}) | {np.median(yaw):.2f} |"
        )
    print(
        "\n| folder | rollouts that entered | successes | median abs yaw ° at entry "
        "| median of the largest abs yaw ° inside | median commanded abs dyaw ° inside "
        "| turned past 5° inside |"
    )
    print("|---|---|---|---|---|---|---|")
    print("\n".join(inside))


if __name__ == "__main__":
    main()
