"""``TerrainLayout``: the curriculum's levels x types tiles of one training stage in one ``HeightGrid``.

Levels run along world +x (level ``l`` has difficulty ``l / (num_levels - 1)``, paper "Training Details":
a ten-level curriculum), terrain types along world +y, as in legged_gym's terrain curriculum. Tile
``(0, 0)``'s first grid point is at world (0, 0); a flat border at 0 m surrounds all tiles.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from glad_rl.envs.terrain.generators import STAGE_TYPES, terrain_type
from glad_rl.envs.terrain.grid import MAX_HFIELD_CELLS, HeightGrid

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

    Attributes:
        grid: the :class:`HeightGrid`.
        tile_origins: (num_levels, num_types, 2) world xy (m) of each tile's platform centre.
        num_levels, num_types, type_names, tile_size.
        directional: (num_types,) bool, True for types walkable only along the tile's x/y lanes.
    """

    def __init__(self, stage: int, seed: int, num_levels: int = 10, types: Sequence[str] | None = None,
                 tile_size: float = 8.0, resolution: float = 0.025, platform: float = 2.0,
                 border: float = 4.0, max_cells: int = DEFAULT_MAX_CELLS):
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
        n = int(round(tile_size / resolution))
        nb = int(round(border / resolution))
        shape = (2 * nb + num_levels * n, 2 * nb + len(types) * n)
        if shape[0] * shape[1] > max_cells:
            raise ValueError(f"layout of {shape[0]}x{shape[1]} = {shape[0] * shape[1]} cells exceeds "
                             f"max_cells={max_cells}; use fewer levels or types, smaller tiles or a coarser "
                             "resolution")
        heights = np.zeros(shape)
        for level in range(num_levels):
            difficulty = level / max(num_levels - 1, 1)
            for t, kind in enumerate(kinds):
                rng = np.random.default_rng([seed, stage, level, t])
                tile = kind.fn(difficulty, rng, size=tile_size, resolution=resolution, platform=platform)
                i0, j0 = nb + level * n, nb + t * n
                heights[i0:i0 + n, j0:j0 + n] = tile
        self.grid = HeightGrid(heights, resolution, origin=(-nb * resolution, -nb * resolution))
        centre = (np.arange(max(num_levels, len(types))) * n + (n - 1) / 2) * resolution
        self.tile_origins = np.stack(np.meshgrid(centre[:num_levels], centre[:len(types)], indexing="ij"),
                                     axis=-1)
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
