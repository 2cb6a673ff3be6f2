"""A two-panel line plot drawn with OpenCV (no matplotlib): attention per modality over time
with contact phases shaded, and the Evetac activation beneath."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

BGR = tuple[int, int, int]
FONT = cv2.FONT_HERSHEY_SIMPLEX
#: line colours (BGR) of vision, GelSight, Evetac, as in the Rerun views
SERIES_COLORS: tuple[BGR, ...] = ((200, 110, 30), (40, 160, 40), (30, 30, 220))
PHASE_COLORS: dict[str, BGR] = {"reach": (250, 238, 222), "contact": (205, 232, 255)}


@dataclass(frozen=True, kw_only=True, slots=True)
class PlotStyle:
    """Canvas size and margins, pixels."""

    width: int = 1200
    height: int = 640
    left: int = 80
    right: int = 30
    top: int = 80
    gap: int = 60
    bottom: int = 60
    split: float = 0.68  # share of the plot height given to the top panel


def _nice_ticks(lo: float, hi: float, n: int = 6) -> NDArray[np.float64]:
    span = max(hi - lo, 1e-12)
    raw = span / n
    mag = 10 ** np.floor(np.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=raw)
    return np.arange(np.ceil(lo / step) * step, hi + step * 1e-6, step)


class _Panel:
    def __init__(self, img: NDArray[np.uint8], x0: int, y0: int, x1: int, y1: int) -> None:
        self.img, self.x0, self.y0, self.x1, self.y1 = img, x0, y0, x1, y1
        self.xlim = (0.0, 1.0)
        self.ylim = (0.0, 1.0)

    def px(self, x: NDArray[np.float64], y: NDArray[np.float64]) -> NDArray[np.int32]:
        (a, b), (c, d) = self.xlim, self.ylim
        u = self.x0 + (x - a) / max(b - a, 1e-12) * (self.x1 - self.x0)
        v = self.y1 - (y - c) / max(d - c, 1e-12) * (self.y1 - self.y0)
        return np.stack([u, v], axis=-1).round().astype(np.int32)

    def shade(self, x_from: float, x_to: float, color: BGR) -> None:
        p = self.px(np.array([x_from, x_to]), np.array(self.ylim))
        cv2.rectangle(self.img, (int(p[0, 0]), self.y0), (int(p[1, 0]), self.y1), color, -1)

    def axes(self, xlabel: str, ylabel: str, *, x_ticks: bool = True) -> None:
        grid = (225, 225, 225)
        for t in _nice_ticks(*self.ylim, n=5):
            ((_, v),) = self.px(np.array([self.xlim[0]]), np.array([t]))
            cv2.line(self.img, (self.x0, int(v)), (self.x1, int(v)), grid, 1)
            label = f"{t:g}"
            (tw, th), _ = cv2.getTextSize(label, FONT, 0.45, 1)
            cv2.putText(
                self.img,
                label,
                (self.x0 - tw - 8, int(v) + th // 2),
                FONT,
                0.45,
                (60, 60, 60),
                1,
                cv2.LINE_AA,
            )
        for t in _nice_ticks(*self.xlim, n=10):
            ((u, _),) = self.px(np.array([t]), np.array([self.ylim[0]]))
            cv2.line(self.img, (int(u), self.y1), (int(u), self.y1 + 5), (60, 60, 60), 1)
            if x_ticks:
                label = f"{t:g}"
                (tw, th), _ = cv2.getTextSize(label, FONT, 0.45, 1)
                cv2.putText(
                    self.img,
                    label,
                    (int(u) - tw // 2, self.y1 + th + 10),
                    FONT,
                    0.45,
                    (60, 60, 60),
                    1,
                    cv2.LINE_AA,
                )
        cv2.rectangle(self.img, (self.x0, self.y0), (self.x1, self.y1), (90, 90, 90), 1)
        if xlabel:
            (tw, _), _ = cv2.getTextSize(xlabel, FONT, 0.5, 1)
            cv2.putText(
                self.img,
                xlabel,
                ((self.x0 + self.x1 - tw) // 2, self.y1 + 45),
                FONT,
                0.5,
                (30, 30, 30),
                1,
                cv2.LINE_AA,
            )
        cv2.putText(
            self.img, ylabel, (self.x0, self.y0 - 10), FONT, 0.5, (30, 30, 30), 1, cv2.LINE_AA
        )

    def line(
        self, x: NDArray[np.float64], y: NDArray[np.float64], color: BGR, width: int = 2
    ) -> None:
        if len(x) == 0:
            return
        pts = self.px(np.asarray(x, np.float64), np.clip(y, *self.ylim))
        cv2.polylines(self.img, [pts.reshape(-1, 1, 2)], False, color, width, cv2.LINE_AA)

    def dashed(self, y: float, color: BGR) -> None:
        ((_, v),) = self.px(np.array([self.xlim[0]]), np.array([y]))
        for u in range(self.x0, self.x1, 12):
            cv2.line(self.img, (u, int(v)), (min(u + 6, self.x1), int(v)), color, 1, cv2.LINE_AA)


def attention_plot(
    times_s: NDArray[np.float64],
    shares: NDArray[np.float64],
    names: Sequence[str],
    *,
    activation_s: NDArray[np.float64],
    activation: NDArray[np.floating],
    threshold: float,
    intervals: Sequence[tuple[str, float, float]],
    title: str,
    activation_label: str = "Evetac activation",
    style: PlotStyle | None = None,
) -> NDArray[np.uint8]:
    """BGR image (height, width, 3): ``shares`` (N, M) over ``times_s`` (N,) with the phase
    ``intervals`` (name, start s, end s) shaded, and ``activation`` with its ``threshold``."""
    st = style or PlotStyle()
    img = np.full((st.height, st.width, 3), 255, np.uint8)
    inner = st.height - st.top - st.bottom - st.gap
    y_split = st.top + int(inner * st.split)
    top = _Panel(img, st.left, st.top, st.width - st.right, y_split)
    bot = _Panel(img, st.left, y_split + st.gap, st.width - st.right, st.height - st.bottom)
    ends = [v for v in (times_s, activation_s) if len(v)]
    t_lo = min(float(v.min()) for v in ends) if ends else 0.0
    t_hi = max(float(v.max()) for v in ends) if ends else 1.0
    for p in (top, bot):
        p.xlim = (t_lo, t_hi if t_hi > t_lo else t_lo + 1.0)
    top.ylim = (0.0, 1.0)
    a_hi = float(np.max(activation)) if len(activation) else 1.0
    bot.ylim = (0.0, max(a_hi, threshold, 1e-6) * 1.1)
    for name, a, b in intervals:
        color = PHASE_COLORS.get(name)
        if color is not None:
            top.shade(a, b, color)
            bot.shade(a, b, color)
    top.axes("", "attention share", x_ticks=False)
    bot.axes("time (s)", activation_label)
    for k in range(len(names)):
        top.line(times_s, shares[:, k], SERIES_COLORS[k % len(SERIES_COLORS)])
    bot.line(activation_s, np.asarray(activation, np.float64), (0, 140, 255), 1)
    bot.dashed(threshold, (80, 80, 80))
    cv2.putText(img, title, (st.left, 26), FONT, 0.65, (20, 20, 20), 1, cv2.LINE_AA)
    # legend: series, then shaded phases
    x = st.width - st.right - 10
    items: list[tuple[str, BGR, bool]] = [
        (n, SERIES_COLORS[k % len(SERIES_COLORS)], False) for k, n in enumerate(names)
    ]
    items += [(f"{n} phase", c, True) for n, c in PHASE_COLORS.items()]
    for label, color, box in reversed(items):
        (tw, _th), _ = cv2.getTextSize(label, FONT, 0.5, 1)
        x -= tw
        cv2.putText(img, label, (x, 54), FONT, 0.5, (30, 30, 30), 1, cv2.LINE_AA)
        x -= 30
        if box:
            cv2.rectangle(img, (x, 42), (x + 24, 56), color, -1)
            cv2.rectangle(img, (x, 42), (x + 24, 56), (150, 150, 150), 1)
        else:
            cv2.line(img, (x, 49), (x + 24, 49), color, 3, cv2.LINE_AA)
        x -= 18
    return img
