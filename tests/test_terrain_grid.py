"""HeightGrid: MuJoCo hfield round trip and the torch sampler's parity with mj_ray."""

import mujoco
import numpy as np
import pytest
import torch

from glad_rl.envs.terrain import HeightGrid


def ray_heights(grid: HeightGrid | list[HeightGrid], xy: np.ndarray) -> np.ndarray:
    """Heights where rays cast straight down hit the compiled hfield, or the hfields of a list of grids
    (MuJoCo C ``mj_ray``)."""
    grids = grid if isinstance(grid, list) else [grid]
    spec = mujoco.MjSpec()
    for k, g in enumerate(grids):
        g.to_mujoco(spec, name=f"terrain_{k}")
    model = spec.compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    top = max(float(g.heights.max()) for g in grids) + 1.0
    geomid = np.zeros(1, np.int32)
    down = np.array([0.0, 0.0, -1.0])
    out = np.empty(len(xy))
    for k, (x, y) in enumerate(xy):
        dist = mujoco.mj_ray(model, data, np.array([x, y, top]), down, None, 1, -1, geomid)
        assert dist >= 0, f"ray at {(x, y)} missed the hfield"
        out[k] = top - dist
    return out


def random_points(grid: HeightGrid, n: int, rng: np.random.Generator) -> np.ndarray:
    x0, x1, y0, y1 = grid.extent
    return np.stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)], axis=1)


def test_sample_matches_mj_ray_on_random_heights():
    rng = np.random.default_rng(0)
    grid = HeightGrid(rng.uniform(-1.0, 0.5, (41, 27)), 0.025, origin=(3.0, -2.0))
    xy = random_points(grid, 3000, rng)
    # Include grid vertices and points 0.1 mm either side of the cells' diagonals, where the triangle
    # choice matters most (exactly on an edge, mj_ray can slip between the two triangles).
    ii, jj = rng.integers(0, 40, 200), rng.integers(0, 26, 200)
    t, side = rng.uniform(0, 1, 200), rng.choice([-1.0, 1.0], 200) * 0.004
    diag = np.stack(grid.world_xy(ii + t + side, jj + t - side), axis=1)
    verts = np.stack(grid.world_xy(ii, jj), axis=1)
    xy = np.concatenate([xy, diag, verts])
    ref = ray_heights(grid, xy)
    for dtype in (torch.float64, torch.float32):
        out = grid.sample(torch.tensor(xy, dtype=dtype))
        assert out.dtype == dtype and out.shape == (len(xy),)
        assert np.abs(out.double().numpy() - ref).max() < 1e-3


def test_sample_batched_shape_and_vertices():
    rng = np.random.default_rng(1)
    heights = rng.normal(size=(10, 7))
    grid = HeightGrid(heights, 0.1, origin=(-1.0, 2.0))
    i, j = np.meshgrid(np.arange(10), np.arange(7), indexing="ij")
    xy = torch.tensor(np.stack(grid.world_xy(i, j), axis=-1))
    out = grid.sample(xy.reshape(5, 14, 2))
    assert out.shape == (5, 14)
    np.testing.assert_allclose(out.reshape(10, 7).numpy(), heights, atol=1e-12)
    # Outside the grid: clamped to the nearest edge.
    far = grid.sample(torch.tensor([[-100.0, 2.0], [100.0, 100.0]], dtype=torch.float64))
    np.testing.assert_allclose(far.numpy(), [heights[0, 0], heights[-1, -1]])


def test_to_mujoco_layout():
    heights = np.arange(12.0).reshape(4, 3) * 0.1  # nx=4, ny=3
    grid = HeightGrid(heights, 0.5, origin=(1.0, 2.0))
    spec = mujoco.MjSpec()
    grid.to_mujoco(spec, name="ground")
    model = spec.compile()
    assert (model.hfield_nrow[0], model.hfield_ncol[0]) == (3, 4)
    np.testing.assert_allclose(model.hfield_size[0], [0.75, 0.5, 1.1, 1.0])
    geom = model.geom("ground")
    np.testing.assert_allclose(geom.pos, [1.75, 2.5, 0.0])
    data = model.hfield_data.reshape(3, 4).T * model.hfield_size[0, 2] + geom.pos[2]
    np.testing.assert_allclose(data, heights, atol=1e-6)


@pytest.mark.parametrize("bad", [dict(heights=np.zeros(5)), dict(heights=np.zeros((1, 4))),
                                 dict(resolution=0.0), dict(resolution=-0.1), dict(origin=(0.0,)),
                                 dict(heights=np.full((3, 3), np.nan))])
def test_bad_input_raises(bad):
    kwargs = dict(heights=np.zeros((3, 3)), resolution=0.1, origin=(0.0, 0.0)) | bad
    with pytest.raises(ValueError):
        HeightGrid(**kwargs)


def test_sample_bad_xy_raises():
    grid = HeightGrid(np.zeros((3, 3)), 0.1)
    with pytest.raises(ValueError, match="last dimension"):
        grid.sample(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="floating"):
        grid.sample(torch.zeros(4, 2, dtype=torch.long))


def test_preview_writes_pngs(tmp_path):
    from glad_rl.envs.terrain import TerrainLayout
    from glad_rl.envs.terrain.preview import plot_course, plot_layout

    layout = TerrainLayout(1, 0, num_levels=2, types=["stairs_up", "gaps"], tile_size=4.0, resolution=0.1,
                           platform=1.5, border=0.0)
    plot_layout(layout, tmp_path / "layout.png")
    plot_course("d", 0, tmp_path / "course.png")
    assert (tmp_path / "layout.png").stat().st_size > 1000 and (tmp_path / "course.png").stat().st_size > 1000
