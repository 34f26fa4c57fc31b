"""``TerrainLayout``: the curriculum's levels x types tiles of one training stage in one ``HeightGrid``.

Levels run along world +x (level ``l`` has difficulty ``l / (num_levels - 1)``, paper "Training Details":
a ten-level curriculum), terrain types along world +y, as in legged_gym's terrain curriculum. Tile
``(0, 0)``'s first grid point is at world (0, 0); a flat border at 0 m surrounds all tiles.

The physics may see the layout as several hfields (``hfields``): split into tiles (each with its own
bounding box, so MuJoCo rejects distant tiles and geoms above a tile's top early) or into blocks of
different resolution (``coarse_resolution`` for the types that allow it). ``grid`` is always the exact
union of those hfields at the finest resolution, so the elevation map still samples what the physics
collides with.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from glad_rl.envs.terrain.generators import STAGE_TYPES, TERRAIN_TYPES, terrain_type
from glad_rl.envs.terrain.grid import MAX_HFIELD_CELLS, HeightGrid

#: Values of ``TerrainLayout(split=...)``.
SPLITS = ("none", "tiles")

DEFAULT_MAX_CELLS = 2**26
"""Default cap on layout cells (67 M): our practical memory limit on one process (float64 heights here,
float32 copies in MjSpec, MjModel and MuJoCo-Warp: ~1 GB). The hard limit is ``MAX_HFIELD_CELLS``."""


class TerrainLayout:
    """Ten-level training layout of one stage.

    Args:
        stage: 1 or 2 (selects :data:`STAGE_TYPES`).
        seed: seeds every tile's generator (tile ``(level, type)`` draws from
            ``numpy.random.default_rng([seed, stage, level, type])``).
        num_levels: curriculum levels (rows along x); paper: 10.
        types: subset of the stage's type names (default all), e.g. for a small test layout.
        tile_size: tile side (m); default 8 m.
        resolution: grid spacing (m); default 0.025 m (a 20 cm stone spans 8 cells).
        platform: side (m) of each tile's flat spawn platform.
        border: width (m) of the flat ground around the layout.
        max_cells: refuse layouts with more grid cells than this (ValueError).
        coarse_resolution: grid spacing (m) of the tiles whose type allows it (``TerrainType.max_resolution``
            >= it; the border too), an integer multiple of ``resolution`` that divides ``tile_size`` and
            ``border``; the other tiles keep ``resolution``. None (default): every tile at ``resolution``.
            A coarse tile is its generator's output at ``coarse_resolution`` (a stair riser spans one
            coarse cell); the layout then ends on the next coarse grid line (one more point of border).
        split: how the physics sees the layout (:data:`SPLITS`): ``"none"`` (default), one hfield per
            run of neighbouring type columns of equal resolution (a single hfield without
            ``coarse_resolution``); ``"tiles"``, one hfield per tile and per border piece.

    Attributes:
        grid: the :class:`HeightGrid` at ``resolution``: the elevation map's sampler, the exact union of
            ``hfields``.
        hfields: the physics' height fields (one MuJoCo hfield geom each; ``[grid]`` by default). Blocks
            share their edge grid lines; a coarse block's cells are exactly ``grid``'s surface there.
        type_resolutions: (num_types,) grid spacing (m) of each type's tiles.
        tile_origins: (num_levels, num_types, 2) world xy (m) of each tile's platform centre.
        num_levels, num_types, type_names, tile_size.
        directional: (num_types,) bool, True for types walkable only along the tile's x/y lanes.
    """

    def __init__(self, stage: int, seed: int, num_levels: int = 10, types: Sequence[str] | None = None,
                 tile_size: float = 8.0, resolution: float = 0.025, platform: float = 2.0,
                 border: float = 4.0, max_cells: int = DEFAULT_MAX_CELLS,
                 coarse_resolution: float | None = None, split: str = "none"):
        if stage not in STAGE_TYPES:
            raise ValueError(f"stage must be one of {sorted(STAGE_TYPES)}, got {stage!r}")
        if num_levels < 1:
            raise ValueError(f"num_levels must be >= 1, got {num_levels!r}")
        types = tuple(STAGE_TYPES[stage] if types is None else types)
        if not types:
            raise ValueError("types must name at least one terrain type")
        kinds = [terrain_type(name) for name in types]
        if border < 0:
            raise ValueError(f"border must be >= 0 m, got {border!r}")
        if not 0 < max_cells <= MAX_HFIELD_CELLS:
            raise ValueError(f"max_cells must be in (0, {MAX_HFIELD_CELLS}], got {max_cells!r}")
        if split not in SPLITS:
            raise ValueError(f"unknown split {split!r}; choose one of {SPLITS}")
        n = int(round(tile_size / resolution))
        nb = int(round(border / resolution))
        k = _coarse_factor(coarse_resolution, resolution, n, nb)
        coarsest = max(kind.max_resolution for kind in TERRAIN_TYPES.values())
        if k > 1 and coarse_resolution > coarsest + 1e-12:
            raise ValueError(f"coarse_resolution {coarse_resolution!r} m is coarser than any terrain type "
                             f"allows ({coarsest} m)")
        coarse = [k > 1 and kind.max_resolution >= coarse_resolution - 1e-12 for kind in kinds]
        k = k if any(coarse) else 1
        shape = (2 * nb + num_levels * n, 2 * nb + len(types) * n)
        if shape[0] * shape[1] > max_cells:
            raise ValueError(f"layout of {shape[0]}x{shape[1]} = {shape[0] * shape[1]} cells exceeds "
                             f"max_cells={max_cells}; use fewer levels or types, smaller tiles or a coarser "
                             "resolution")
        shape = (-(-(shape[0] - 1) // k) * k + 1, -(-(shape[1] - 1) // k) * k + 1)  # end on a coarse line
        # Every k-th grid line carries the coarse lattice: coarse tiles' points, fine tiles' points on it and
        # the border. ``grid`` is the lattice's triangulated surface at the fine resolution, with the fine
        # tiles written over it.
        lattice = np.zeros(((shape[0] - 1) // k + 1, (shape[1] - 1) // k + 1))
        fine_tiles = []
        for level in range(num_levels):
            difficulty = level / max(num_levels - 1, 1)
            for t, kind in enumerate(kinds):
                rng = np.random.default_rng([seed, stage, level, t])
                res = resolution * k if coarse[t] else resolution
                tile = kind.fn(difficulty, rng, size=tile_size, resolution=res, platform=platform)
                i0, j0 = nb + level * n, nb + t * n
                if coarse[t]:
                    lattice[i0 // k:(i0 + n) // k, j0 // k:(j0 + n) // k] = tile
                else:
                    fine_tiles.append((i0, j0, tile))
                    lattice[i0 // k:(i0 + n - 1) // k + 1, j0 // k:(j0 + n - 1) // k + 1] = tile[::k, ::k]
        heights = _refine(lattice, k)
        for i0, j0, tile in fine_tiles:
            heights[i0:i0 + n, j0:j0 + n] = tile
        self.grid = HeightGrid(heights, resolution, origin=(-nb * resolution, -nb * resolution))
        self.type_resolutions = [resolution * k if c else resolution for c in coarse]
        self.hfields = _blocks(self.grid, k, coarse, n, nb, num_levels, split)
        half = [(n // k - 1) / 2 * k if c else (n - 1) / 2 for c in coarse]  # platform centre, grid steps
        self.tile_origins = np.stack(np.broadcast_arrays(
            (np.arange(num_levels)[:, None] * n + np.array(half)[None]) * resolution,
            (np.arange(len(types))[None] * n + np.array(half)[None]) * resolution), axis=-1)
        self.stage, self.seed = stage, seed
        self.num_levels, self.num_types = num_levels, len(types)
        self.type_names = list(types)
        self.tile_size = n * resolution
        self.directional = np.array([kind.directional for kind in kinds])

    def tile_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(level, type) int indices, clipped to the layout, of the tiles under world points xy (..., 2)."""
        xy = np.asarray(xy, dtype=np.float64)
        half = self.grid.resolution / 2  # tile k spans grid points [k n, (k + 1) n - 1]: cell-centred edges
        level = np.floor((xy[..., 0] + half) / self.tile_size).astype(np.int64).clip(0, self.num_levels - 1)
        kind = np.floor((xy[..., 1] + half) / self.tile_size).astype(np.int64).clip(0, self.num_types - 1)
        return level, kind

    def __repr__(self) -> str:
        return (f"TerrainLayout(stage={self.stage}, seed={self.seed}, levels={self.num_levels}, "
                f"types={self.type_names}, grid={self.grid})")


