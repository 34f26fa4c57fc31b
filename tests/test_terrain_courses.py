"""The four test courses: stone tops, 10 m span, the sinusoid of (d), seeding, mj_ray parity."""

import numpy as np
import pytest
import torch
from test_terrain_grid import random_points, ray_heights

from glad_rl.envs.terrain import PIT_DEPTH, HeightGrid, make_test_course, make_test_courses


def top_mask(grid: HeightGrid) -> np.ndarray:
    return grid.heights > -PIT_DEPTH / 2


def window(grid: HeightGrid, cx: float, cy: float, half: float):
    """Index slices of grid points within ``half`` (m) of (cx, cy) in x and y."""
    i = ((np.array([cx - half, cx + half]) - grid.origin[0]) / grid.resolution).round().astype(int)
    j = ((np.array([cy - half, cy + half]) - grid.origin[1]) / grid.resolution).round().astype(int)
    return slice(i[0], i[1] + 1), slice(j[0], j[1] + 1)


@pytest.mark.parametrize("name", ["a", "b"])
def test_stone_tops_are_20cm(name):
    courses = make_test_courses(name, seed=0, n_instances=4)
    grid, res = courses.grid, courses.grid.resolution
    top = top_mask(grid)
    count = 0
    for centres in courses.footholds_xy:
        for cx, cy in centres:
            sx, sy = window(grid, cx, cy, 0.15)  # neighbouring stones are >= 0.2 m away from this window
            ii, jj = np.nonzero(top[sx, sy])
            assert abs(np.ptp(ii) * res - 0.2) <= res and abs(np.ptp(jj) * res - 0.2) <= res
            assert np.ptp(grid.heights[sx, sy][top[sx, sy]]) == 0.0  # flat top
            count += 1
    assert count > 4 * 20


@pytest.mark.parametrize("name", ["a", "b", "c", "d"])
def test_course_spans_10m_and_reproduces(name):
    courses = make_test_courses(name, seed=1, n_instances=3)
    np.testing.assert_allclose(courses.finish_x - courses.start_x, 10.0)
    assert courses.spawn_xy.shape == (3, 2) and courses.spawn_pose.shape == (3, 4)
    h = courses.grid.sample(torch.as_tensor(courses.spawn_xy))
    np.testing.assert_allclose(h.numpy(), courses.spawn_pose[:, 2])
    for k, centres in enumerate(courses.footholds_xy):
        assert np.all(courses.spawn_xy[k, 0] < courses.start_x[k])
        # Footholds fill the course from its start line to its finish line.
        assert centres[:, 0].min() - courses.start_x[k] < 0.6
        assert 0.3 < courses.finish_x[k] - centres[:, 0].max() < 0.7
        assert np.all(np.abs(centres[:, 1] - courses.spawn_xy[k, 1]) < 1.25)
    # Finish platform is flat ground beyond the finish line.
    beyond = torch.tensor([[courses.finish_x[0] + 0.5, courses.spawn_xy[0, 1]]], dtype=torch.float64)
    assert courses.grid.sample(beyond).item() == 0.0
    again = make_test_courses(name, seed=1, n_instances=3)
    np.testing.assert_array_equal(courses.grid.heights, again.grid.heights)
    other = make_test_courses(name, seed=2, n_instances=3)
    assert not np.array_equal(courses.grid.heights, other.grid.heights)
    # Instances within one set differ from each other.
    lane = courses.grid.heights.shape[1] // 3
    assert not np.array_equal(courses.grid.heights[:, :lane], courses.grid.heights[:, lane:2 * lane])


def test_single_course_is_instance_zero():
    single = make_test_course("c", seed=3)
    many = make_test_courses("c", seed=3, n_instances=2)
    ny = single.grid.shape[1]
    np.testing.assert_array_equal(single.grid.heights, many.grid.heights[:, :ny])
    assert single.finish_x - single.start_x == 10.0 and single.spawn_pose[3] == 0.0


def test_course_d_follows_sinusoid():
    course = make_test_course("d", seed=4)
    grid, amp, wavelength = course.grid, course.params["amplitude"], course.params["wavelength"]
    assert amp >= 0.5
    ii, jj = np.nonzero(top_mask(grid))
    x, y = grid.world_xy(ii, jj)
    on_course = (x > course.start_x + 0.2) & (x < course.finish_x - 0.2)
    x, y = x[on_course], y[on_course]
    expected = amp * np.sin(2 * np.pi * (x - course.start_x) / wavelength)
    bins = np.floor(x - course.start_x).astype(int)  # 1 m bins: >= 3 pillars, alternating sides
    got = np.array([y[bins == b].mean() for b in np.unique(bins)])
    want = np.array([expected[bins == b].mean() for b in np.unique(bins)])
    assert np.abs(got - want).max() < 0.1
    assert np.corrcoef(got, want)[0, 1] > 0.97
    # A straight row would not pass: the path really swings by the amplitude.
    assert np.ptp(got) > amp


def test_course_c_pillars_are_pentagons_scattered():
    course = make_test_course("c", seed=5)
    centres = course.footholds_xy
    assert len(centres) > 50
    d = np.hypot(*(centres[:, None] - centres[None]).transpose(2, 0, 1))
    assert d[~np.eye(len(centres), dtype=bool)].min() >= 0.36
    assert np.ptp(centres[:, 1]) > 1.5  # spread across the lane, not a row


@pytest.mark.parametrize("name", ["a", "c", "d"])
def test_sample_matches_mj_ray(name):
    course = make_test_course(name, seed=0)
    rng = np.random.default_rng(7)
    xy = random_points(course.grid, 2000, rng)
    # Half the points on the footholds, where the edges are.
    picks = rng.integers(0, len(course.footholds_xy), 1000)
    near = course.footholds_xy[picks] + rng.uniform(-0.15, 0.15, (1000, 2))
    xy = np.concatenate([xy, near])
    ref = ray_heights(course.grid, xy)
    out = course.grid.sample(torch.tensor(xy, dtype=torch.float32)).double().numpy()
    assert np.abs(out - ref).max() < 1e-3


@pytest.mark.parametrize("call, match", [
    (lambda: make_test_course("e", 0), "'e'"),
    (lambda: make_test_courses("a", 0, n_instances=0), "n_instances"),
    (lambda: make_test_course("a", 0, resolution=0.04), "0.04")])
def test_bad_input_raises(call, match):
    with pytest.raises(ValueError, match=match):
        call()
