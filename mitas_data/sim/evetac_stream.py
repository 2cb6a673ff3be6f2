"""Evetac stream of the rig: grasp state per tick -> dot displacements -> events and frames."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.functional.events import integrate_frames
from mitas_data.sim.config import NS_PER_MS, EvetacConfig
from mitas_data.sim.evetac import DotPattern, EventCamera, noise_events, to_event_array
from mitas_data.sim.meshes import HeightMapCaster
from mitas_data.sim.tasks.base import Tick

_EMPTY = np.empty(0, EVENT_DTYPE)


class EvetacStream:
    """Stateful Evetac: call ``reset`` at episode start, then ``step`` once per control period."""

    def __init__(
        self,
        cfg: EvetacConfig,
        caster: HeightMapCaster,
        *,
        gelsight_indent: float,
        frame_period_ns: int = 5 * NS_PER_MS,
    ) -> None:
        self.cfg = cfg
        self.cfg_frame_ns = frame_period_ns
        self.pattern = DotPattern(cfg)
        self._caster = caster
        self._indent = gelsight_indent
        c = self.pattern.centres
        # dot positions on the pad plane (mm from the pad centre); rows run along +v
        self._du = (c[:, 0] - (cfg.width - 1) / 2) * cfg.mm_per_px
        self._dv = (c[:, 1] - (cfg.height - 1) / 2) * cfg.mm_per_px
        fp = np.random.default_rng(0xD07)
        ang = fp.uniform(0, 2 * np.pi, len(c))
        self._slip_dir = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # edge micro-slip directions
        self.camera = EventCamera(cfg, self.pattern.log_image(np.zeros((len(c), 2), np.float32)))
        self._weights_pose: tuple[float, float, float] | None = None
        self.renders = 0  # dot-patch renders done (benchmarks)

    def _weights(self, pose: tuple[float, float, float]) -> None:
        """Per-dot share of the object's shear (1 in contact) and edge weight; cast per pose."""
        if pose == self._weights_pose:
            return
        off = np.array([-1.0, 0.0, 1.0])
        su = (self._du[:, None, None] + off[None, :, None]) * np.ones((1, 1, 3))
        sv = (self._dv[:, None, None] + off[None, None, :]) * np.ones((1, 3, 1))
        h = self._caster.points(pose, su.ravel(), sv.ravel()).reshape(len(self._du), 9)
        top = max(float(h.max()), float(self._caster.height(pose).max()))
        w0 = (h > top - self._indent).mean(axis=1).reshape(self.cfg.dots_y, self.cfg.dots_x)
        pad = np.pad(w0, 1)
        nb = (pad[:-2, 1:-1] + pad[2:, 1:-1] + pad[1:-1, :-2] + pad[1:-1, 2:]) / 4
        w = np.clip(w0 + 0.45 * nb, 0.0, 1.0).ravel()
        self._w = w.astype(np.float32)
        self._edge = (4.0 * w * (1.0 - w) + 0.3 * w).astype(np.float32)
        self._weights_pose = pose

    def displacement(self, ticks: Sequence[Tick]) -> np.ndarray:
        """Dot displacements (S, 63, 2) px (col, row) for the ticks' shear and micro-slip."""
        sh = np.array([t.shear for t in ticks], np.float32)  # (S, 3) du, dv mm, dtheta rad
        micro = np.array([t.micro for t in ticks], np.float32)
        mmpp = self.cfg.mm_per_px
        dc = (sh[:, :1] - sh[:, 2:] * self._dv[None]) / mmpp
        dr = (sh[:, 1:2] + sh[:, 2:] * self._du[None]) / mmpp
        disp = np.stack([dc, dr], axis=2) * self._w[None, :, None]
        disp += (micro[:, None, None] / mmpp) * self._edge[None, :, None] * self._slip_dir[None]
        return disp.astype(np.float32)

    def reset(self, st: Tick, t0: int) -> None:
        self._weights(st.in_hand)
        self._last = self.displacement([st])[0]
        self.camera.reset(self.pattern.log_image(self._last))
        self._pending_events: list[np.ndarray] = []
        self._frame_end = t0 + self.cfg_frame_ns
        self._t_prev = t0

    def step(
        self, t: np.ndarray, ticks: Sequence[Tick], rng: np.random.Generator
    ) -> tuple[list[tuple[int, np.ndarray]], list[tuple[int, np.ndarray]]]:
        """Events of renders at tick times ``t`` (S,): 1 ms packets and completed 5 ms frames."""
        cfg = self.cfg
        if ticks[-1].in_hand != self._weights_pose:
            self._weights(ticks[-1].in_hand)
        disp = self.displacement(ticks)
        change = np.abs(disp - self._last[None]).reshape(len(t), -1).max(axis=0)
        moved = change.reshape(-1, 2).max(axis=1) > cfg.render_epsilon_px
        pat = self.pattern
        dots = np.flatnonzero(moved)
        parts_t, parts_i, parts_p = [], [], []
        if dots.size:
            d = disp[:, dots]
            ey, ex = pat.factors(d, dots)
            et, ei, ep = self.camera.process_patches(
                t, ey, ex, pat.pix[dots], bounds=pat.factor_bounds(d, dots)
            )
            parts_t.append(et)
            parts_i.append(ei)
            parts_p.append(ep)
            self._last[dots] = disp[-1, dots]
            self.renders += len(t)
        tick = int(t[1] - t[0]) if len(t) > 1 else NS_PER_MS
        t_lo, t_hi = int(t[0]) - tick, int(t[-1])
        nt, ni, np_ = noise_events(t_lo, t_hi, cfg.width * cfg.height, cfg, rng)
        parts_t.append(nt)
        parts_i.append(ni)
        parts_p.append(np_)
        events = to_event_array(
            np.concatenate(parts_t), np.concatenate(parts_i), np.concatenate(parts_p), cfg.width
        )
        stamps = np.arange(t_lo, t_hi, tick, dtype=np.int64)
        cut = np.searchsorted(events["t"], np.append(stamps, t_hi))
        packets = [(int(s), events[cut[i] : cut[i + 1]]) for i, s in enumerate(stamps)]
        # integrated frames: every 5 ms window that ended by t_hi
        self._pending_events.append(events)
        frames: list[tuple[int, np.ndarray]] = []
        if self._frame_end <= t_hi:
            pend = np.concatenate(self._pending_events)
            ends = np.arange(self._frame_end, t_hi + 1, self.cfg_frame_ns, dtype=np.int64)
            edges = np.r_[ends[0] - self.cfg_frame_ns, ends]
            imgs = integrate_frames(
                pend, edges, cfg.width, cfg.height, step=cfg.frame_step, neutral=cfg.frame_neutral
            )
            frames = [(int(e), imgs[i]) for i, e in enumerate(ends)]
            self._frame_end = int(ends[-1]) + self.cfg_frame_ns
            keep = pend["t"] >= ends[-1]
            self._pending_events = [pend[keep]] if keep.any() else []
        return packets, frames
