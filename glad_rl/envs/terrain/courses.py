"""The four 10 m simulation test courses (paper, "Unseen Terrain Performance", Fig. 5).

(a) alternating double-row stepping stones turning into a single row, (b) a single row with random
lateral offsets, both with 20 cm x 20 cm stone tops; (c) randomly distributed irregular pentagonal
pillars; (d) pentagonal pillars along a sinusoidal path. Robots start facing +x on a flat start
platform, the course runs from ``start_x`` to ``finish_x = start_x + 10`` m, then a flat finish
platform; everything else is a ``PIT_DEPTH`` pit. Layout parameters not given by the paper (pitches,
offsets, pillar sizes, sinusoid amplitude and wavelength) are ours and listed per course below.

Instances: instance ``k`` of ``(name, seed)`` draws from ``numpy.random.default_rng([seed, k, ord(name)])``
and occupies the lane centred at world ``y = k * LANE_WIDTH``, so the same seed gives identical
instances and ``make_test_course(name, seed)`` is instance 0 of ``make_test_courses(name, seed)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from glad_rl.envs.config import COURSE_LENGTH, COURSE_NAMES
from glad_rl.envs.terrain.canvas import Canvas
from glad_rl.envs.terrain.generators import MAX_RESOLUTION_STONES, PIT_DEPTH
from glad_rl.envs.terrain.grid import HeightGrid

STONE_SIDE = 0.20  # m, paper: "20 cm x 20 cm top surfaces"
LANE_WIDTH = 2.5  # m along y per instance (ours)
START_PLATFORM = 2.0  # m of flat ground before start_x (ours)
FINISH_PLATFORM = 2.0  # m of flat ground after finish_x (ours)
PLATFORM_WIDTH = 2.0  # m, y extent of start/finish platforms; 0.5 m of pit separates lanes (ours)
_MARGIN = 0.5  # m of pit before the start platform and after the finish platform
_LAST_CLEARANCE = 0.35  # m, no foothold centre closer than this to the finish line: a real last gap


@dataclass
class TestCourse:
    """One course instance. ``spawn_pose`` = (x, y, z, yaw): z is the terrain height (m) under the spawn
    point (add the robot's standing base height), yaw 0 faces +x. ``footholds_xy`` (M, 2): centres of its
    stones / pillars (world m); ``params``: the instance's random layout parameters."""

    __test__ = False  # not a pytest class

    grid: HeightGrid
    name: str
    start_x: float
    finish_x: float
    spawn_pose: tuple[float, float, float, float]
    footholds_xy: np.ndarray
    params: dict = field(default_factory=dict)


@dataclass
class TestCourseSet:
    """``n`` instances side by side along y in one grid. ``spawn_xy`` (n, 2), ``start_x`` / ``finish_x`` (n,)
    world m; ``spawn_pose`` (n, 4) as in :class:`TestCourse`; ``footholds_xy`` and ``params`` per instance."""

    __test__ = False

    grid: HeightGrid
    name: str
    spawn_xy: np.ndarray
    start_x: np.ndarray
    finish_x: np.ndarray
    spawn_pose: np.ndarray
    footholds_xy: list[np.ndarray]
    params: list[dict]


def _pentagon(cx: float, cy: float, radius: float, rng: np.random.Generator, irregular: bool) -> np.ndarray:
    """(5, 2) CCW vertices of a pentagon of circumradius ``radius``; irregular: angles and radii jittered."""
    base = rng.uniform(0, 2 * np.pi) + np.arange(5) * 2 * np.pi / 5
    if irregular:  # +-0.15 rad keeps the vertices ordered and every neighbour pair < pi apart: convex, CCW
        base = base + rng.uniform(-0.15, 0.15, 5)
        radius = radius * rng.uniform(0.8, 1.0, 5)
    return np.stack([cx + radius * np.cos(base), cy + radius * np.sin(base)], axis=1)


def _stone(canvas: Canvas, cx: float, cy: float) -> tuple[float, float]:
    """Add a 20 cm stone with grid-aligned edges near ``(cx, cy)``; returns its exact centre."""
    x0, y0 = canvas.snap(cx - STONE_SIDE / 2), canvas.snap(cy - STONE_SIDE / 2, 1)
    canvas.fill_rect(x0, x0 + STONE_SIDE, y0, y0 + STONE_SIDE, 0.0)
    return x0 + STONE_SIDE / 2, y0 + STONE_SIDE / 2


def _course_a(canvas, x0, y_lane, rng):
    """Alternating rows (centres at +-0.15 m, consecutive stones 0.30-0.38 m apart along x) until a
    transition drawn in [4, 6] m, then a single row on the lane axis, 0.30-0.40 m apart (ours)."""
    transition = rng.uniform(4.0, 6.0)
    centres, s, side = [], 0.2, 1.0
    while s < COURSE_LENGTH - _LAST_CLEARANCE:
        alternating = s < transition
        y = y_lane + (0.15 * side if alternating else 0.0)
        centres.append(_stone(canvas, x0 + s, y))
        side = -side
        s += rng.uniform(0.30, 0.38) if alternating else rng.uniform(0.30, 0.40)
    return centres, {"transition": transition}


def _course_b(canvas, x0, y_lane, rng):
    """Single row, stones 0.30-0.40 m apart along x, lateral offsets uniform in +-0.15 m (ours)."""
    centres, s = [], 0.2
    while s < COURSE_LENGTH - _LAST_CLEARANCE:
        centres.append(_stone(canvas, x0 + s, y_lane + rng.uniform(-0.15, 0.15)))
        s += rng.uniform(0.30, 0.40)
    return centres, {}


def _course_c(canvas, x0, y_lane, rng):
    """Irregular pentagonal pillars, circumradius 0.10-0.16 m, tops +-0.03 m, scattered by dart throwing
    over |y| <= 1 m with centres at least 0.36 m apart (ours; paper: "randomly distributed")."""
    candidates = np.stack([x0 + rng.uniform(0.2, COURSE_LENGTH - _LAST_CLEARANCE, 4000),
                           y_lane + rng.uniform(-1.0, 1.0, 4000)], axis=1)
    alive = np.ones(len(candidates), dtype=bool)
    centres = []
    # Sequential dart throwing, vectorised: accept the first live candidate, remove its neighbours.
    while alive.any():
        c = candidates[np.argmax(alive)]
        alive &= np.hypot(*(candidates - c).T) >= 0.36
        centres.append(tuple(c))
        canvas.fill_polygon(_pentagon(*c, rng.uniform(0.10, 0.16), rng, irregular=True),
                            rng.uniform(-0.03, 0.03))
    return centres, {}


def _course_d(canvas, x0, y_lane, rng):
    """Pentagonal pillars (circumradius 0.11-0.13 m) in two staggered rows +-0.12 m either side of the
    path ``y = A sin(2 pi (x - start_x) / wavelength)``, A in [0.5, 0.8] m, wavelength in [4, 6] m,
    0.27-0.33 m apart along the path (ours; paper: "pentagonal pillars along a sinusoidal path")."""
    amplitude, wavelength = rng.uniform(0.5, 0.8), rng.uniform(4.0, 6.0)
    k = 2 * np.pi / wavelength
    centres, s, side = [], 0.2, 1.0
    while s < COURSE_LENGTH - _LAST_CLEARANCE:
        slope = amplitude * k * np.cos(k * s)
        normal = np.array([-slope, 1.0]) / np.hypot(slope, 1.0)
        c = np.array([x0 + s, y_lane + amplitude * np.sin(k * s)]) + 0.12 * side * normal
        centres.append(tuple(c))
        canvas.fill_polygon(_pentagon(*c, rng.uniform(0.11, 0.13), rng, irregular=False), 0.0)
        side = -side
        s += rng.uniform(0.27, 0.33) / np.hypot(slope, 1.0)  # step along x for a given arc length
    return centres, {"amplitude": amplitude, "wavelength": wavelength}


_BUILDERS = {"a": _course_a, "b": _course_b, "c": _course_c, "d": _course_d}


def course_grid_shape(n_instances: int, resolution: float = 0.025) -> tuple[int, int]:
    """(nx, ny) cells of the grid of ``n_instances`` course instances side by side."""
    length = _MARGIN + START_PLATFORM + COURSE_LENGTH + FINISH_PLATFORM + _MARGIN
    return int(round(length / resolution)) + 1, int(round(n_instances * LANE_WIDTH / resolution)) + 1


def make_test_courses(name: str, seed: int, n_instances: int = 64,
                      resolution: float = 0.025) -> TestCourseSet:
    """``n_instances`` distinct instances of course ``name`` side by side along y (paper: 64 per seed)."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown test course {name!r}; choose one of {list(COURSE_NAMES)}")
    if n_instances < 1:
        raise ValueError(f"n_instances must be >= 1, got {n_instances!r}")
    if not 0 < resolution <= MAX_RESOLUTION_STONES + 1e-12:
        raise ValueError(f"resolution {resolution!r} m is too coarse for 20 cm stones; "
                         f"use at most {MAX_RESOLUTION_STONES} m")
    start_x = START_PLATFORM
    finish_x = start_x + COURSE_LENGTH
    nx, ny = course_grid_shape(n_instances, resolution)
    canvas = Canvas(nx, ny, resolution, (-_MARGIN, -LANE_WIDTH / 2), fill=-PIT_DEPTH)
    footholds, params = [], []
    for k in range(n_instances):
        y_lane = k * LANE_WIDTH
        rng = np.random.default_rng([seed, k, ord(name)])
        half = PLATFORM_WIDTH / 2
        canvas.fill_rect(0.0, start_x, y_lane - half, y_lane + half, 0.0)
        canvas.fill_rect(finish_x, finish_x + FINISH_PLATFORM, y_lane - half, y_lane + half, 0.0)
        centres, extra = _BUILDERS[name](canvas, start_x, y_lane, rng)
        footholds.append(np.asarray(centres, dtype=np.float64).reshape(-1, 2))
        params.append(extra)
    grid = HeightGrid(canvas.heights, resolution, canvas.origin)
    spawn_xy = np.stack([np.full(n_instances, start_x / 2), np.arange(n_instances) * LANE_WIDTH], axis=1)
    spawn_pose = np.concatenate([spawn_xy, np.zeros((n_instances, 2))], axis=1)  # platforms at z = 0 m
    return TestCourseSet(grid=grid, name=name, spawn_xy=spawn_xy, start_x=np.full(n_instances, start_x),
                         finish_x=np.full(n_instances, finish_x), spawn_pose=spawn_pose,
                         footholds_xy=footholds, params=params)


def make_test_course(name: str, seed: int, resolution: float = 0.025) -> TestCourse:
    """One instance of course ``name`` (instance 0 of :func:`make_test_courses` with the same seed)."""
    courses = make_test_courses(name, seed, n_instances=1, resolution=resolution)
    return TestCourse(grid=courses.grid, name=name, start_x=float(courses.start_x[0]),
                      finish_x=float(courses.finish_x[0]),
                      spawn_pose=tuple(float(v) for v in courses.spawn_pose[0]),
                      footholds_xy=courses.footholds_xy[0], params=courses.params[0])
