"""The paper's four real-world deployment courses as scenes ("Real-world Deployment", Fig. 1).

The paper gives: alternating stepping stones with 20 cm x 25 cm tops and 70 cm between same-side stones;
a composite staircase with 30 cm treads, 12 cm risers and a 30 cm gap between its ascending and
descending flights; a 70 cm wide gap; an obstacle route of wooden blocks and suitcases. Everything else
is ours and named per course: the counts, lateral offsets, obstacle sizes and places, (as for the
simulation courses) pits ``PIT_DEPTH`` deep wherever there is no support, except on the obstacle route,
whose floor is flat, and the walls of a room round each scene (``WALL_HEIGHT``): a LiDAR odometry
registers scans against structure, and platforms in an endless pit have almost none (two horizontal
planes leave the horizontal motion unobserved).

Every course runs along +x: a flat start platform of ``START_PLATFORM`` m at z = 0, the course from
``start_x`` to ``finish_x``, a flat finish platform. The robot spawns facing +x, ``SPAWN_BEFORE`` m before
``start_x``: its 33 x 21 map, which reaches 1.0 m ahead of the base, sees the start platform only (the
LiDAR sees further). A policy trained on flat ground only, as the shipped stand policy is, falls with a
pit in its map even when the map is true (measured: 0.6 m before the stones, it falls within 1 s).
"""

from __future__ import annotations

import numpy as np

from glad_rl.envs.terrain.canvas import Canvas
from glad_rl.envs.terrain.courses import TestCourse
from glad_rl.envs.terrain.generators import PIT_DEPTH
from glad_rl.envs.terrain.grid import HeightGrid

__all__ = ["REAL_COURSE_NAMES", "SPAWN_BEFORE", "START_PLATFORM", "make_real_course"]

START_PLATFORM = 2.0  # m of flat ground before start_x (ours)
FINISH_PLATFORM = 1.5  # m of flat ground after finish_x (ours)
SPAWN_BEFORE = 1.1  # m between the spawn point and start_x (ours)
LANE_HALF_WIDTH = 0.75  # m, half the width of platforms, treads and landings (ours)
SCENE_HALF_WIDTH = 2.5  # m of scene either side of the lane axis, so a LiDAR sees ground all round
_MARGIN = 1.0  # m of scene before the start platform and after the finish platform
WALL_HEIGHT, WALL_THICKNESS = 2.0, 0.1  # m: the walls of the room round the scene (ours)

STONE_LENGTH, STONE_WIDTH = 0.25, 0.20  # m along x and y (paper: 20 cm x 25 cm tops; orientation ours)
SAME_SIDE_PITCH = 0.70  # m between same-side stones (paper); left and right alternate every 0.35 m
STONE_OFFSET_Y = 0.15  # m, stone centres either side of the lane axis (ours)
STONES_PER_SIDE = 5  # (ours)

TREAD, RISER, STAIR_GAP = 0.30, 0.12, 0.30  # m (paper)
STEPS_PER_FLIGHT = 4  # (ours)

GAP_WIDTH = 0.70  # m (paper)
GAP_LANDING = 1.0  # m of flat ground after the gap before the finish platform (ours)

#: Obstacle route (ours): (kind, centre x from start_x, centre y, length x, width y, height), metres.
#: Wooden blocks are low beams; suitcases stand upright (a cabin case is about 0.40 x 0.25 x 0.60 m).
OBSTACLES = (
    ("block", 0.20, 0.25, 0.20, 0.40, 0.10),
    ("suitcase", 0.80, -0.35, 0.25, 0.40, 0.60),
    ("block", 1.40, -0.05, 0.30, 0.30, 0.15),
    ("suitcase", 2.00, 0.35, 0.25, 0.40, 0.60),
    ("block", 2.60, 0.00, 0.20, 0.60, 0.10),
    ("suitcase", 3.20, -0.30, 0.25, 0.40, 0.60),
)
_ROUTE_LENGTH = 3.6  # m

REAL_COURSE_NAMES = ("stones", "stairs", "gap", "obstacles")


def _stones(canvas: Canvas, x0: float) -> tuple[float, list, dict]:
    """Alternating stones, left first, 0.35 m apart along x (same-side pitch 0.70 m)."""
    centres = []
    for k in range(2 * STONES_PER_SIDE):
        cx = x0 + 0.1 + STONE_LENGTH / 2 + k * SAME_SIDE_PITCH / 2
        cy = STONE_OFFSET_Y if k % 2 == 0 else -STONE_OFFSET_Y
        sx, sy = canvas.snap(cx - STONE_LENGTH / 2), canvas.snap(cy - STONE_WIDTH / 2, 1)
        canvas.fill_rect(sx, sx + STONE_LENGTH, sy, sy + STONE_WIDTH, 0.0)
        centres.append((sx + STONE_LENGTH / 2, sy + STONE_WIDTH / 2))
    return centres[-1][0] + STONE_LENGTH / 2 + 0.1 - x0, centres, {}


