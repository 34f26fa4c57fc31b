"""``HeightGrid``: the one height map that both the physics (a MuJoCo hfield) and the policy's
elevation map (a torch sampler) read, so what the robot stands on and what it sees agree.

MuJoCo conventions used here (``engine_ray.c: mj_rayHfield``, ``engine_collision_convex.c:
mjc_ConvexHField``; MuJoCo-Warp ``collision_convex.py`` mirrors them):

- an hfield geom is centred on its geom frame; ``size = (rx, ry, elevation_z, base_z)``; vertex
  ``(row r, col c)`` sits at local ``x = -rx + 2 rx c / (ncol - 1)``, ``y = -ry + 2 ry r / (nrow - 1)``,
  ``z = data[r * ncol + c] * elevation_z`` with ``data`` rescaled by the compiler to [0, 1];
- rows run along y, columns along x, so ``heights[i, j]`` (x index i, y index j) is ``data[j * nx + i]``
  and MuJoCo's ``(nrow, ncol) = (ny, nx)``;
- each grid square is split along the diagonal from ``(c, r)`` to ``(c + 1, r + 1)`` into the triangles
  ``{(c, r), (c+1, r+1), (c+1, r)}`` (where ``fx >= fy``) and ``{(c, r), (c+1, r+1), (c, r+1)}``.
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import torch

# MuJoCo C stores ``nhfielddata`` and its hfield indices as ``int``, and MuJoCo-Warp indexes
# ``hfield_data`` with 32-bit ints: one hfield cannot hold more cells than this.
MAX_HFIELD_CELLS = 2**31 - 1

# Smallest elevation range given to MuJoCo (``size[2]`` must be > 0); used for a flat grid.
_MIN_ELEVATION_RANGE = 1e-3


class HeightGrid:
    """Heights on a regular xy grid, world frame.

    Args:
        heights: (nx, ny) terrain height in metres; ``heights[i, j]`` is at world
            ``(origin[0] + i * resolution, origin[1] + j * resolution)``; x along the first axis.
        resolution: grid spacing in metres (same along x and y).
        origin: world xy (m) of ``heights[0, 0]``.
        base_thickness: depth (m) of MuJoCo's solid base below the lowest height (hfield ``size[3]``).
    """

    def __init__(self, heights: np.ndarray, resolution: float, origin: Sequence[float] = (0.0, 0.0),
                 base_thickness: float = 1.0):
        heights = np.asarray(heights, dtype=np.float64)
        if heights.ndim != 2 or min(heights.shape) < 2:
            raise ValueError(f"heights must be a 2-D array of at least 2x2 points, got shape {heights.shape}")
        if not np.isfinite(heights).all():
            raise ValueError("heights contain non-finite values")
        if not (np.isfinite(resolution) and resolution > 0):
            raise ValueError(f"resolution must be a positive number of metres, got {resolution!r}")
        origin = tuple(float(v) for v in origin)
        if len(origin) != 2:
            raise ValueError(f"origin must be a world (x, y) pair, got {origin!r}")
        if not base_thickness > 0:
            raise ValueError(f"base_thickness must be > 0 m, got {base_thickness!r}")
        self.heights = heights
        self.resolution = float(resolution)
        self.origin = origin
        self.base_thickness = float(base_thickness)
        self._torch_cache: dict[tuple[torch.device, torch.dtype], torch.Tensor] = {}

    @property
    def shape(self) -> tuple[int, int]:
        """(nx, ny) number of grid points."""
        return self.heights.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """World (x_min, x_max, y_min, y_max) in metres covered by the grid points."""
        nx, ny = self.shape
        x0, y0 = self.origin
        return x0, x0 + (nx - 1) * self.resolution, y0, y0 + (ny - 1) * self.resolution

    def world_xy(self, i: np.ndarray | int, j: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """World xy (m) of grid indices ``(i, j)``."""
        return (self.origin[0] + np.asarray(i) * self.resolution,
                self.origin[1] + np.asarray(j) * self.resolution)

    def to_mujoco(self, spec: mujoco.MjSpec, name: str = "terrain") -> mujoco.MjsGeom:
        """Add this grid to ``spec`` as one hfield asset ``name`` and one world geom ``name``.

        Returns the geom (callers may set friction, contype, material...).
        """
        nx, ny = self.shape
        if nx * ny > MAX_HFIELD_CELLS:
            raise ValueError(f"height grid of {nx}x{ny} = {nx * ny} cells exceeds MuJoCo's hfield limit "
                             f"of {MAX_HFIELD_CELLS} cells (32-bit indices)")
        h_min, h_max = float(self.heights.min()), float(self.heights.max())
        elevation = max(h_max - h_min, _MIN_ELEVATION_RANGE)
        # Rows along y: MuJoCo's data[r, c] = heights[c, r]; pre-normalised to [0, 1] as the compiler would.
        data = ((self.heights - h_min) / elevation).T.astype(np.float32).ravel()
        x_min, x_max, y_min, y_max = self.extent
        rx, ry = (x_max - x_min) / 2, (y_max - y_min) / 2
        spec.add_hfield(name=name, size=[rx, ry, elevation, self.base_thickness], nrow=ny, ncol=nx,
                        userdata=data)
        return spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname=name,
                                       pos=[x_min + rx, y_min + ry, h_min])

    def torch_heights(self, device: torch.device | str = "cpu",
                      dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """(nx, ny) heights as a torch tensor on ``device`` (cached per device and dtype)."""
        key = (torch.device(device), dtype)
        if key not in self._torch_cache:
            self._torch_cache[key] = torch.as_tensor(self.heights, dtype=dtype, device=key[0])
        return self._torch_cache[key]

    def sample(self, xy: torch.Tensor) -> torch.Tensor:
        """Terrain height (m) at world points ``xy`` (..., 2), as MuJoCo's triangulated hfield surface.

        Returns (...) on ``xy``'s device and dtype (float32/float64). Points outside the grid take the
        height of the nearest grid edge (clamped). Vectorised, no Python loops: gathers of the cell's
        three triangle corners (the triangle chosen per point) and barycentric interpolation.
        """
        if xy.shape[-1] != 2:
            raise ValueError(f"xy must have a last dimension of 2 (world x, y), got shape {tuple(xy.shape)}")
        if not xy.is_floating_point():
            raise ValueError(f"xy must be a floating-point tensor, got dtype {xy.dtype}")
        heights = self.torch_heights(xy.device, xy.dtype)
        nx, ny = self.shape
        u = ((xy[..., 0] - self.origin[0]) / self.resolution).clamp(0.0, nx - 1.0)
        v = ((xy[..., 1] - self.origin[1]) / self.resolution).clamp(0.0, ny - 1.0)
        i = u.floor().clamp(max=nx - 2)
        j = v.floor().clamp(max=ny - 2)
        fx, fy = u - i, v - j
        flat = heights.view(-1)
        idx = i.long() * ny + j.long()
        # Lower-right triangle {00, 10, 11} where fx >= fy, upper-left {00, 01, 11} otherwise; in both,
        # h = h00 + a (h_mid - h00) + b (h11 - h_mid), a = max(fx, fy), b = min(fx, fy): exact on flat cells.
        lower = fx >= fy
        h00, h_mid, h11 = flat[idx], flat[torch.where(lower, idx + ny, idx + 1)], flat[idx + ny + 1]
        a, b = torch.maximum(fx, fy), torch.minimum(fx, fy)
        return h00 + a * (h_mid - h00) + b * (h11 - h_mid)

    def blocks(self, flat_tolerance: float = 0.01, min_cells: int = 16) -> list[HeightGrid]:
        """Rectangles of this grid (closed, sharing their edge grid lines, union exactly this surface):
        split in halves along the longer side until a block is flat (height range <= ``flat_tolerance``
        m) or at most ``min_cells`` cells along each side.

        What this is for: MuJoCo's ray-hfield test walks the cells under the part of the ray inside the
        hfield's bounding box, so one hfield with a 1 m pit costs tens of microseconds a ray; blocks keep
        each box thin where the ground is flat and small where it is not.
        """
        if not (flat_tolerance >= 0 and min_cells >= 1):
            raise ValueError(f"flat_tolerance must be >= 0 m and min_cells >= 1, got {flat_tolerance!r}, "
                             f"{min_cells!r}")
        out: list[tuple[int, int, int, int]] = []
        todo = [(0, self.shape[0] - 1, 0, self.shape[1] - 1)]
        while todo:
            i0, i1, j0, j1 = todo.pop()
            block = self.heights[i0:i1 + 1, j0:j1 + 1]
            if np.ptp(block) <= flat_tolerance or max(i1 - i0, j1 - j0) <= min_cells:
                out.append((i0, i1, j0, j1))
            elif i1 - i0 >= j1 - j0:
                mid = (i0 + i1) // 2
                todo += [(i0, mid, j0, j1), (mid, i1, j0, j1)]
            else:
                mid = (j0 + j1) // 2
                todo += [(i0, i1, j0, mid), (i0, i1, mid, j1)]
        return [HeightGrid(self.heights[i0:i1 + 1, j0:j1 + 1], self.resolution, self.world_xy(i0, j0),
                           self.base_thickness) for i0, i1, j0, j1 in sorted(out)]

    def __repr__(self) -> str:
        nx, ny = self.shape
        return f"HeightGrid({nx}x{ny}, resolution={self.resolution} m, origin={self.origin})"
