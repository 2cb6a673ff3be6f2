"""Evetac model: a 9 x 7 dot-pattern gel rendered at 1 kHz, seen by a DVS (ESIM/v2e event model).

Image axes: columns along +u (towards the fingertip), rows along +v (the sensor sits on the lower
finger and looks up, so it is mirrored against the GelSight). Only dot patches whose dots move are
rendered; a static gel yields noise events only, drawn directly as a Poisson process.
"""

from __future__ import annotations

import numpy as np

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.sim.config import EvetacConfig

_FIXED_PATTERN_SEED = 0x5EE7AC  # per-pixel threshold spread belongs to the sensor, not the episode


class DotPattern:
    """Rest geometry of the gel dots and a patch renderer of displaced dots.

    A dot is a Gaussian layer of dye (Beer-Lambert): ``log I = log I_bg - D g(x) g(y)``, so the
    log-intensity *change against the background*, which is all the event model needs, is one
    separable outer product per dot patch.
    """

    def __init__(self, cfg: EvetacConfig) -> None:
        self.cfg = cfg
        w, h, p = cfg.width, cfg.height, cfg.dot_pitch_px
        cx = (w - 1) / 2 + (np.arange(cfg.dots_x) - (cfg.dots_x - 1) / 2) * p
        cy = (h - 1) / 2 + (np.arange(cfg.dots_y) - (cfg.dots_y - 1) / 2) * p
        gx, gy = np.meshgrid(cx, cy)
        self.centres = np.stack([gx.ravel(), gy.ravel()], axis=1)  # (63, 2) px (col, row)
        half = int(p // 2)
        self.patch = 2 * half + 1
        off = np.arange(-half, half + 1)
        ic = np.clip(np.round(self.centres[:, 0]).astype(int)[:, None] + off, 0, w - 1)  # (63, P)
        ir = np.clip(np.round(self.centres[:, 1]).astype(int)[:, None] + off, 0, h - 1)
        self.pix = (ir[:, :, None] * w + ic[:, None, :]).reshape(len(self.centres), -1)  # (63, P*P)
        self._ax = (ic - self.centres[:, :1]).astype(np.float32)  # (63, P) column offsets
        self._ay = (ir - self.centres[:, 1:]).astype(np.float32)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        r2 = ((xx - (w - 1) / 2) / w) ** 2 + ((yy - (h - 1) / 2) / h) ** 2
        self.log_bg = np.log(cfg.background * (1.0 - 0.8 * r2)).astype(np.float32).ravel()
        self._inv2s2 = np.float32(1.0 / (2.0 * cfg.dot_sigma_px**2))
        self._density = np.float32(-np.log1p(-cfg.dot_depth))  # ln-units of dye at a dot centre

    @property
    def n_dots(self) -> int:
        return len(self.centres)

    def log_patches(self, disp: np.ndarray, dots: np.ndarray) -> np.ndarray:
        """Log-intensity change against the background, (S, n, P*P), of dot patches ``dots`` (n,)
        displaced by ``disp`` (S, n, 2) px."""
        ex = np.exp(-((self._ax[dots][None] - disp[..., :1]) ** 2) * self._inv2s2)  # (S, n, P)
        ey = np.exp(-((self._ay[dots][None] - disp[..., 1:]) ** 2) * self._inv2s2)
        ex *= -self._density
        g = ey[..., :, None] * ex[..., None, :]  # (S, n, P, P)
        return g.reshape(*g.shape[:2], -1)

    def log_image(self, disp: np.ndarray) -> np.ndarray:
        """Log-intensity change against the background (H*W,) for dot displacements (63, 2) px."""
        out = np.zeros(self.cfg.width * self.cfg.height, np.float32)
        dots = np.arange(self.n_dots)
        out[self.pix.ravel()] = self.log_patches(disp[None], dots)[0].ravel()
        return out

    def image_u8(self, disp: np.ndarray | None = None) -> np.ndarray:
        """Grey gel image (H, W) uint8 (the sensor's intensity view, e.g. the reference frame)."""
        d = np.zeros((self.n_dots, 2), np.float32) if disp is None else disp
        img = np.exp(self.log_image(d) + self.log_bg).reshape(self.cfg.height, self.cfg.width)
        return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8)


