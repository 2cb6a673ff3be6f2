"""Object meshes (trimesh) and the ray-cast height maps the tactile renderers press into the gel.

Object frame (mm): x along the object's axis (towards the part that meets the world: key tip,
eraser face), y to the left, z the pad normal; every object is symmetric about z = 0, the plane
between the two fingers. The in-hand pose ``(u, v, theta)`` places the object frame in the
end-effector frame: origin at ``(u, v)`` on the pad plane, rotated by ``theta`` about z.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import trimesh

from mitas_data.errors import SimError

_NO_HIT_MM = -100.0


def _box(x0: float, x1: float, y0: float, y1: float, thick: float) -> trimesh.Trimesh:
    """Axis-aligned box spanning ``[x0, x1] x [y0, y1]`` and ``thick`` mm about z = 0."""
    box = trimesh.creation.box(extents=(x1 - x0, y1 - y0, thick))
    box.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, 0.0))
    return box


def key_mesh() -> trimesh.Trimesh:
    """A flat house key: ring bow (2.6 mm), shoulder, 2.0 mm blade with stepped bitting.

    The origin is the shoulder line; the blade runs to the tip at x = 28 mm.
    """
    bow = trimesh.creation.annulus(r_min=3.0, r_max=9.0, height=2.6, sections=48)
    bow.apply_translation((-9.0, 0.0, 0.0))
    parts = [bow, _box(-2.5, 0.5, -5.0, 5.0, 2.6), _box(0.0, 28.0, -3.5, 2.0, 2.0)]
    # bitting: cuts of varying depth on the +y edge, 4 mm pitch
    cuts = (3.5, 2.6, 3.2, 2.2, 3.0, 2.5)
    for i, top in enumerate(cuts):
        parts.append(_box(2.0 + 4.0 * i, 6.0 + 4.0 * i, 1.9, top, 2.0))
    parts.append(_box(-0.5, 1.5, -4.0, 4.0, 2.9))  # moulded shoulder ridge: a sharp imprint line
    mesh: trimesh.Trimesh = trimesh.util.concatenate(parts)  # type: ignore[assignment]
    return mesh


def eraser_mesh() -> trimesh.Trimesh:
    """The gripped handle of a whiteboard eraser: a 3 mm bar with 0.35 mm grip ribs.

    Only the part that can lie between the fingers is meshed; the felt block starts at x = 22 mm
    and its face is at x = 48 mm (see the wiping task).
    """
    parts = [_box(-12.0, 22.0, -6.0, 6.0, 3.0)]
    for i in range(9):
        x = -10.0 + 3.0 * i
        parts.append(_box(x, x + 1.2, -5.0, 5.0, 3.7))
    parts.append(_box(-12.0, -9.0, -6.0, 6.0, 3.7))  # end cap
    mesh: trimesh.Trimesh = trimesh.util.concatenate(parts)  # type: ignore[assignment]
    return mesh


@dataclass(frozen=True, slots=True)
class PadGrid:
    """Pixel centres of a gel image on the pad plane (EE frame, mm).

    Image columns run along +u (towards the fingertip), rows along -v.
    """

    width: int
    height: int
    mm_per_px: float

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) of every pixel centre, each (height, width) float64 mm."""
        cols = (np.arange(self.width) - (self.width - 1) / 2) * self.mm_per_px
        rows = ((self.height - 1) / 2 - np.arange(self.height)) * self.mm_per_px
        u, v = np.meshgrid(cols, rows)
        return u, v


class HeightMapCaster:
    """Ray casts (Embree) the object's top surface under a gel, cached per in-hand pose.

    ``height(pose)`` returns the object's top height (mm above the mid plane) at every gel pixel;
    pixels that miss the object hold -100 mm. Poses are quantised to 0.02 mm / 0.1 deg for the
    cache; the renderer applies sub-quantum shear by warping.
    """

    def __init__(self, mesh: trimesh.Trimesh, grid: PadGrid, *, cache_size: int = 32) -> None:
        if len(mesh.faces) == 0:
            raise SimError("object mesh has no faces")
        self._mesh = mesh
        self._grid = grid
        self._u, self._v = grid.coords()
        self._cache: OrderedDict[tuple[int, int, int], np.ndarray] = OrderedDict()
        self._cache_size = cache_size
        self.casts = 0  # number of ray casts done (for benchmarks and tests)

    def _cast(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        origins = np.stack([u.ravel(), v.ravel(), np.full(u.size, 50.0)], axis=1)
        dirs = np.zeros_like(origins)
        dirs[:, 2] = -1.0
        loc, ray_idx, _ = self._mesh.ray.intersects_location(origins, dirs, multiple_hits=False)
        out = np.full(u.size, _NO_HIT_MM)
        out[ray_idx] = loc[:, 2]
        self.casts += 1
        return out.reshape(u.shape)

    def points(self, pose: tuple[float, float, float], u: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Top heights (mm) at arbitrary pad points ``(u, v)`` for in-hand ``pose``."""
        ou, ov, th = pose
        c, s = np.cos(th), np.sin(th)
        du, dv = u - ou, v - ov
        return self._cast(c * du + s * dv, -s * du + c * dv)

    def height(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Top-surface height map (H, W) float32 mm under the gel for in-hand ``pose``."""
        key = (round(pose[0] / 0.02), round(pose[1] / 0.02), round(np.degrees(pose[2]) / 0.1))
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        q = (key[0] * 0.02, key[1] * 0.02, np.radians(key[2] * 0.1))
        h = self.points(q, self._u, self._v).astype(np.float32)
        h.setflags(write=False)
        self._cache[key] = h
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return h
