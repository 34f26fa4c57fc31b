"""Sub-terrain generators: mj_ray parity, monotonic difficulty, flat platforms, bad input."""

import numpy as np
import pytest
import torch
from test_terrain_grid import random_points, ray_heights

from glad_rl.envs.terrain import PIT_DEPTH, STAGE_TYPES, TERRAIN_TYPES, HeightGrid, terrain_type

RES, SIZE, PLATFORM = 0.025, 8.0, 2.0
LEVELS = (0.0, 0.5, 1.0)


def tile(name: str, difficulty: float, seed: int = 0) -> np.ndarray:
    return TERRAIN_TYPES[name].fn(difficulty, np.random.default_rng(seed), size=SIZE, resolution=RES,
                                  platform=PLATFORM)


def coords(n: int) -> np.ndarray:
    return (np.arange(n) - (n - 1) / 2) * RES


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of the True runs of a 1-D mask that do not touch its ends."""
    padded = np.concatenate([[False], mask, [False]]).astype(np.int8)
    starts = np.flatnonzero(np.diff(padded) == 1)
    ends = np.flatnonzero(np.diff(padded) == -1)
    return [(s, e - s) for s, e in zip(starts, ends, strict=True) if s > 0 and e < len(mask)]


def lane_runs(h: np.ndarray, top: bool) -> np.ndarray:
    """Lengths (m, flat extent = points - 1 cells) of top / pit runs along +x rows of the +x lane."""
    x, y = coords(h.shape[0]), coords(h.shape[1])
    out = []
    for j in np.flatnonzero(np.abs(y) < 0.5):
        row = h[x > PLATFORM / 2, j] > -PIT_DEPTH / 2
        out += [(n - 1 if top else n + 1) * RES for _, n in runs(row if top else ~row)]
    return np.asarray(out)


@pytest.mark.parametrize("name", sorted(TERRAIN_TYPES))
def test_sample_matches_mj_ray(name):
    rng = np.random.default_rng(3)
    grid = HeightGrid(tile(name, 1.0), RES, origin=(10.0, -5.0))
    xy = random_points(grid, 2000, rng)
    ref = ray_heights(grid, xy)
    out = grid.sample(torch.tensor(xy, dtype=torch.float32)).double().numpy()
    assert np.abs(out - ref).max() < 1e-3


@pytest.mark.parametrize("name", sorted(TERRAIN_TYPES))
def test_platform_flat_and_reproducible(name):
    x = coords(int(round(SIZE / RES)))
    on = np.abs(x) <= PLATFORM / 2
    for d in LEVELS:
        h = tile(name, d)
        assert h.shape == (len(x), len(x))
        assert np.ptp(h[np.ix_(on, on)]) == 0.0, f"{name} platform not flat at difficulty {d}"
        np.testing.assert_array_equal(h, tile(name, d))
    assert not np.array_equal(tile(name, 1.0, seed=0), tile(name, 1.0, seed=1)) or name.startswith(
        ("stairs", "gaps", "flat")), f"{name} ignores its rng"


def is_increasing(values) -> bool:
    return bool(np.all(np.diff(values) > 0))


def test_stairs_step_height_grows():
    for name in ("stairs_up", "stairs_down"):
        steps = []
        for d in LEVELS:
            h = tile(name, d)
            steps.append(np.abs(np.diff(h[:, h.shape[1] // 2])).max())
        assert is_increasing(steps)
        np.testing.assert_allclose(steps, [0.05, 0.125, 0.20], atol=1e-9)
    # Climbing outward on stairs_up, descending on stairs_down; tile edges at 0 m.
    assert tile("stairs_up", 1.0)[160, 160] < 0 < tile("stairs_down", 1.0)[160, 160]
    assert tile("stairs_up", 1.0)[0, 160] == 0.0 == tile("stairs_down", 1.0)[0, 160]


def test_gap_width_grows_to_paper_max():
    widths = []
    for d in LEVELS:
        h = tile("gaps", d)
        row = h[coords(h.shape[0]) > PLATFORM / 2, h.shape[1] // 2] < -PIT_DEPTH / 2
        # A pit of n points spans n + 1 cells between the surrounding ground points.
        widths.append(np.median([(n + 1) * RES for _, n in runs(row)]))
        assert h.min() == -PIT_DEPTH
    assert is_increasing(widths)
    assert abs(widths[-1] - 0.5) <= RES + 1e-9  # paper: maximum training gap 50 cm


def test_dense_stones_shrink_and_spread():
    sides, gaps = [], []
    for d in LEVELS:
        h = tile("stepping_stones", d)
        top = h > -PIT_DEPTH / 2
        rows = [r for j in range(0, h.shape[1], 7) for r in runs(top[:, j])]
        pits = [r for j in range(0, h.shape[1], 7) for r in runs(~top[:, j])]
        sides.append(np.median([(n - 1) * RES for _, n in rows]))
        gaps.append(np.median([(n + 1) * RES for _, n in pits]))
    assert np.all(np.diff(sides) < 0) and is_increasing(gaps)


@pytest.mark.parametrize("name", ["stones_single", "stones_parallel", "stones_alternating"])
def test_lane_stones_shrink_and_spread(name):
    sides = [lane_runs(tile(name, d), top=True).max() for d in LEVELS]
    gaps = [np.median(lane_runs(tile(name, d), top=False)) for d in LEVELS]
    assert np.all(np.diff(sides) < 0) and is_increasing(gaps)
    assert abs(sides[-1] - 0.2) <= RES  # hardest level: 20 cm stones like the test courses


def test_rails_narrow():
    widths = []
    for d in LEVELS:
        h = tile("rails", d)
        column = h[np.argmin(np.abs(coords(h.shape[0]) - 3.0))] > -PIT_DEPTH / 2
        (_, n), = runs(column)
        widths.append((n - 1) * RES)
    assert np.all(np.diff(widths) < 0)
    np.testing.assert_allclose(widths, [0.6, 0.4, 0.2], atol=RES)


def test_obstacle_density_grows_and_tall():
    tall = [(tile("obstacles", d) > 1.0).sum() for d in LEVELS]
    assert is_increasing(tall)
    assert tile("obstacles", 1.0).max() >= 1.0  # tall enough to walk around, not over


def test_slope_and_roughness_grow():
    grads = [np.abs(np.diff(tile("slopes", d)[:, 160])).max() / RES for d in LEVELS]
    assert is_increasing(grads) and abs(grads[-1] - 0.4) < 1e-6
    for name in ("random_grid", "random_rough"):
        spread = [np.abs(tile(name, d)).max() for d in LEVELS]
        assert is_increasing(spread)


def test_stage_type_sets():
    assert set(STAGE_TYPES[1]) == {"stairs_up", "stairs_down", "random_grid", "random_rough", "slopes",
                                   "stepping_stones", "gaps"}
    assert {"gaps", "stones_single", "stones_parallel", "stones_alternating", "rails", "obstacles"} <= set(
        STAGE_TYPES[2])


@pytest.mark.parametrize("kwargs, match", [
    (dict(difficulty=1.5), "difficulty"), (dict(difficulty=-0.1), "difficulty"),
    (dict(resolution=0.05), "resolution"), (dict(platform=7.5), "platform")])
def test_bad_input_raises(kwargs, match):
    args = dict(difficulty=0.5, rng=np.random.default_rng(0), size=SIZE, resolution=RES, platform=PLATFORM)
    with pytest.raises(ValueError, match=match):
        TERRAIN_TYPES["stones_single"].fn(**(args | kwargs))


def test_unknown_type_raises():
    with pytest.raises(ValueError, match="'lava'"):
        terrain_type("lava")
