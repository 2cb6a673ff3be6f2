"""GelSight Mini renderer: object height map -> gel deformation -> shading + sheared markers.

Kernels are pure array-in/array-out; :class:`GelSightRenderer` holds the static layers (marker
mask, vignette, pixel grid). Image axes: columns along +u (towards the fingertip), rows along -v.
"""

from __future__ import annotations

import cv2
import numpy as np

from mitas_data.sim.config import GelSightConfig


def penetration(height_mm: np.ndarray, indent_mm: float) -> np.ndarray:
    """Gel penetration (mm, >= 0): the object's top sinks ``indent_mm`` below the gel surface."""
    top = float(height_mm.max())
    return np.maximum(height_mm - (top - indent_mm), 0.0).astype(np.float32)


def deform(
    pen_mm: np.ndarray, sigmas_px: tuple[float, ...], weights: tuple[float, ...]
) -> np.ndarray:
    """Gel surface deflection (mm): Gaussian pyramid of spreads, contact core pinned to ``pen``.

    Level i blurs at ``sigmas_px[i]`` (full-resolution px) on an image downsampled 2**i times.
    """
    h, w = pen_mm.shape
    core = cv2.GaussianBlur(pen_mm, (0, 0), 0.8)
    spread = np.zeros_like(pen_mm)
    level = pen_mm
    for i, (sigma, wt) in enumerate(zip(sigmas_px, weights, strict=True)):
        if i:
            level = cv2.pyrDown(level)
        blurred = cv2.GaussianBlur(level, (0, 0), max(sigma / 2**i, 0.5))
        if i:
            blurred = cv2.resize(blurred, (w, h), interpolation=cv2.INTER_LINEAR)
        spread += wt * blurred
    out = np.maximum(core, spread)
    return np.where(pen_mm > 0, np.maximum(core, pen_mm * 0.97), out)


def shade(defl_mm: np.ndarray, mm_per_px: float, cfg: GelSightConfig) -> np.ndarray:
    """RGB float32 (H, W, 3) from surface normals lit by three coloured lights 120 deg apart."""
    gx = cv2.Sobel(defl_mm, cv2.CV_32F, 1, 0, ksize=3) / (8.0 * mm_per_px)
    gy = cv2.Sobel(defl_mm, cv2.CV_32F, 0, 1, ksize=3) / (8.0 * mm_per_px)
    inv = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    elev = np.radians(cfg.light_elevation_deg)
    ce, se = np.cos(elev), np.sin(elev)
    out = np.empty((*defl_mm.shape, 3), np.float32)
    for ch, az in enumerate((0.0, 2.0944, 4.1888)):
        # n = (-gx, -gy, 1) * inv ; rows point along -v so light y flips sign
        ndotl = (-gx * ce * np.cos(az) + gy * ce * np.sin(az) + se) * inv
        out[..., ch] = cfg.background_rgb[ch] + cfg.light_gain * (ndotl - se)
    return out