class EventCamera:
    """Per-pixel DVS state: reference log intensity, threshold, last event time."""

    def __init__(self, cfg: EvetacConfig, log_image: np.ndarray) -> None:
        self.cfg = cfg
        fp = np.random.default_rng(_FIXED_PATTERN_SEED)
        n = cfg.width * cfg.height
        self.threshold = np.maximum(
            cfg.contrast_threshold + cfg.threshold_sigma * fp.standard_normal(n), 0.05
        ).astype(np.float32)
        self.reset(log_image)

    def reset(self, log_image: np.ndarray) -> None:
        """Start from a settled sensor looking at ``log_image`` (H*W,)."""
        self.ref = log_image.astype(np.float32).copy()
        self.level = self.ref.copy()  # last rendered log intensity
        self.last_t = np.full(self.ref.size, np.iinfo(np.int64).min // 2, np.int64)

    def process(
        self, t: np.ndarray, logs: np.ndarray, pix: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Events from renders ``logs`` (S, A) at times ``t`` (S,) ns of pixels ``pix`` (A,).

        The previous render of each pixel is ``self.level``, taken at ``t[0] - dt``; crossings are
        interpolated linearly between renders. Returns (t ns, pixel, polarity) unsorted.
        """
        cfg = self.cfg
        dt = int(t[1] - t[0]) if len(t) > 1 else cfg.refractory_ns * 2
        max_n = max(1, dt // cfg.refractory_ns)
        # a pixel fires first when it leaves +-thr around its reference: others cannot fire now
        thr_all = self.threshold[pix]
        hot = (np.abs(logs - self.ref[pix][None]) >= thr_all[None]).any(axis=0)
        sel = np.flatnonzero(hot)
        prev_all = self.level[pix]
        self.level[pix] = logs[-1]
        if sel.size == 0:
            e = np.empty(0, np.int64)
            return e, e.copy(), np.empty(0, np.uint8)
        pix, logs = pix[sel], logs[:, sel]
        ref, prev = self.ref[pix], prev_all[sel]
        last, thr = self.last_t[pix], thr_all[sel]
        out_t, out_i, out_p = [], [], []
        for k in range(len(t)):
            cur = logs[k]
            diff = cur - ref
            n = np.floor(np.abs(diff) / thr)
            fire = np.nonzero(n > 0)[0]
            if fire.size:
                nf = np.minimum(n[fire], max_n).astype(np.int64)
                sgn = np.sign(diff[fire])
                step = cur[fire] - prev[fire]
                t0 = int(t[k]) - dt
                # fraction of the interval at which the first crossing happens
                lvl = ref[fire] + sgn * thr[fire]
                gap = lvl - prev[fire]
                # fraction of the interval at the first crossing (0 if owed from before)
                past = sgn * gap <= 0
                first = np.where(past, 0.0, gap / np.where(past, 1.0, step))
                first = np.clip(first, 0.0, 1.0)
                t_first = t0 + (first * dt).astype(np.int64)
                t_first = np.maximum(t_first, last[fire] + cfg.refractory_ns)
                ok = t_first < int(t[k])
                fire, nf, sgn, t_first = fire[ok], nf[ok], sgn[ok], t_first[ok]
                if fire.size:
                    rep = np.repeat(np.arange(fire.size), nf)
                    j = np.arange(rep.size) - np.repeat(np.cumsum(nf) - nf, nf)
                    te = np.minimum(t_first[rep] + j * cfg.refractory_ns, int(t[k]) - 1)
                    out_t.append(te)
                    out_i.append(pix[fire[rep]])
                    out_p.append((sgn[rep] > 0).astype(np.uint8))
                    ref[fire] += sgn * nf * thr[fire]
                    last[fire] = t_first + (nf - 1) * cfg.refractory_ns
            prev = cur
        self.ref[pix], self.last_t[pix] = ref, last
        if not out_t:
            e = np.empty(0, np.int64)
            return e, e.copy(), np.empty(0, np.uint8)
        return np.concatenate(out_t), np.concatenate(out_i), np.concatenate(out_p)

    def pending(self, pix: np.ndarray) -> np.ndarray:
        """Pixels still owing events (|level - ref| >= threshold, held back by refractoriness)."""
        return np.abs(self.level[pix] - self.ref[pix]) >= self.threshold[pix]


def noise_events(
    t_start: int, t_end: int, n_pixels: int, cfg: EvetacConfig, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shot/leak noise on ``[t_start, t_end)`` ns: Poisson counts, uniform pixel and time."""
    lam = cfg.noise_rate_hz * n_pixels * (t_end - t_start) * 1e-9
    n = int(rng.poisson(lam))
    t = rng.integers(t_start, t_end, n, dtype=np.int64)
    pix = rng.integers(0, n_pixels, n, dtype=np.int64)
    pol = (rng.random(n) < cfg.noise_on_fraction).astype(np.uint8)
    return t, pix, pol


def to_event_array(t: np.ndarray, pix: np.ndarray, pol: np.ndarray, width: int) -> np.ndarray:
    """Structured ``EVENT_DTYPE`` array sorted by time (stable, so equal times keep pixel order)."""
    order = np.lexsort((pix, t))
    ev = np.empty(len(t), EVENT_DTYPE)
    ev["t"] = t[order]
    ev["x"] = (pix[order] % width).astype(np.uint16)
    ev["y"] = (pix[order] // width).astype(np.uint16)
    ev["p"] = pol[order]
    return ev


def integrate_frames(
    events: np.ndarray, edges: np.ndarray, width: int, height: int, *, step: int, neutral: int
) -> np.ndarray:
    """Evetac-style event images: per window ``[edges[i], edges[i+1])``, ``neutral +- step`` per
    ON/OFF event, wrapping modulo 256 like the Evetac software's uint8 image. (n, H, W) uint8."""
    n_win = len(edges) - 1
    p = width * height
    if n_win <= 0:
        return np.empty((0, height, width), np.uint8)
    win = np.searchsorted(edges, events["t"], side="right") - 1
    keep = (win >= 0) & (win < n_win)
    ev, win = events[keep], win[keep]
    frames = np.full(n_win * p, neutral, np.uint8)
    if len(ev):
        idx = win * p + ev["y"].astype(np.int64) * width + ev["x"].astype(np.int64)
        uniq, inv = np.unique(idx, return_inverse=True)
        net = np.bincount(inv, weights=np.where(ev["p"] > 0, 1.0, -1.0)).astype(np.int64)
        frames[uniq] = ((neutral + step * net) % 256).astype(np.uint8)
    return frames.reshape(n_win, height, width)


def activation(frames: np.ndarray, neutral: int = 127) -> np.ndarray:
    """Evetac activation per frame: mean L1 distance of each event image to the neutral image."""
    return np.abs(frames.astype(np.int16) - neutral).reshape(len(frames), -1).mean(axis=1)
