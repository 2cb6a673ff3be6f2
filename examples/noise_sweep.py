"""How much of a policy's success is its sampling? Success against the flow's start-noise scale.

Reads ``eval_sim.json`` files of ``mitas eval RUN --sim --noise-scale S`` (each records its
``noise_scale``; one per ``LABEL=FILE``, several scales per label) and prints, per label and
scale: successes with the 95 % Wilson interval, the rollouts whose key entered the keyway
(``max_depth_mm`` > 0), those that entered and still failed (jammed inside), the rim catches
per rollout and the median number of 15 Hz control steps a successful rollout took. With
``--plot PNG`` it also draws success against the scale, one line per label.

A policy whose successes come from retrying at random draws of its chunk loses them as the
noise shrinks; on ``key_insertion`` every sensor set does, the blind one most
(docs/evidence/key_insertion-noise-scale/ANALYSIS.md).

Run: ``PYTHONPATH=. .venv/bin/python examples/noise_sweep.py V=runs/a/eval_sim.json
V=runs/b/eval_sim.json V+G+E=runs/c/eval_sim.json --plot out.png``.
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mitas_data.evaluation.closed_loop import wilson_interval


@dataclass(frozen=True, slots=True)
class SweepPoint:
    """One evaluation: its label, start-noise scale and outcome counts."""

    label: str
    scale: float
    rollouts: int
    successes: int
    entered: int  # the key went into the keyway at least once
    jammed: int  # entered and did not succeed
    rim_catches: float  # per rollout
    steps_to_success: float  # median control steps (15 Hz) of the successful rollouts; nan: none

    @property
    def ci95(self) -> tuple[float, float]:
        return wilson_interval(self.successes, self.rollouts)


def sweep_point(label: str, path: Path) -> SweepPoint:
    """The counts of one ``eval_sim.json`` (a file without ``noise_scale`` was sampled at 1)."""
    js = json.loads(path.read_text())
    rs = js["rollouts"]
    ok = [bool(r["success"]) for r in rs]
    entered = [float(r["max_depth_mm"]) > 0 for r in rs]
    return SweepPoint(
        label,
        float(js.get("noise_scale", 1.0)),
        len(rs),
        sum(ok),
        sum(entered),
        sum(e and not s for e, s in zip(entered, ok, strict=True)),
        float(np.mean([float(r["rim_catches"]) for r in rs])),
        float(np.median([int(r["steps"]) for r in rs if r["success"]])) if any(ok) else np.nan,
    )


def table(points: list[SweepPoint]) -> str:
    """A markdown table, labels in the order given, scales ascending."""
    lines = [
        "| policy | start-noise scale | success | entered the keyway | entered, failed "
        "| rim catches per rollout | steps to success (median) |",
        "|---|---|---|---|---|---|---|",
    ]
    labels = list(dict.fromkeys(p.label for p in points))
    for label in labels:
        for p in sorted((p for p in points if p.label == label), key=lambda p: p.scale):
            lo, hi = p.ci95
            lines.append(
                f"| {p.label} | {p.scale:g} | {p.successes}/{p.rollouts} = "
                f"{p.successes / p.rollouts:.0%} [{lo:.0%}, {hi:.0%}] | {p.entered} | {p.jammed} "
                f"| {p.rim_catches:.2f} | {p.steps_to_success:.0f} |"
            )
    return "\n".join(lines)


COLOURS = ((200, 90, 40), (40, 140, 60), (40, 60, 200), (150, 60, 150))  # BGR
BLACK = (0, 0, 0)


def plot(points: list[SweepPoint], path: Path) -> None:
    """Success rate against the start-noise scale, one line per label, Wilson whiskers."""
    import cv2

    w, h, pad = 560, 360, 56
    img = np.full((h, w, 3), 255, np.uint8)
    smax = max(p.scale for p in points) or 1.0

    def xy(scale: float, rate: float) -> tuple[int, int]:
        return (
            int(pad + scale / smax * (w - 2 * pad)),
            int(h - pad - rate * (h - 2 * pad)),
        )

    def text(s: str, org: tuple[int, int], col: tuple[int, int, int] = BLACK) -> None:
        cv2.putText(img, s, org, 0, 0.42, col, 1, cv2.LINE_AA)

    cv2.rectangle(img, (pad, pad), (w - pad, h - pad), BLACK, 1)
    for r in (0.0, 0.25, 0.5, 0.75, 1.0):
        x, y = xy(0, r)
        text(f"{r:.2f}", (x - 40, y + 4))
    for s in sorted({p.scale for p in points}):
        x, y = xy(s, 0)
        text(f"{s:g}", (x - 6, y + 18))
    text("start-noise scale (mitas eval --noise-scale)", (pad + 90, h - 14))
    text("closed-loop success, 95 % Wilson interval", (pad, pad - 20))
    for j, label in enumerate(dict.fromkeys(p.label for p in points)):
        col = COLOURS[j % len(COLOURS)]
        mine = sorted((p for p in points if p.label == label), key=lambda p: p.scale)
        pts = [xy(p.scale, p.successes / p.rollouts) for p in mine]
        for a, b in itertools.pairwise(pts):
            cv2.line(img, a, b, col, 2, cv2.LINE_AA)
        for p, (x, y) in zip(mine, pts, strict=True):
            lo, hi = p.ci95
            cv2.line(img, (x, xy(0, lo)[1]), (x, xy(0, hi)[1]), col, 1, cv2.LINE_AA)
            cv2.circle(img, (x, y), 4, col, -1, cv2.LINE_AA)
        text(label, (w - pad + 6, pts[-1][1] + 4), col)
    cv2.imwrite(str(path), img)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=FILE", help="an eval_sim.json per point")
    ap.add_argument("--plot", type=Path, default=None, help="write the chart here (PNG)")
    args = ap.parse_args(argv)
    points = []
    for item in args.runs:
        label, _, file = item.partition("=")
        points.append(sweep_point(label, Path(file)))
    print(table(points))
    if args.plot is not None:
        plot(points, args.plot)
        print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
