"""Plots of the simulated rig for ``docs/sim/`` (drawn with OpenCV; matplotlib is not needed).

- ``gelsight_vs_in_hand.png``: GelSight frames for in-hand offsets and yaws of the key;
- ``events_per_ms.png``: Evetac events per ms around contact onset (expert) and a rim catch
  (the GelSight-blind expert);
- ``activation.png``: Evetac activation (mean L1 distance of the 200 Hz event frames to the
  neutral 127 image) over an expert episode of each task.

Run: ``PYTHONPATH=. .venv/bin/python examples/sim_plots.py [--out docs/sim]``.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from mitas_data.functional.activation import frame_activation
from mitas_data.sim import TASKS, make_env


def _label(img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.4) -> None:
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (20, 20, 20), 1, cv2.LINE_AA)


def line_plot(
    series: list[tuple[str, np.ndarray, np.ndarray, tuple[int, int, int]]],
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (720, 300),
) -> np.ndarray:
    """A minimal line chart (BGR image) of (label, x, y, colour) series."""
    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    x0, y0, x1, y1 = 60, 30, w - 20, h - 40
    xs = np.concatenate([s[1] for s in series])
    ys = np.concatenate([s[2] for s in series])
    xmin, xmax = float(xs.min()), float(xs.max())
    ymax = float(ys.max()) * 1.05 or 1.0
    cv2.rectangle(img, (x0, y0), (x1, y1), (0, 0, 0), 1)
    for i in range(5):
        yv = ymax * i / 4
        py = int(y1 - (y1 - y0) * i / 4)
        cv2.line(img, (x0 - 4, py), (x0, py), (0, 0, 0), 1)
        _label(img, f"{yv:.0f}", (5, py + 4), 0.35)
        xv = xmin + (xmax - xmin) * i / 4
        px = int(x0 + (x1 - x0) * i / 4)
        _label(img, f"{xv:.2f}", (px - 12, y1 + 14), 0.35)
    for k, (name, x, y, col) in enumerate(series):
        qx = x0 + (x - xmin) / max(xmax - xmin, 1e-9) * (x1 - x0)
        qy = y1 - y / ymax * (y1 - y0)
        pts = np.stack([qx, qy], axis=1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, col, 1, cv2.LINE_AA)
        _label(img, name, (x0 + 10, y0 + 16 + 14 * k), 0.4)
        cv2.line(img, (x0 + 2, y0 + 12 + 14 * k), (x0 + 8, y0 + 12 + 14 * k), col, 2)
    _label(img, title, (x0, 20), 0.5)
    _label(img, xlabel, (w // 2 - 40, h - 8))
    _label(img, ylabel, (x0 + 4, y1 - 6), 0.35)
    return img


def gelsight_montage() -> np.ndarray:
    env = make_env("key_insertion", seed=0)
    rows = []
    for yaw in (-12.0, 0.0, 12.0):
        row = []
        for du in (-3.0, 0.0, 3.0):
            env.reset(seed=1, in_hand=(4.0 + du, 0.0, math.radians(yaw)))
            img = env.step(np.zeros(4)).samples["gelsight"][0][1][..., ::-1].copy()
            img = cv2.resize(img, None, fx=2, fy=2, interpolation=cv2.INTER_NEAREST)
            cv2.putText(
                img,
                f"u {du:+.0f} mm  yaw {yaw:+.0f} deg",
                (6, 16),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                (255, 255, 255),
                1,
                cv2.LINE_AA,
            )
            row.append(img)
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)


def _events_around(know_in_hand: bool, seed: int, *, catch: bool) -> tuple[np.ndarray, np.ndarray]:
    """Events per ms in a 400 ms window around the first contact (or first rim catch)."""
    env = make_env("key_insertion", seed=0)
    env.reset(seed=seed)
    counts: list[tuple[int, int]] = []
    hit = None
    for _ in range(env.task.max_steps):
        r = env.step(env.expert_action(know_in_hand=know_in_hand))
        counts += [(t, len(ev)) for t, ev in r.samples["evetac"]]
        touched = getattr(env.task, "mode", "") == "caught" if catch else env.task.force_n > 0.05
        if hit is None and touched:
            hit = counts[-1][0]
        if r.done or (hit is not None and counts[-1][0] > hit + 200_000_000):
            break
    t = np.array([c[0] for c in counts], np.int64)
    n = np.array([c[1] for c in counts], float)
    ref = hit if hit is not None else int(t[len(t) // 2])
    sel = (t >= ref - 200_000_000) & (t < ref + 200_000_000)
    return (t[sel] - ref) / 1e9, n[sel]


def activation_curves() -> list[tuple[str, np.ndarray, np.ndarray]]:
    out = []
    for task in TASKS:
        env = make_env(task, seed=0)
        env.reset(seed=2)
        ts, frames = [], []
        while True:
            r = env.step(env.expert_action())
            for t, f in r.samples["evetac_frames"]:
                ts.append(t)
                frames.append(f)
            if r.done:
                break
        secs = (np.array(ts) - ts[0]) / 1e9
        out.append((task, secs, frame_activation(np.stack(frames))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/sim"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(args.out / "gelsight_vs_in_hand.png"), gelsight_montage())
    on_t, on_n = _events_around(True, 11, catch=False)
    ca_t, ca_n = _events_around(False, 11, catch=True)
    plot = np.concatenate(
        [
            line_plot(
                [("contact onset (expert)", on_t, on_n, (200, 80, 20))],
                "Evetac events per ms around contact onset",
                "time from the end of the step that touched [s]",
                "ev/ms",
            ),
            line_plot(
                [("rim catch (GelSight-blind expert)", ca_t, ca_n, (30, 30, 200))],
                "Evetac events per ms around a rim catch",
                "time from the end of the step that caught [s]",
                "ev/ms",
            ),
        ],
        axis=0,
    )
    cv2.imwrite(str(args.out / "events_per_ms.png"), plot)
    colours = [(200, 80, 20), (30, 150, 30), (30, 30, 200)]
    curves = [(n, t, a, colours[i % 3]) for i, (n, t, a) in enumerate(activation_curves())]
    cv2.imwrite(
        str(args.out / "activation.png"),
        line_plot(
            curves,
            "Evetac activation (L1 to the 127 image), expert episodes",
            "time [s]",
            "mean |frame - 127|",
        ),
    )
    print(f"wrote {args.out}/gelsight_vs_in_hand.png, events_per_ms.png, activation.png")


if __name__ == "__main__":
    main()