def _stairs(canvas: Canvas, x0: float) -> tuple[float, list, dict]:
    """Up ``STEPS_PER_FLIGHT`` steps, the gap, down as many: the top tread of each flight at the top
    height, the gap between them."""
    n = STEPS_PER_FLIGHT
    for k in range(n):  # tread k at height (k + 1) * riser
        canvas.fill_rect(x0 + k * TREAD, x0 + (k + 1) * TREAD, -LANE_HALF_WIDTH, LANE_HALF_WIDTH,
                         (k + 1) * RISER)
    down = x0 + n * TREAD + STAIR_GAP  # the gap stays pit
    for k in range(n):
        canvas.fill_rect(down + k * TREAD, down + (k + 1) * TREAD, -LANE_HALF_WIDTH, LANE_HALF_WIDTH,
                         (n - k) * RISER)
    return 2 * n * TREAD + STAIR_GAP, [], {"top_height": n * RISER}


def _gap(canvas: Canvas, x0: float) -> tuple[float, list, dict]:
    """A ``GAP_WIDTH`` pit right at ``start_x``, then a landing."""
    canvas.fill_rect(x0 + GAP_WIDTH, x0 + GAP_WIDTH + GAP_LANDING, -LANE_HALF_WIDTH, LANE_HALF_WIDTH, 0.0)
    return GAP_WIDTH + GAP_LANDING, [], {}


def _obstacles(canvas: Canvas, x0: float) -> tuple[float, list, dict]:
    """Boxes on a flat floor (:data:`OBSTACLES`)."""
    for _, cx, cy, lx, ly, h in OBSTACLES:
        canvas.fill_rect(x0 + cx - lx / 2, x0 + cx + lx / 2, cy - ly / 2, cy + ly / 2, h)
    return _ROUTE_LENGTH, [], {"obstacles": OBSTACLES}


_BUILDERS = {"stones": _stones, "stairs": _stairs, "gap": _gap, "obstacles": _obstacles}


def make_real_course(name: str, resolution: float = 0.025) -> TestCourse:
    """The real-world course ``name`` (one of :data:`REAL_COURSE_NAMES`) as a :class:`TestCourse`:
    its grid, ``start_x`` / ``finish_x`` (m), spawn pose (x, y, z, yaw) on the start platform and, for
    the stones, their centres (``footholds_xy``). Deterministic (no random draw)."""
    if name not in _BUILDERS:
        raise ValueError(f"unknown real-world course {name!r}; choose one of {list(REAL_COURSE_NAMES)}")
    if not 0 < resolution <= 0.025 + 1e-12:
        raise ValueError(f"resolution {resolution!r} m is too coarse for 20 cm stones; use at most 0.025 m")
    start_x = START_PLATFORM
    flat_floor = name == "obstacles"
    # Build on a canvas long enough for any course, then crop after the finish platform.
    nx = int(round((2 * _MARGIN + START_PLATFORM + 6.0 + FINISH_PLATFORM) / resolution)) + 1
    ny = int(round(2 * SCENE_HALF_WIDTH / resolution)) + 1
    canvas = Canvas(nx, ny, resolution, (-_MARGIN, -SCENE_HALF_WIDTH), fill=0.0 if flat_floor else -PIT_DEPTH)
    canvas.fill_rect(0.0, start_x, -LANE_HALF_WIDTH, LANE_HALF_WIDTH, 0.0)
    length, footholds, params = _BUILDERS[name](canvas, start_x)
    finish_x = round(canvas.snap(start_x + length), 9)
    canvas.fill_rect(finish_x, finish_x + FINISH_PLATFORM, -LANE_HALF_WIDTH, LANE_HALF_WIDTH, 0.0)
    keep = int(round((finish_x + FINISH_PLATFORM + _MARGIN - canvas.origin[0]) / resolution)) + 1
    heights = canvas.heights[:keep]
    wall = int(round(WALL_THICKNESS / resolution))
    heights[:wall], heights[-wall:], heights[:, :wall], heights[:, -wall:] = (WALL_HEIGHT,) * 4
    grid = HeightGrid(heights, resolution, canvas.origin)
    return TestCourse(grid=grid, name=name, start_x=start_x, finish_x=float(finish_x),
                      spawn_pose=(start_x - SPAWN_BEFORE, 0.0, 0.0, 0.0),
                      footholds_xy=np.asarray(footholds, dtype=np.float64).reshape(-1, 2), params=params)