def _coarse_factor(coarse_resolution: float | None, resolution: float, n: int, nb: int) -> int:
    """Fine cells per coarse cell (1 without ``coarse_resolution``); ValueError names a value that is not an
    integer multiple of ``resolution`` or does not divide the tile (``n`` cells) and border (``nb``)."""
    if coarse_resolution is None:
        return 1
    ratio = coarse_resolution / resolution
    k = int(round(ratio)) if np.isfinite(ratio) else 0
    if k < 1 or abs(ratio - k) > 1e-9:
        raise ValueError(f"coarse_resolution {coarse_resolution!r} m must be an integer multiple of the "
                         f"resolution {resolution!r} m")
    if n % k or nb % k:
        raise ValueError(f"coarse_resolution {coarse_resolution!r} m must divide the tile size "
                         f"({n * resolution:g} m) and the border ({nb * resolution:g} m)")
    return k


def _refine(lattice: np.ndarray, k: int) -> np.ndarray:
    """Heights of ``lattice``'s triangulated surface (MuJoCo's: split along the (c, r)-(c+1, r+1)
    diagonal) at every point of the k-times finer grid, exactly; ``lattice`` itself for k = 1."""
    if k == 1:
        return lattice
    nx, ny = lattice.shape
    out = np.empty(((nx - 1) * k + 1, (ny - 1) * k + 1))
    h00, h10, h01, h11 = lattice[:-1, :-1], lattice[1:, :-1], lattice[:-1, 1:], lattice[1:, 1:]
    for u in range(k):
        for v in range(k):
            fx, fy = u / k, v / k
            mid = h10 if fx >= fy else h01
            out[u:-1:k, v:-1:k] = h00 + max(fx, fy) * (mid - h00) + min(fx, fy) * (h11 - mid)
    f = np.arange(k) / k
    out[-1, :-1] = (lattice[-1, :-1, None] + f * (lattice[-1, 1:, None] - lattice[-1, :-1, None])).ravel()
    out[:-1, -1] = (lattice[:-1, -1, None] + f * (lattice[1:, -1, None] - lattice[:-1, -1, None])).ravel()
    out[-1, -1] = lattice[-1, -1]
    return out


