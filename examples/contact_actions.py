"""How large are a policy's (or the expert's) per-step actions once the tool is at the contact?

For every episode file in each ``FOLDER`` (rollouts of ``mitas eval RUN --sim``, or recorded
demonstrations), keep the control steps whose end-effector x (the approach axis of the sim's
tasks: the wall or board lies along +x) is within ``--band`` mm of the episode's largest x, and
print the median and 90th percentile of |dy|, |dz| (mm) and |dyaw| (degrees) of the recorded
actions there. A policy whose contact actions are several times the expert's presses the tool on
the walls it should slide along (docs/evidence/key_insertion-compand/ANALYSIS.md).

Run: ``PYTHONPATH=. .venv/bin/python examples/contact_actions.py FOLDER [FOLDER ...]``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from mitas_data.episode.reader import EpisodeReader


def contact_actions(folder: Path, band_mm: float) -> dict[str, np.ndarray]:
    """|dy|, |dz| (mm) and |dyaw| (deg) of the steps within ``band_mm`` of each episode's
    deepest x, over every episode of ``folder``."""
    out: dict[str, list[np.ndarray]] = {"dy": [], "dz": [], "dyaw": []}
    for path in sorted(folder.glob("*.mcap")):
        with EpisodeReader(path) as ep:
            poses, actions = ep.read_poses(), ep.read_actions()
        if len(actions.times) == 0:
            continue
        x = np.interp(actions.times, poses.times, poses.position[:, 0]) * 1e3
        near = x > x.max() - band_mm
        out["dy"].append(np.abs(actions.delta[near, 1]) * 1e3)
        out["dz"].append(np.abs(actions.delta[near, 2]) * 1e3)
        out["dyaw"].append(np.degrees(np.abs(actions.delta[near, 3])))
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in out.items()}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("folders", type=Path, nargs="+")
    ap.add_argument("--band", type=float, default=2.0, help="mm from the deepest x (default 2)")
    args = ap.parse_args(argv)
    cols = ("median abs dy mm (p90)", "median abs dz mm (p90)", "median abs dyaw ° (p90)")
    print("| folder | steps | " + " | ".join(cols) + " |")
    print("|---|---|---|---|---|")
    for folder in args.folders:
        a = contact_actions(folder, args.band)
        if not len(a["dy"]):
            print(f"| {folder} | 0 | | | |")
            continue
        cells = [f"{np.median(v):.2f} ({np.percentile(v, 90):.2f})" for v in a.values()]
        print(f"| {folder} | {len(a['dy'])} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
