"""Where in the grasp distribution does a policy succeed? Success per bin of the in-hand pose.

Reads the ``eval_sim.json`` of ``mitas eval RUN --sim`` (one per ``LABEL=FILE``), whose
rollouts record the privileged in-hand pose each reset drew, and prints the successes per bin of
|in-hand yaw| (degrees) and of in-hand offset u (mm) for each, with 95 % Wilson intervals; with
``--plot PNG`` also draws them. A vision-only policy that succeeds only where the grasp is
near nominal is blind to it; one that succeeds across the bins reads it
(docs/evidence/key_insertion-rigid1600/ANALYSIS.md).

Run: ``PYTHONPATH=. .venv/bin/python examples/success_by_grasp.py V=runs/a/eval_sim.json
V+G+E=runs/b/eval_sim.json --plot out.png``.
"""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from mitas_data.evaluation.closed_loop import wilson_interval

YAW_BINS_DEG = (0.0, 2.5, 5.0, 7.5, 10.0, 20.0)
U_BINS_MM = (-10.0, 2.0, 4.0, 6.0, 10.0)


def binned(path: Path) -> dict[str, list[tuple[str, int, int]]]:
    """(bin label, successes, rollouts) per bin of |in-hand yaw| and of in-hand u."""
    rollouts = json.loads(path.read_text())["rollouts"]
    ok = np.array([bool(r["success"]) for r in rollouts])
    yaw = np.abs([float(r["in_hand_yaw_deg"]) for r in rollouts])
    u = np.array([float(r["in_hand_u_mm"]) for r in rollouts])
    out: dict[str, list[tuple[str, int, int]]] = {}
    for name, x, edges in (("|yaw| deg", yaw, YAW_BINS_DEG), ("u mm", u, U_BINS_MM)):
        rows = []
        for lo, hi in itertools.pairwise(edges):
            m = (x >= lo) & (x < hi)
            rows.append((f"{lo:g}–{hi:g}", int(ok[m].sum()), int(m.sum())))
        out[name] = rows
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=FILE", help="an eval_sim.json per label")
    ap.add_argument("--plot", type=Path, default=None, help="write a bar chart here (PNG)")
    args = ap.parse_args(argv)
    tables = {}
    for item in args.runs:
        label, _, file = item.partition("=")
        tables[label] = binned(Path(file))
    quantities = list(next(iter(tables.values())))
    for q in quantities:
        print(f"| {q} | " + " | ".join(tables) + " |")
        print("|---" * (len(tables) + 1) + "|")
        for i, (bin_label, _, _) in enumerate(next(iter(tables.values()))[q]):
            cells = []
            for t in tables.values():
                _, k, n = t[q][i]
                lo, hi = wilson_interval(k, n)
                cells.append(f"{k}/{n} [{lo:.0%}, {hi:.0%}]")
            print(f"| {bin_label} | " + " | ".join(cells) + " |")
        print()
    if args.plot is not None:
        plot_bars(tables, args.plot)
        print(f"wrote {args.plot}")


COLOURS = ((200, 90, 40), (40, 140, 60), (40, 60, 200), (150, 60, 150))  # BGR
BLACK = (0, 0, 0)


def _text(
    img: np.ndarray,
    text: str,
    org: tuple[int, int],
    scale: float,
    colour: tuple[int, int, int] = BLACK,
) -> None:
    import cv2

    cv2.putText(img, text, org, 0, scale, colour, 1, cv2.LINE_AA)


def plot_bars(tables: dict[str, dict[str, list[tuple[str, int, int]]]], path: Path) -> None:
    """One panel per binned quantity: the success rate per bin and label, Wilson whiskers."""
    import cv2

    quantities = list(next(iter(tables.values())))
    pw, ph, pad = 460, 300, 46
    img = np.full((ph, pw * len(quantities), 3), 255, np.uint8)

    def y_of(rate: float) -> int:  # pixel row of a success rate in [0, 1]
        return int(ph - pad - rate * (ph - 2 * pad))

    for qi, q in enumerate(quantities):
        x0 = qi * pw
        cv2.rectangle(img, (x0 + pad, pad), (x0 + pw - 10, ph - pad), BLACK, 1)
        for r in (0.0, 0.5, 1.0):
            _text(img, f"{r:.1f}", (x0 + 8, y_of(r) + 4), 0.4)
        rows0 = next(iter(tables.values()))[q]
        slot = (pw - 10 - pad) / len(rows0)
        bar = slot * 0.8 / len(tables)
        for b, (bin_label, _, _) in enumerate(rows0):
            xc = x0 + pad + int((b + 0.5) * slot)
            _text(img, bin_label.replace("–", "-"), (xc - 18, ph - pad + 16), 0.38)
            for j, t in enumerate(tables.values()):
                _, k, n = t[q][b]
                if n == 0:
                    continue
                lo, hi = wilson_interval(k, n)
                xl = int(xc - slot * 0.4 + j * bar)
                col = COLOURS[j % len(COLOURS)]
                cv2.rectangle(img, (xl, y_of(k / n)), (int(xl + bar) - 2, y_of(0)), col, -1)
                xm = int(xl + bar / 2)
                cv2.line(img, (xm, y_of(lo)), (xm, y_of(hi)), BLACK, 1, cv2.LINE_AA)
        _text(img, f"success per in-hand {q} bin", (x0 + pad, pad - 24), 0.5)
        for j, label in enumerate(tables):
            _text(img, label, (x0 + pad + 90 * j, pad - 8), 0.45, COLOURS[j % len(COLOURS)])
    cv2.imwrite(str(path), img)


if __name__ == "__main__":
    main()
