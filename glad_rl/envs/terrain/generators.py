"""Sub-terrain generators of both training stages (paper, "Training Details", Fig. 4).

Each generator is ``f(difficulty, rng, size=8.0, resolution=0.025, platform=2.0) -> heights`` with
``difficulty`` in [0, 1], ``rng`` a seeded ``numpy.random.Generator`` and ``heights`` an (n, n) array in
metres, ``n = round(size / resolution)``, tile-local: point ``[i, j]`` at
``((i - (n-1)/2) res, (j - (n-1)/2) res)`` so the tile centre is (0, 0). Every tile has a flat square
spawn platform of side ``platform`` (m) in its centre; the walking surface away from stairs and slopes
is at 0 m and tile borders are at 0 m, so tiles join without steps. Pits (gaps, space between stones,
beams and pillars) are ``PIT_DEPTH`` deep.

Difficulty scales each type's hard parameter monotonically and linearly; ranges are documented per
generator with their source. "Ours" means our choice, following legged_gym / Isaac Lab / AME practice
scaled to the Unitree G1 (leg length about 0.7 m, foot about 0.2 m x 0.07 m).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from glad_rl.envs.terrain.canvas import Canvas

PIT_DEPTH = 1.0
"""Depth (m) of every pit below the walking surface (the brief: a gap is a pit at least ~1 m deep)."""

MAX_RESOLUTION_STONES = 0.025
"""Coarsest resolution (m) for sparse-foothold terrain: a 20 cm stone top spans at least 8 cells."""

MAX_RESOLUTION_COARSE = 0.1
"""Coarsest resolution (m) for terrain without fine footholds (stairs, slopes, rough, grid, obstacles)."""


def _lerp(lo: float, hi: float, difficulty: float) -> float:
    return lo + (hi - lo) * difficulty


def _tile(difficulty: float, size: float, resolution: float, platform: float, max_resolution: float,
          fill: float = 0.0) -> Canvas:
    """Validate the tile arguments and return a centred canvas filled with ``fill``."""
    if not 0.0 <= difficulty <= 1.0:
        raise ValueError(f"difficulty must be in [0, 1], got {difficulty!r}")
    if not 0.0 < resolution <= max_resolution + 1e-12:
        raise ValueError(f"resolution {resolution!r} m is outside (0, {max_resolution}] m for this terrain")
    if not 0.0 < platform <= size - 1.0:
        raise ValueError(f"platform {platform!r} m must be in (0, size - 1 m] for a tile of size {size!r} m")
    n = int(round(size / resolution))
    half = (n - 1) / 2 * resolution
    return Canvas(n, n, resolution, (-half, -half), fill)


def _chebyshev(canvas: Canvas) -> np.ndarray:
    """(n, n) distance max(|x|, |y|) of every point from the tile centre (m)."""
    return np.maximum(np.abs(canvas.x)[:, None], np.abs(canvas.y)[None, :])


def _flatten_platform(canvas: Canvas, platform: float, z: float = 0.0) -> np.ndarray:
    half = platform / 2
    canvas.fill_rect(-half, half, -half, half, z)
    return canvas.heights


def flat(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
         platform: float = 2.0) -> np.ndarray:
    """Flat ground at 0 m at every difficulty (mjlab's and legged_gym's flat share of the curriculum)."""
    return _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE).heights


def _pyramid_stairs(difficulty, size, resolution, platform, sign: float) -> np.ndarray:
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    step_height, tread = _lerp(0.05, 0.20, difficulty), 0.30
    r = _chebyshev(canvas)
    num_steps = int((size / 2 - platform / 2 - 0.5) // tread)  # leave a >= 0.5 m flat rim at 0 m
    ring = np.ceil((r - platform / 2) / tread - 1e-9).clip(0, num_steps)  # 0 on the platform
    canvas.heights[:] = sign * step_height * (num_steps - ring)
    return canvas.heights


def stairs_up(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
              platform: float = 2.0) -> np.ndarray:
    """Pyramid stairs climbed walking outward (platform at the bottom, tile edge at 0 m).

    Step height 0.05 -> 0.20 m (ours: legged_gym uses 0.05 + 0.18 d; capped at 0.20 m for the G1);
    tread 0.30 m (paper, "Real-world Deployment": 30 cm treads).
    """
    return _pyramid_stairs(difficulty, size, resolution, platform, sign=-1.0)


def stairs_down(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
                platform: float = 2.0) -> np.ndarray:
    """Pyramid stairs descended walking outward (platform on top); same ranges as :func:`stairs_up`."""
    return _pyramid_stairs(difficulty, size, resolution, platform, sign=1.0)


def random_grid(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
                platform: float = 2.0) -> np.ndarray:
    """Square boxes of 0.45 m (Isaac Lab ``MeshRandomGridTerrainCfg`` default grid width) with heights
    uniform in [-a, a], a = 0.02 -> 0.12 m (ours, Isaac Lab's 0.025-0.2 m range scaled to the G1)."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    amplitude, cell = _lerp(0.02, 0.12, difficulty), 0.45
    ix = np.floor((canvas.x - canvas.x[0]) / cell).astype(int)
    ncell = ix.max() + 1
    box_heights = rng.uniform(-amplitude, amplitude, (ncell, ncell))
    canvas.heights[:] = box_heights[ix[:, None], ix[None, :]]
    return _flatten_platform(canvas, platform)


def random_rough(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
                 platform: float = 2.0) -> np.ndarray:
    """Uniform height noise in [-a, a] on a 0.2 m control grid, bilinearly interpolated;
    a = 0.02 -> 0.08 m (ours; legged_gym's ``random_uniform_terrain`` uses +-0.05 m on a 0.2 m grid)."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    amplitude, spacing = _lerp(0.02, 0.08, difficulty), 0.2
    u = (canvas.x - canvas.x[0]) / spacing
    ncontrol = int(np.ceil(u.max())) + 1
    control = rng.uniform(-amplitude, amplitude, (ncontrol + 1, ncontrol + 1))
    i0 = np.floor(u).astype(int)
    f = u - i0
    # Separable bilinear interpolation (numpy has no 2-D regular-grid interpolator without scipy).
    rows = control[i0] * (1 - f)[:, None] + control[i0 + 1] * f[:, None]
    canvas.heights[:] = rows[:, i0] * (1 - f)[None, :] + rows[:, i0 + 1] * f[None, :]
    return _flatten_platform(canvas, platform)


def slopes(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
           platform: float = 2.0) -> np.ndarray:
    """Pyramid slope up or down (drawn from ``rng``), gradient 0 -> 0.4 (legged_gym: slope = 0.4 d),
    flat platform in the middle, tile edge at 0 m."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    gradient = _lerp(0.0, 0.4, difficulty) * rng.choice([-1.0, 1.0])
    r = _chebyshev(canvas)
    canvas.heights[:] = gradient * (r.max() - np.maximum(r, platform / 2))
    return canvas.heights


def stepping_stones(difficulty: float, rng: np.random.Generator, size: float = 8.0,
                    resolution: float = 0.025, platform: float = 2.0) -> np.ndarray:
    """Densely tiled square stones over a pit (stage 1). Stone side 0.8 -> 0.3 m, gap between stones
    0.05 -> 0.25 m, top heights uniform in +-0.05 d m (ours, following legged_gym's
    ``stepping_stones_terrain``: side 1.5 (1.05 - d) m, gap 0.05-0.1 m, for a quadruped)."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_STONES, fill=-PIT_DEPTH)
    side, gap = _lerp(0.8, 0.3, difficulty), _lerp(0.05, 0.25, difficulty)
    pitch = side + gap
    offset = rng.uniform(0.0, pitch, 2)
    starts_x = np.arange(-size / 2 - offset[0], size / 2, pitch)
    starts_y = np.arange(-size / 2 - offset[1], size / 2, pitch)
    tops = rng.uniform(-0.05, 0.05, (len(starts_x), len(starts_y))) * difficulty
    for a, x0 in enumerate(starts_x):
        for b, y0 in enumerate(starts_y):
            canvas.fill_rect(canvas.snap(x0), canvas.snap(x0) + side, canvas.snap(y0, 1),
                             canvas.snap(y0, 1) + side, tops[a, b])
    return _flatten_platform(canvas, platform)


def gaps(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
         platform: float = 2.0) -> np.ndarray:
    """Concentric square gap rings around the platform. Gap width 0.1 -> 0.5 m (max: paper,
    "Real-world Deployment": maximum training gap 50 cm; min ours), 0.8 m of ground between gaps (ours)."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    width, ground = _lerp(0.1, 0.5, difficulty), 0.8
    r = _chebyshev(canvas)
    # Distance past the platform edge, folded into one period of (gap, ground).
    phase = np.mod(r - platform / 2, width + ground)
    pit = (r > platform / 2) & (phase > 1e-9) & (phase < width - 1e-9) & (r < size / 2 - 0.5)
    canvas.heights[pit] = -PIT_DEPTH
    return canvas.heights


def _stone_lanes(difficulty, rng, size, resolution, platform, rows: str) -> np.ndarray:
    """Stage-2 stone lanes along +-x and +-y from the platform to the tile edge, pits elsewhere.

    ``rows``: "single" (one row on the lane axis), "parallel" (left and right stones side by side) or
    "alternating" (left and right offset by half a pitch).
    """
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_STONES, fill=-PIT_DEPTH)
    side, gap = _lerp(0.5, 0.2, difficulty), _lerp(0.05, 0.25, difficulty)
    pitch = side + gap
    lateral = 0.0 if rows == "single" else (side + 0.10) / 2  # row centres, 10 cm between rows
    row_offsets = [0.0] if rows == "single" else [-lateral, lateral]
    jitter = 0.02 * difficulty
    for axis_sign in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        for r, y_row in enumerate(row_offsets):
            shift = pitch / 2 if rows == "alternating" and r == 1 else 0.0
            along = np.arange(platform / 2 + gap + shift, size / 2 - side, pitch)
            for s in along:
                s = s + rng.uniform(-jitter, jitter)
                t = y_row + rng.uniform(-jitter, jitter)
                top = rng.uniform(-0.05, 0.05) * difficulty
                # Stone centre in tile coordinates, lane along x (axis_sign[0]) or y (axis_sign[1]).
                along_c = s + side / 2
                cx, cy = (axis_sign[0] * along_c, t) if axis_sign[0] else (t, axis_sign[1] * along_c)
                x0, y0 = canvas.snap(cx - side / 2), canvas.snap(cy - side / 2, 1)
                canvas.fill_rect(x0, x0 + side, y0, y0 + side, top)
    return _flatten_platform(canvas, platform)


