"""The paper's four real-world courses carry the paper's numbers ("Real-world Deployment")."""

import numpy as np
import pytest
import torch

from glad_rl.envs.terrain.generators import PIT_DEPTH
from glad_rl.envs.terrain.real_courses import REAL_COURSE_NAMES, make_real_course


def _along_x(course, x, y=0.0):
    """Ground height at points ``x`` (m) on the line ``y``."""
    xy = torch.tensor(np.stack([x, np.full_like(x, y)], 1))
    return course.grid.sample(xy).numpy()


def test_stepping_stones_alternate_with_20_by_25_cm_tops_70_cm_apart_per_side():
    c = make_real_course("stones")
    centres = c.footholds_xy
    assert len(centres) == 10
    left, right = centres[centres[:, 1] > 0], centres[centres[:, 1] < 0]
    np.testing.assert_allclose(np.diff(left[:, 0]), 0.70, atol=1e-9)
    np.testing.assert_allclose(np.diff(right[:, 0]), 0.70, atol=1e-9)
    assert np.all(np.sign(centres[:, 1]) == np.tile([1, -1], 5))  # left, right, left, ...
    g, res = c.grid, c.grid.resolution
    for cx, cy in centres:  # the flat top: 0.25 m along x, 0.20 m along y, pit around
        i, j = round((cx - g.origin[0]) / res), round((cy - g.origin[1]) / res)
        top = g.heights[i - 5:i + 6, j - 4:j + 5]
        assert top.shape == (11, 9) and (top == 0.0).all()
        assert (g.heights[[i - 6, i + 6], j] == -PIT_DEPTH).all()
        assert (g.heights[i, [j - 5, j + 5]] == -PIT_DEPTH).all()


def test_staircase_has_12_cm_risers_30_cm_treads_and_a_30_cm_gap():
    c = make_real_course("stairs")
    mid = c.start_x + 0.15 + 0.30 * np.arange(4)  # tread middles of the ascending flight
    np.testing.assert_allclose(_along_x(c, mid), [0.12, 0.24, 0.36, 0.48])
    gap = _along_x(c, c.start_x + 1.2 + np.array([0.05, 0.15, 0.25]))
    np.testing.assert_allclose(gap, -PIT_DEPTH)
    down = c.start_x + 1.5 + 0.15 + 0.30 * np.arange(4)
    np.testing.assert_allclose(_along_x(c, down), [0.48, 0.36, 0.24, 0.12])
    assert _along_x(c, np.array([c.finish_x + 0.1]))[0] == 0.0


def test_gap_is_70_cm_wide():
    c = make_real_course("gap")
    g = c.grid
    row = g.heights[:, round(-g.origin[1] / g.resolution)]  # along y = 0
    x = g.origin[0] + g.resolution * np.arange(len(row))
    pit = np.flatnonzero((row == -PIT_DEPTH) & (x > 0.0) & (x < c.finish_x))
    # platform edge to landing edge: the last support point before the pit to the first after it
    assert x[pit[0] - 1] == pytest.approx(c.start_x) and x[pit[-1] + 1] - x[pit[0] - 1] == pytest.approx(0.70)


@pytest.mark.parametrize("name", REAL_COURSE_NAMES)
def test_every_course_starts_on_a_platform_its_map_sees_alone_and_sits_in_a_room(name):
    c = make_real_course(name)
    x, y = c.spawn_pose[:2]
    ahead = _along_x(c, x + np.linspace(-0.6, 1.0, 33))  # the policy map's reach along the lane axis
    assert (ahead == 0.0).all() and c.start_x - x == pytest.approx(1.1)
    h = c.grid.heights
    assert (h[0] == 2.0).all() and (h[-1] == 2.0).all() and (h[:, 0] == 2.0).all() and (h[:, -1] == 2.0).all()
    with pytest.raises(ValueError, match="unknown real-world course"):
        make_real_course("ladder")
