"""Wrist RGB camera: pinhole projection of the task's scene polygons, the held object and the
fingers (rigid to the camera, so pre-rendered once) with OpenCV polygon filling."""

from __future__ import annotations

import math

import cv2
import numpy as np

from mitas_data.sim.config import WristConfig
from mitas_data.sim.tasks.base import Polygon, rot

_NEAR_MM = 2.0
_SHIFT = 4  # fixed-point bits for sub-pixel polygon vertices
_WALL_RGB = (196, 190, 178)
_FINGER_BOXES = (  # EE frame (u, v, z) min/max, mm: upper finger (GelSight), lower (Evetac)
    ((-12.0, -10.0, 1.3), (10.0, 10.0, 28.0)),
    ((-12.0, -10.0, -28.0), (10.0, 10.0, -1.3)),
)
_FINGER_RGB = ((70, 72, 78), (62, 64, 70))


def _clip_near(pc: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon (N, 3) to depth >= near."""
    out = []
    n = len(pc)
    for i in range(n):
        a, b = pc[i], pc[(i + 1) % n]
        ina, inb = a[2] >= _NEAR_MM, b[2] >= _NEAR_MM
        if ina:
            out.append(a)
        if ina != inb:
            t = (_NEAR_MM - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.asarray(out).reshape(-1, 3)


class WristCamera:
    """Renders (H, W, 3) uint8 RGB views from the camera on the gripper."""

    def __init__(self, cfg: WristConfig) -> None:
        self.cfg = cfg
        p = math.radians(cfg.pitch_deg)
        # camera axes in the EE frame (u fwd, v left, z up): x right, y down, z forward
        fwd = np.array([math.cos(p), 0.0, -math.sin(p)])
        right = np.array([0.0, -1.0, 0.0])
        down = np.cross(fwd, right)
        self._r_ee = np.stack([right, down, fwd])  # rows: camera axes in EE coordinates
        self._o_ee = np.asarray(cfg.offset_mm, float)
        self._k = (cfg.focal_px, (cfg.width - 1) / 2, (cfg.height - 1) / 2)
        fimg, fmask = self._render_fingers()
        self._fingers = (fimg, fmask > 127)
        self._wall = np.empty((cfg.height, cfg.width, 3), np.uint8)
        self._wall[:] = _WALL_RGB
        bank = np.random.default_rng(0xCA3)  # sensor noise frames; the episode rng picks one
        self._noise = np.round(bank.normal(0.0, cfg.noise_sigma, (16, cfg.height, cfg.width, 3)))
        self._noise = self._noise.astype(np.int16)

    def _to_cam(self, pts_ee: np.ndarray) -> np.ndarray:
        return (pts_ee - self._o_ee) @ self._r_ee.T

    def _fill(self, img: np.ndarray, pc: np.ndarray, rgb: tuple[int, int, int]) -> None:
        pc = _clip_near(pc) if (pc[:, 2] < _NEAR_MM).any() else pc
        if len(pc) < 3:
            return
        f, cx, cy = self._k
        uv = np.empty((len(pc), 2))
        uv[:, 0] = cx + f * pc[:, 0] / pc[:, 2]
        uv[:, 1] = cy + f * pc[:, 1] / pc[:, 2]
        uv = np.clip(uv, -4000, 4000)
        pts = np.round(uv * (1 << _SHIFT)).astype(np.int32)
        cv2.fillPoly(img, [pts], rgb, lineType=cv2.LINE_AA, shift=_SHIFT)

    def _render_fingers(self) -> tuple[np.ndarray, np.ndarray]:
        img = np.zeros((self.cfg.height, self.cfg.width, 3), np.uint8)
        mask = np.zeros((self.cfg.height, self.cfg.width, 3), np.uint8)
        faces = []
        for (lo, hi), rgb in zip(_FINGER_BOXES, _FINGER_RGB, strict=True):
            c = np.array(
                [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
            )
            for quad, shade in (
                ((0, 1, 3, 2), 0.8),
                ((4, 5, 7, 6), 1.0),
                ((0, 1, 5, 4), 0.9),
                ((2, 3, 7, 6), 0.9),
                ((1, 3, 7, 5), 1.15),
                ((0, 2, 6, 4), 0.7),
            ):
                pc = self._to_cam(c[list(quad)])
                col = tuple(int(min(255, ch * shade)) for ch in rgb)
                faces.append((float(pc[:, 2].mean()), pc, col))
        for _, pc, col in sorted(faces, key=lambda t: -t[0]):
            self._fill(img, pc, col)  # type: ignore[arg-type]
            self._fill(mask, pc, (255, 255, 255))
        return img, mask

    def render(
        self,
        ee: tuple[float, float, float, float],
        polygons: list[Polygon],
        obj_outline: list[np.ndarray],
        obj_pose: tuple[float, float, float],
        obj_top_mm: float,
        rng: np.random.Generator,
    ) -> np.ndarray:
        """View from EE pose ``ee`` (mm, rad): scene ``polygons`` (world), then the object's top
        face (outlines in the object frame at in-hand ``obj_pose`` (u, v, theta)), then fingers."""
        img = self._wall.copy()
        c, s = math.cos(-ee[3]), math.sin(-ee[3])
        for pts, rgb in polygons:
            d = pts - np.array(ee[:3])
            loc = np.stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
            self._fill(img, self._to_cam(loc), rgb)
        u, v, th = obj_pose
        for ring in obj_outline:
            x, y = rot(th, 1.0, 0.0)
            pu = u + ring[:, 0] * x - ring[:, 1] * y
            pv = v + ring[:, 0] * y + ring[:, 1] * x
            loc = np.stack([pu, pv, np.full(len(ring), obj_top_mm)], axis=1)
            self._fill(img, self._to_cam(loc), (176, 150, 92))
        fimg, fmask = self._fingers
        np.copyto(img, fimg, where=fmask)
        noisy = img.astype(np.int16) + self._noise[int(rng.integers(len(self._noise)))]
        return np.clip(noisy, 0, 255).astype(np.uint8)