def stones_single(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
                  platform: float = 2.0) -> np.ndarray:
    """Single-row stepping stones in four lanes (+-x, +-y) from the platform. Stone side 0.5 -> 0.2 m
    (the hardest matches the test courses' 20 cm tops: paper, "Unseen Terrain Performance"), gap along the
    lane 0.05 -> 0.25 m, position jitter +-0.02 d m, top heights +-0.05 d m (ours)."""
    return _stone_lanes(difficulty, rng, size, resolution, platform, "single")


def stones_parallel(difficulty: float, rng: np.random.Generator, size: float = 8.0,
                    resolution: float = 0.025, platform: float = 2.0) -> np.ndarray:
    """Two parallel rows of stones side by side, 10 cm apart; ranges as :func:`stones_single`."""
    return _stone_lanes(difficulty, rng, size, resolution, platform, "parallel")


def stones_alternating(difficulty: float, rng: np.random.Generator, size: float = 8.0,
                       resolution: float = 0.025, platform: float = 2.0) -> np.ndarray:
    """Two rows offset by half a pitch (left, right, left...); ranges as :func:`stones_single`."""
    return _stone_lanes(difficulty, rng, size, resolution, platform, "alternating")


def rails(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
          platform: float = 2.0) -> np.ndarray:
    """Narrow beams along +-x and +-y through the platform over a pit. Beam width 0.6 -> 0.2 m (ours,
    down to the 20 cm of the stone courses); beam top height +-0.05 d m per beam (ours)."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_STONES, fill=-PIT_DEPTH)
    width = _lerp(0.6, 0.2, difficulty)
    lo = canvas.snap(-width / 2)
    tops = rng.uniform(-0.05, 0.05, 2) * difficulty
    canvas.fill_rect(-size, size, lo, lo + width, tops[0])
    canvas.fill_rect(lo, lo + width, -size, size, tops[1])
    return _flatten_platform(canvas, platform)


def obstacles(difficulty: float, rng: np.random.Generator, size: float = 8.0, resolution: float = 0.025,
              platform: float = 2.0) -> np.ndarray:
    """Randomly placed vertical cylinders on flat ground, radius uniform in [0.15, 0.35] m, 1.5 m tall
    (tall enough that the robot must walk around them), 5 -> 40 cylinders per 8 m x 8 m tile, scaled by
    the tile's free area (ours; paper Fig. 4: "randomly distributed cylindrical obstacles")."""
    canvas = _tile(difficulty, size, resolution, platform, MAX_RESOLUTION_COARSE)
    free_area = size**2 - platform**2
    count = int(round(_lerp(5, 40, difficulty) * free_area / (8.0**2 - 2.0**2)))
    placed = 0
    while placed < count:
        radius = rng.uniform(0.15, 0.35)
        cx, cy = rng.uniform(-size / 2, size / 2, 2)
        if max(abs(cx), abs(cy)) < platform / 2 + radius + 0.2:  # keep the platform and its rim clear
            continue
        canvas.fill_disc(cx, cy, radius, 1.5)
        placed += 1
    return canvas.heights


