"""``Canvas``: rasterise simple solids (boxes, convex polygons, discs) into a height array.

A grid point belongs to a shape when it lies inside it or on its boundary (tolerance 1e-9 m), so a
20 cm box whose edges sit on grid points covers 0.2 / resolution + 1 points: a flat top of exactly
20 cm on MuJoCo's triangulated surface.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-9


class Canvas:
    """Heights (nx, ny) in metres with point ``[i, j]`` at ``(x0 + i * res, y0 + j * res)``."""

    def __init__(self, nx: int, ny: int, resolution: float, origin: tuple[float, float], fill: float = 0.0):
        self.heights = np.full((nx, ny), float(fill))
        self.resolution = float(resolution)
        self.origin = (float(origin[0]), float(origin[1]))
        self.x = self.origin[0] + np.arange(nx) * self.resolution
        self.y = self.origin[1] + np.arange(ny) * self.resolution

    def _span(self, lo: float, hi: float, axis: int) -> slice:
        """Index slice of the grid points with ``lo <= coordinate <= hi`` along ``axis``."""
        o = self.origin[axis]
        n = self.heights.shape[axis]
        i0 = max(int(np.ceil((lo - o) / self.resolution - _EPS)), 0)
        i1 = min(int(np.floor((hi - o) / self.resolution + _EPS)), n - 1)
        return slice(i0, max(i1 + 1, i0))

    def snap(self, x: float, axis: int = 0) -> float:
        """Nearest grid coordinate to ``x`` along ``axis``."""
        o = self.origin[axis]
        return o + round((x - o) / self.resolution) * self.resolution

    def fill_rect(self, x0: float, x1: float, y0: float, y1: float, z: float) -> None:
        """Set heights to ``z`` on the closed box ``[x0, x1] x [y0, y1]``."""
        self.heights[self._span(x0, x1, 0), self._span(y0, y1, 1)] = z

    def _window(self, x0: float, x1: float, y0: float, y1: float):
        sx, sy = self._span(x0, x1, 0), self._span(y0, y1, 1)
        gx, gy = np.meshgrid(self.x[sx], self.y[sy], indexing="ij")
        return sx, sy, gx, gy

    def fill_polygon(self, vertices: np.ndarray, z: float) -> None:
        """Set heights to ``z`` inside the convex polygon ``vertices`` (k, 2), counter-clockwise."""
        v = np.asarray(vertices, dtype=np.float64)
        sx, sy, gx, gy = self._window(v[:, 0].min(), v[:, 0].max(), v[:, 1].min(), v[:, 1].max())
        edge = np.roll(v, -1, axis=0) - v
        # Inside a CCW convex polygon: every edge's cross product with (point - edge start) is >= 0.
        cross = (edge[:, 0, None, None] * (gy[None] - v[:, 1, None, None])
                 - edge[:, 1, None, None] * (gx[None] - v[:, 0, None, None]))
        inside = (cross >= -_EPS).all(axis=0)
        self.heights[sx, sy][inside] = z  # basic slicing: a view, written in place

    def fill_disc(self, cx: float, cy: float, radius: float, z: float) -> None:
        """Set heights to ``z`` on the closed disc of ``radius`` (m) around ``(cx, cy)``."""
        sx, sy, gx, gy = self._window(cx - radius, cx + radius, cy - radius, cy + radius)
        self.heights[sx, sy][(gx - cx) ** 2 + (gy - cy) ** 2 <= radius**2 + _EPS] = z
