"""Does a key-insertion policy know the in-hand yaw before it touches the lock?

For every episode file in each ``FOLDER`` (rollouts of ``mitas eval RUN --sim``, or recorded
demonstrations of ``key_insertion``), take the end-effector yaw at the first pose whose x puts
the key's tip ``--before`` mm in front of the wall (at the task's nominal grasp), before any
contact, and compare it with the episode's privileged in-hand yaw: a policy that reads the grasp
turns the hand by minus the in-hand yaw (slope 1, correlation 1), a blind one does not (0). The
key enters only within ``ENTRY_YAW_RAD`` (5°) of the keyway; the last column is the fraction of
approaches already within it. A blind policy's later successes come from what it does after
contact (docs/evidence/key_insertion-late800/ANALYSIS.md).

Run: ``PYTHONPATH=. .venv/bin/python examples/approach_yaw.py FOLDER [FOLDER ...]``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from mitas_data.data.privileged import privileged_targets
from mitas_data.episode.reader import EpisodeReader
from mitas_data.sim.tasks.key_insertion import ENTRY_YAW_RAD, TIP_MM, WALL_X_MM, KeyInsertion


def approach_yaw(folder: Path, before_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(in-hand yaw, end-effector yaw) in degrees at the approach, one pair per episode of
    ``folder`` that reaches it."""
    u0 = KeyInsertion.nominal_in_hand[0]
    x_gate = WALL_X_MM - (u0 + TIP_MM) - before_mm  # EE x (mm) with the tip before_mm out
    paths = sorted(folder.glob("*.mcap"))
    in_hand = privileged_targets(paths, ["in_hand_yaw_deg"])[:, 0]
    keep, ee = [], []
    for k, path in enumerate(paths):
        with EpisodeReader(path) as ep:
            poses = ep.read_poses()
        i = np.flatnonzero(poses.position[:, 0] * 1e3 > x_gate)
        if len(i):
            keep.append(k)
            ee.append(math.degrees(float(poses.yaw[i[0]])))
    return in_hand[keep], np.asarray(ee)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--before", type=float, default=8.0, help="mm of tip before the wall (8)")
    args = ap.parse_args(argv)
    entry = math.degrees(ENTRY_YAW_RAD)
    print(
        "| folder | episodes | corr(EE yaw, -in-hand yaw) | slope | rms yaw error ° "
        f"| within {entry:g}° |"
    )
    print("|---|---|---|---|---|---|")
    for folder in args.folders:
        ih, ee = approach_yaw(folder, args.before)
        if len(ih) < 3:
            print(f"| {folder} | {len(ih)} | | | | |")
            continue
        err = ee + ih  # the key's yaw error w.r.t. the keyway (deg)
        corr = float(np.corrcoef(-ih, ee)[0, 1])
        slope = float(np.polyfit(-ih, ee, 1)[0])
        rms = float(np.sqrt(np.mean(err**2)))
        within = float(np.mean(np.abs(err) <= entry))
        print(f"| {folder} | {len(ih)} | {corr:+.2f} | {slope:+.2f} | {rms:.2f} | {within:.2f} |")


if __name__ == "__main__":
    main()