def marker_mask(width: int, height: int, pitch_px: int, radius_px: float) -> np.ndarray:
    """Soft marker dots (float32 0..1) on a square grid centred in the image."""
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    ox = (width - (width // pitch_px - 1) * pitch_px) / 2
    oy = (height - (height // pitch_px - 1) * pitch_px) / 2
    dx = (xx - ox + pitch_px / 2) % pitch_px - pitch_px / 2
    dy = (yy - oy + pitch_px / 2) % pitch_px - pitch_px / 2
    r = np.sqrt(dx * dx + dy * dy)
    return np.clip(radius_px + 0.5 - r, 0.0, 1.0).astype(np.float32)


def contact_weight(pen_mm: np.ndarray) -> np.ndarray:
    """How much of the object's shear the gel surface follows: 1 in contact, decaying outside."""
    inside = (pen_mm > 0).astype(np.float32)
    w = np.minimum(cv2.GaussianBlur(inside, (0, 0), 6.0) * 1.8, 1.0)
    return np.maximum(w, inside)


class GelSightRenderer:
    """Renders GelSight Mini frames of a grasped object under elastic shear.

    ``render(height, shear, grip_scale, rng)``: ``height`` is the cast height map (mm) at the gross
    in-hand pose; ``shear`` (K, 3) holds the object's elastic displacement relative to the pad
    (du mm, dv mm, dtheta rad) at K instants of the exposure; ``grip_scale`` = grip / nominal.
    """

    def __init__(self, cfg: GelSightConfig) -> None:
        self.cfg = cfg
        h, w = cfg.height, cfg.width
        self._markers = marker_mask(w, h, cfg.marker_pitch_px, cfg.marker_radius_px)
        yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
        self._xx, self._yy = xx, yy
        cx, cy = (w - 1) / 2, (h - 1) / 2
        self._xc, self._yc = xx - cx, yy - cy  # pixel offsets from the image centre
        r2 = ((xx - cx) / w) ** 2 + ((yy - cy) / h) ** 2
        self._vignette2 = (1.0 - 0.9 * r2).astype(np.float32)
        self._vignette = self._vignette2[..., None]
        self._center = (cx, cy)
        bank = np.random.default_rng(0x6E15)  # sensor noise frames; the episode rng picks one
        self._noise = bank.normal(0.0, cfg.noise_sigma, (16, h, w, 3)).astype(np.float32)
        self._cache: tuple[bytes | None, np.ndarray] | None = None
        self._imprints: dict[tuple[tuple[float, ...], float], tuple[np.ndarray, np.ndarray]] = {}

    def _shear_px(self, s: np.ndarray) -> tuple[float, float, float]:
        mmpp = self.cfg.mm_per_px
        return float(s[0]) / mmpp, -float(s[1]) / mmpp, float(s[2])

    def _affine(self, s: np.ndarray) -> np.ndarray | None:
        """2 x 3 image warp of shear ``s`` (du, dv mm, dtheta rad); None when negligible."""
        dc, dr, dth = self._shear_px(s)
        if abs(dc) < 1e-3 and abs(dr) < 1e-3 and abs(dth) < 1e-5:
            return None
        m = cv2.getRotationMatrix2D(self._center, float(np.degrees(dth)), 1.0)
        m[0, 2] += dc
        m[1, 2] += dr
        return m

    def _warp(
        self, img: np.ndarray, m: np.ndarray | None, border: float | tuple[float, ...]
    ) -> np.ndarray:
        if m is None:
            return img
        return cv2.warpAffine(
            img,
            m,
            (self.cfg.width, self.cfg.height),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )

    def _displaced_markers(self, weight: np.ndarray, shear: np.ndarray) -> np.ndarray:
        acc = np.zeros_like(self._markers)
        for s in shear:
            dc, dr, dth = self._shear_px(s)
            fx = weight * (dc + dth * self._yc)
            fy = weight * (dr - dth * self._xc)
            acc += cv2.remap(self._markers, self._xx - fx, self._yy - fy, cv2.INTER_LINEAR)
        return acc / len(shear)

    def imprint(self, height: np.ndarray, indent_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """Shaded gel (H, W, 3) float32 and contact weight (H, W) of the unsheared contact."""
        cfg = self.cfg
        pen = penetration(height, indent_mm)
        img = shade(deform(pen, cfg.pyramid_sigmas_px, cfg.pyramid_weights), cfg.mm_per_px, cfg)
        return img, contact_weight(pen)

    def render_float(
        self,
        height: np.ndarray,
        shear: np.ndarray,
        grip_scale: float,
        *,
        pose_key: tuple[float, ...] = (),
    ) -> np.ndarray:
        """Noise-free RGB float32 image (H, W, 3), 0..255.

        The imprint of the unsheared contact is computed once per (``pose_key``, grip) and
        moved rigidly with the exposure's mean shear (gel deformation follows the object); the
        markers are displaced per sub-exposure (motion blur).
        """
        cfg = self.cfg
        indent = cfg.indent_mm * max(grip_scale, 0.0) ** (2.0 / 3.0)
        key = (pose_key, indent) if pose_key else None
        hit = self._imprints.get(key) if key is not None else None
        if hit is None:
            hit = self.imprint(height, indent)
            if key is not None:
                self._imprints[key] = hit
                if len(self._imprints) > 16:
                    self._imprints.pop(next(iter(self._imprints)))
        gel, weight = hit
        m = self._affine(shear.mean(axis=0))
        img = self._warp(gel, m, cfg.background_rgb)
        markers = self._displaced_markers(self._warp(weight, m, 0.0), shear)
        return img * ((1.0 - cfg.marker_darkness * markers) * self._vignette2)[..., None]

    def render(
        self,
        height: np.ndarray,
        shear: np.ndarray,
        grip_scale: float,
        rng: np.random.Generator,
        *,
        pose_key: tuple[float, ...] = (),
    ) -> np.ndarray:
        """RGB uint8 (H, W, 3) frame with sensor noise drawn from ``rng``.

        ``pose_key`` names the in-hand pose ``height`` was cast at; with it, the imprint is
        cached per pose, and a frame whose state equals the previous frame's reuses the
        noise-free render (the gel is static).
        """
        key = (
            (
                np.round(shear, 5).tobytes()
                + np.float64(grip_scale).tobytes()
                + np.asarray(pose_key, np.float64).tobytes()
            )
            if pose_key
            else None
        )
        if key is not None and self._cache is not None and self._cache[0] == key:
            img = self._cache[1]  # static gel: only the sensor noise changes
        else:
            img = self.render_float(height, shear, grip_scale, pose_key=pose_key)
            self._cache = (key, img)
        noise = self._noise[int(rng.integers(len(self._noise)))]
        return cv2.add(img, noise, dtype=cv2.CV_8U)  # rounded, saturated

    def reference(self) -> np.ndarray:
        """The no-contact frame (gel, markers, vignette; no noise) as RGB uint8."""
        bg = np.asarray(self.cfg.background_rgb, np.float32)
        img = np.broadcast_to(bg, (self.cfg.height, self.cfg.width, 3)).copy()
        img *= (1.0 - self.cfg.marker_darkness * self._markers)[..., None]
        img *= self._vignette
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)