def _blocks(grid: HeightGrid, k: int, coarse: list[bool], n: int, nb: int, num_levels: int, split: str
            ) -> list[HeightGrid]:
    """The physics' hfields: rectangles of ``grid`` (closed, sharing edge lines) at the fine resolution or,
    where every cell of the rectangle is a coarse lattice cell, at k times it.

    Type column t owns grid lines ``nb + t n`` up to the next column's first line. Where a coarse column
    meets a fine one after it, the coarse lattice cell before the fine column's first line also holds fine
    points on its edge, so the boundary moves one coarse cell back (to the fine side).
    """
    nx, ny = grid.shape
    if k == 1 and split == "none":
        return [grid]
    # y segments: low border, the type columns, high border (k: steps per cell of the segment's grid).
    starts = [0] + [nb + t * n for t in range(len(coarse))] + [nb + len(coarse) * n]
    steps = [k] + [k if c else 1 for c in coarse] + [k]
    bounds = [0] + [s - k if steps[i] > 1 and steps[i + 1] == 1 else s
                    for i, s in enumerate(starts[1:])] + [ny - 1]
    spans = zip(bounds[:-1], bounds[1:], steps, strict=True)
    segments = [(max(a, 0), min(b, ny - 1), step) for a, b, step in spans if min(b, ny - 1) > max(a, 0)]
    if split == "none":
        merged = [segments[0]]
        for a, b, step in segments[1:]:
            if step == merged[-1][2]:
                merged[-1] = (merged[-1][0], b, step)
            else:
                merged.append((a, b, step))
        segments, xs = merged, [0, nx - 1]
    else:
        xs = sorted({0, nx - 1} | {nb + level * n for level in range(num_levels + 1) if nb + level * n < nx})
    return [HeightGrid(grid.heights[i0:i1 + 1:step, j0:j1 + 1:step], grid.resolution * step,
                       origin=grid.world_xy(i0, j0), base_thickness=grid.base_thickness)
            for i0, i1 in zip(xs[:-1], xs[1:], strict=True) for j0, j1, step in segments]