Generator = Callable[..., np.ndarray]


@dataclass(frozen=True)
class TerrainType:
    """A named sub-terrain generator and the coarsest resolution (m) it supports."""

    name: str
    fn: Generator
    max_resolution: float
    directional: bool = False  # True: walkable only along the tile's x/y lanes through the platform


TERRAIN_TYPES: dict[str, TerrainType] = {t.name: t for t in [
    TerrainType("flat", flat, MAX_RESOLUTION_COARSE),
    TerrainType("stairs_up", stairs_up, MAX_RESOLUTION_COARSE),
    TerrainType("stairs_down", stairs_down, MAX_RESOLUTION_COARSE),
    TerrainType("random_grid", random_grid, MAX_RESOLUTION_COARSE),
    TerrainType("random_rough", random_rough, MAX_RESOLUTION_COARSE),
    TerrainType("slopes", slopes, MAX_RESOLUTION_COARSE),
    TerrainType("stepping_stones", stepping_stones, MAX_RESOLUTION_STONES),
    TerrainType("gaps", gaps, MAX_RESOLUTION_COARSE),
    TerrainType("stones_parallel", stones_parallel, MAX_RESOLUTION_STONES, directional=True),
    TerrainType("stones_single", stones_single, MAX_RESOLUTION_STONES, directional=True),
    TerrainType("stones_alternating", stones_alternating, MAX_RESOLUTION_STONES, directional=True),
    TerrainType("rails", rails, MAX_RESOLUTION_STONES, directional=True),
    TerrainType("obstacles", obstacles, MAX_RESOLUTION_COARSE),
]}

STAGE_TYPES: dict[int, tuple[str, ...]] = {
    # Paper, "Training Details": stairs, random grids, random rough, slopes, dense stepping stones, gaps.
    1: ("stairs_up", "stairs_down", "random_grid", "random_rough", "slopes", "stepping_stones", "gaps"),
    # Stage 2 keeps stairs and gaps, swaps dense stones for parallel/single/alternating rows, adds rails
    # and cylindrical obstacles.
    2: ("stairs_up", "stairs_down", "gaps", "stones_parallel", "stones_single", "stones_alternating",
        "rails", "obstacles"),
}


def terrain_type(name: str) -> TerrainType:
    """Look up a terrain type by name; ValueError names an unknown one."""
    if name not in TERRAIN_TYPES:
        raise ValueError(f"unknown terrain type {name!r}; choose one of {sorted(TERRAIN_TYPES)}")
    return TERRAIN_TYPES[name]
