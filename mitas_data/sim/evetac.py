"""Evetac model: a 9 x 7 dot-pattern gel rendered at 1 kHz, seen by a DVS (ESIM/v2e event model).

Image axes: columns along +u (towards the fingertip), rows along +v (the sensor sits on the lower
finger and looks up, so it is mirrored against the GelSight). Only dot patches whose dots move are
rendered; a static gel yields noise events only, drawn directly as a Poisson process.
"""

from __future__ import annotations

import numpy as np

from mitas_data.episode.spec import EVENT_DTYPE
from mitas_data.sim.config import EvetacConfig

NS_PER_MS_DEFAULT = 1_000_000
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

    def factors(self, disp: np.ndarray, dots: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Separable factors of dot patches ``dots`` (n,) displaced by ``disp`` (S, n, 2) px:
        row profiles ``ey`` (S, n, P) in (0, 1] and column profiles ``ex`` (S, n, P) <= 0 with the
        dye density folded in, so a patch's log-intensity change is ``ey[..., :, None] *
        ex[..., None, :]``."""
        ex = np.exp(-((self._ax[dots][None] - disp[..., :1]) ** 2) * self._inv2s2)  # (S, n, P)
        ey = np.exp(-((self._ay[dots][None] - disp[..., 1:]) ** 2) * self._inv2s2)
        ex *= -self._density
        return ey, ex

    def factor_bounds(
        self, disp: np.ndarray, dots: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ranges over the renders of :meth:`factors`, (ey_lo, ey_hi, ex_lo, ex_hi) each (n, P),
        from the displacements' range alone (a Gaussian is largest at the offset nearest its
        centre), widened by 1e-5 so that they hold whatever the rounding of ``exp``."""
        d_lo, d_hi = disp.min(axis=0), disp.max(axis=0)  # (n, 2)
        out = []
        for axis, offs in ((1, self._ay[dots]), (0, self._ax[dots])):
            lo, hi = d_lo[:, axis : axis + 1], d_hi[:, axis : axis + 1]
            near = np.where(offs < lo, lo - offs, np.where(offs > hi, offs - hi, 0.0))
            far = np.maximum(np.abs(offs - lo), np.abs(offs - hi))
            g_hi = np.exp(-(near**2) * self._inv2s2) * np.float32(1 + 1e-5)
            g_lo = np.exp(-(far**2) * self._inv2s2) * np.float32(1 - 1e-5)
            out.append((g_lo, g_hi))
        (gy_lo, gy_hi), (gx_lo, gx_hi) = out
        dens = -self._density
        return gy_lo, gy_hi, gx_hi * dens, gx_lo * dens

    def log_patches(self, disp: np.ndarray, dots: np.ndarray) -> np.ndarray:
        """Log-intensity change against the background, (S, n, P*P), of dot patches ``dots`` (n,)
        displaced by ``disp`` (S, n, 2) px."""
        ey, ex = self.factors(disp, dots)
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


def _reaching(logs: np.ndarray, ref: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """Columns of ``logs`` (S, A) where some |render - ref| >= thr (A,). Rounding of the
    difference is monotone, so testing the renders' max and min is exact."""
    return np.flatnonzero((logs.max(axis=0) - ref >= thr) | (logs.min(axis=0) - ref <= -thr))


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
        """Events from renders ``logs`` (S, A) at times ``t`` (S,) ns of distinct pixels ``pix``
        (A,).

        The previous render of each pixel is ``self.level``, taken at ``t[0] - dt``. The
        reference moves by one threshold per crossing (a clamp per render, applied in order);
        crossing times are interpolated linearly between renders; a pixel fires at most once
        per refractory period (later crossings wait, and are lost if the wait passes the last
        render). Returns (t ns, pixel, polarity), unsorted.
        """
        thr_all = self.threshold[pix]
        ref_all = self.ref[pix]
        hot = _reaching(logs, ref_all, thr_all)
        prev = self.level[pix[hot]]
        self.level[pix] = logs[-1]
        return self._crossings(t, logs[:, hot], pix[hot], prev)

    def process_patches(
        self,
        t: np.ndarray,
        ey: np.ndarray,
        ex: np.ndarray,
        pix: np.ndarray,
        *,
        bounds: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`process` of dot patches given as separable factors (see
        :meth:`DotPattern.factors`): ``ey``, ``ex`` (S, n, P), ``pix`` (n, P*P) distinct pixels.

        Same events as ``process`` on the full renders, without forming them: the product's
        range over the renders is bounded per pixel by the factors' ranges (rounding is
        monotone, so the bound holds in float32 too), and only pixels whose bound reaches a
        threshold are rendered exactly, at every tick. ``bounds`` = (ey_lo, ey_hi, ex_lo,
        ex_hi), each (n, P), may give (looser) factor ranges known beforehand, e.g. from
        :meth:`DotPattern.factor_bounds`.
        """
        p = ey.shape[2]
        pix = pix.ravel()
        ref = self.ref[pix]
        thr = self.threshold[pix]
        if bounds is None:
            ey_lo, ey_hi, ex_lo, ex_hi = ey.min(0), ey.max(0), ex.min(0), ex.max(0)
        else:
            ey_lo, ey_hi, ex_lo, ex_hi = bounds
        low = (ey_hi[:, :, None] * ex_lo[:, None, :]).ravel()  # <= every render of the pixel
        high = (ey_lo[:, :, None] * ex_hi[:, None, :]).ravel()  # >= every render
        cand = np.flatnonzero((high - ref >= thr) | (low - ref <= -thr))
        d, rc = np.divmod(cand, p * p)
        r, c = np.divmod(rc, p)
        s_len = ey.shape[0]
        rows = np.take(ey.reshape(s_len, -1), d * p + r, axis=1)
        logs = rows * np.take(ex.reshape(s_len, -1), d * p + c, axis=1)  # (S, C) exact renders
        hot = _reaching(logs, ref[cand], thr[cand])
        pix_hot = pix[cand[hot]]
        prev = self.level[pix_hot]
        self.level[pix] = (ey[-1][:, :, None] * ex[-1][:, None, :]).ravel()
        return self._crossings(t, logs[:, hot], pix_hot, prev)

    def _crossings(
        self, t: np.ndarray, logs: np.ndarray, pix: np.ndarray, prev: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Events of pixels ``pix`` (H,) rendered ``logs`` (S, H) at ``t``; ``prev`` (H,) is each
        pixel's render before ``t[0]``. Updates the references and refractory clocks."""
        cfg = self.cfg
        s_len = len(t)
        dt = int(t[1] - t[0]) if s_len > 1 else NS_PER_MS_DEFAULT
        if pix.size == 0:
            e = np.empty(0, np.int64)
            return e, e.copy(), np.empty(0, np.uint8)
        thr, ref = self.threshold[pix], self.ref[pix]
        y = (logs - ref[None]) / thr[None]  # (S, H) in thresholds above the reference
        lo, hi = np.floor(y), np.ceil(y)
        q = np.zeros((s_len + 1, y.shape[1]), np.float32)  # reference level (thresholds)
        for k in range(s_len):  # the reference follows the render, one clamp per render
            np.maximum(q[k], lo[k], out=q[k + 1])
            np.minimum(q[k + 1], hi[k], out=q[k + 1])
        self.ref[pix] = ref + q[-1].astype(np.float64) * thr
        step = q[1:] - q[:-1]  # crossings per render (whole thresholds, signed)
        kk, aa = np.divmod(np.flatnonzero(step != 0), step.shape[1])
        order = np.argsort(aa, kind="stable")  # pixel-major, so events come out sorted per pixel
        kk, aa = kk[order], aa[order]
        if kk.size == 0:
            e = np.empty(0, np.int64)
            return e, e.copy(), np.empty(0, np.uint8)
        n_k = step[kk, aa].astype(np.int64)
        cnt = np.abs(n_k)
        sgn = np.sign(n_k)
        rep = np.repeat(np.arange(kk.size), cnt)
        j = np.arange(rep.size) - np.repeat(np.cumsum(cnt) - cnt, cnt) + 1
        k_e, a_e, s_e = kk[rep], aa[rep], sgn[rep]
        level = q[k_e, a_e].astype(np.float64) + s_e * j
        y1 = y[k_e, a_e]
        y0 = np.where(k_e > 0, y[np.maximum(k_e - 1, 0), a_e], ((prev - ref) / thr)[a_e])
        span = np.where(np.abs(y1 - y0) > 1e-9, y1 - y0, 1.0)
        frac = np.clip((level - y0) / span, 0.0, 1.0 - 1e-9)
        te = t[k_e] - dt + (frac * dt).astype(np.int64)
        # per pixel, renders come in time order and crossings within a render in level order,
        # so times already ascend within a pixel (a stable sort is the safety net)
        key = a_e * np.int64(1 << 40) + (te - (int(t[0]) - dt))
        if key.size > 1 and not bool((key[1:] >= key[:-1]).all()):
            order = np.argsort(key, kind="stable")
            te, a_e, s_e = te[order], a_e[order], s_e[order]
        # refractory: per pixel, t'_i = max(t_i, t'_{i-1} + R) = i R + cummax(t_j - j R)
        first = np.r_[True, a_e[1:] != a_e[:-1]]
        grp_start = np.flatnonzero(first)
        rank = np.arange(te.size) - np.repeat(grp_start, np.diff(np.r_[grp_start, te.size]))
        r_ns = cfg.refractory_ns
        t_base = int(t[0]) - dt  # relative times keep the group offsets far from overflow
        rel = te - t_base
        last_rel = np.maximum(self.last_t[pix][a_e] - t_base, -(10**9))
        base = np.maximum(rel - rank * r_ns, last_rel + r_ns)
        off = np.cumsum(first) * np.int64(10**12)  # per-pixel groups: cummax must not leak
        tk = np.maximum.accumulate(base + off) - off + rank * r_ns + t_base
        keep = tk < t[-1]
        tk, a_k, s_k = tk[keep], a_e[keep], s_e[keep]
        if tk.size:
            last = np.full(pix.size, np.iinfo(np.int64).min // 2, np.int64)
            np.maximum.at(last, a_k, tk)
            self.last_t[pix] = np.maximum(self.last_t[pix], last)
        return tk, pix[a_k], (s_k > 0).astype(np.uint8)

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
    """Structured ``EVENT_DTYPE`` array sorted by time (stable, so equal times keep pixel order).

    Times are floored to whole microseconds, the resolution of a real DVS (and of the format).
    """
    t = (np.asarray(t, np.int64) // 1000) * 1000
    pix = np.asarray(pix, np.int64)
    if len(t):  # one integer key (us since the first event, pixel): a stable sort as lexsort
        n_pix = max(int(pix.max()) + 1, 1)
        span = (int(t.max()) - int(t.min())) // 1000 + 1
        if span * n_pix < 2**62:
            order = np.argsort((t - t.min()) // 1000 * n_pix + pix, kind="stable")
        else:
            order = np.lexsort((pix, t))
    else:
        order = np.empty(0, np.int64)
    ev = np.empty(len(t), EVENT_DTYPE)
    ev["t"] = t[order]
    ev["x"] = (pix[order] % width).astype(np.uint16)
    ev["y"] = (pix[order] // width).astype(np.uint16)
    ev["p"] = pol[order]
    return ev
