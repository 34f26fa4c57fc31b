"""TerrainLayout: tiles, spawn origins, limits, split and coarse hfields (exact against mj_ray), and
compiling the full stage-2 layout in MuJoCo(-Warp)."""

import mujoco
import numpy as np
import pytest
import torch
from test_terrain_grid import random_points, ray_heights

from glad_rl.envs.terrain import STAGE_TYPES, TERRAIN_TYPES, TerrainLayout

#: Coarse (stairs, grid, gaps) and fine (stones) columns, in an order with coarse -> fine and fine -> coarse
#: neighbours and a fine column at the layout's edge.
MIXED = ["stepping_stones", "stairs_up", "random_grid", "stepping_stones", "gaps"]


def small(stage=2, seed=0, **kw):
    defaults = {"num_levels": 3, "tile_size": 4.0, "platform": 1.5, "border": 1.0}
    return TerrainLayout(stage, seed, **(defaults | kw))


def test_small_layout_tiles_and_origins():
    layout = small()
    n = 160  # 4 m / 0.025 m
    assert layout.num_levels == 3 and layout.num_types == len(STAGE_TYPES[2]) == len(layout.type_names)
    assert layout.tile_origins.shape == (3, layout.num_types, 2)
    assert layout.grid.shape == (2 * 40 + 3 * n, 2 * 40 + layout.num_types * n)
    level, kind = layout.tile_index(layout.tile_origins)
    np.testing.assert_array_equal(level, np.arange(3)[:, None].repeat(layout.num_types, 1))
    np.testing.assert_array_equal(kind, np.arange(layout.num_types)[None].repeat(3, 0))
    # Each tile holds its generator's output at difficulty level / (levels - 1), seeded per tile.
    for lv in range(3):
        for t, name in enumerate(layout.type_names):
            expect = TERRAIN_TYPES[name].fn(lv / 2, np.random.default_rng([0, 2, lv, t]), size=4.0,
                                            resolution=0.025, platform=1.5)
            i0, j0 = 40 + lv * n, 40 + t * n
            np.testing.assert_array_equal(layout.grid.heights[i0:i0 + n, j0:j0 + n], expect)
    assert layout.directional.tolist() == [TERRAIN_TYPES[t].directional for t in layout.type_names]


@pytest.mark.parametrize("stage,coarse", [(1, None), (2, None), (1, 0.1)])
def test_spawn_platforms_flat_under_sampler(stage, coarse):
    layout = small(stage, coarse_resolution=coarse)
    offsets = torch.stack(torch.meshgrid(torch.linspace(-0.7, 0.7, 15), torch.linspace(-0.7, 0.7, 15),
                                         indexing="ij"), -1).reshape(-1, 2).double()
    xy = torch.as_tensor(layout.tile_origins).reshape(-1, 1, 2) + offsets
    h = layout.grid.sample(xy)
    assert torch.all(h.amax(1) - h.amin(1) == 0)


def test_seed_determinism():
    np.testing.assert_array_equal(small(seed=5).grid.heights, small(seed=5).grid.heights)
    assert not np.array_equal(small(seed=5).grid.heights, small(seed=6).grid.heights)


def test_cheap_coarse_layout():
    layout = TerrainLayout(1, 0, num_levels=2, types=["stairs_up", "slopes", "random_rough"], tile_size=4.0,
                           resolution=0.1, platform=1.5, border=0.0)
    assert layout.grid.shape == (80, 120) and layout.grid.resolution == 0.1


def _edge_points(layout: TerrainLayout, rng: np.random.Generator, per_edge: int = 40) -> np.ndarray:
    """World xy within 1 cm of every hfield block's edges (inside the layout)."""
    out = []
    for block in layout.hfields:
        x0, x1, y0, y1 = block.extent
        for along, (lo, hi), across in ((0, (y0, y1), (x0, x1)), (1, (x0, x1), (y0, y1))):
            for edge in across:
                pts = np.empty((per_edge, 2))
                pts[:, along] = edge + rng.uniform(-0.01, 0.01, per_edge)
                pts[:, 1 - along] = rng.uniform(lo, hi, per_edge)
                out.append(pts)
    gx0, gx1, gy0, gy1 = layout.grid.extent
    xy = np.concatenate(out)
    return np.stack([xy[:, 0].clip(gx0 + 1e-6, gx1 - 1e-6), xy[:, 1].clip(gy0 + 1e-6, gy1 - 1e-6)], 1)


@pytest.mark.parametrize("kw", [dict(split="tiles"), dict(coarse_resolution=0.1),
                                dict(coarse_resolution=0.1, split="tiles"), dict(coarse_resolution=0.05)])
def test_split_and_coarse_hfields_are_exactly_the_sampled_grid(kw):
    """The elevation map samples ``grid``; the physics collides with ``hfields``: they agree everywhere,
    block seams included (mj_ray, < 1 mm)."""
    layout = small(1, seed=2, types=MIXED, resolution=0.025, **kw)
    rng = np.random.default_rng(0)
    xy = np.concatenate([random_points(layout.grid, 3000, rng), _edge_points(layout, rng)])
    ref = ray_heights(layout.hfields, xy)
    out = layout.grid.sample(torch.tensor(xy, dtype=torch.float32)).double().numpy()
    assert np.abs(out - ref).max() < 1e-3


def test_tiles_split_cuts_the_default_grid():
    default, tiled = small(), small(split="tiles")
    assert default.hfields == [default.grid]
    np.testing.assert_array_equal(tiled.grid.heights, default.grid.heights)
    assert len(tiled.hfields) == (3 + 2) * (default.num_types + 2)  # tiles plus border pieces
    cells = 0
    for block in tiled.hfields:
        assert block.resolution == default.grid.resolution
        i0, j0 = (int(round((o - g) / block.resolution)) for o, g in zip(block.origin, default.grid.origin,
                                                                       strict=True))
        nx, ny = block.shape
        np.testing.assert_array_equal(block.heights, default.grid.heights[i0:i0 + nx, j0:j0 + ny])
        cells += (nx - 1) * (ny - 1)
    gx, gy = default.grid.shape
    assert cells == (gx - 1) * (gy - 1)  # the blocks share edges and cover every cell once


def test_coarse_tiles_are_their_generator_at_the_coarse_resolution():
    fine, k = 0.025, 4
    layout = small(1, seed=1, types=MIXED, resolution=fine, coarse_resolution=fine * k)
    assert layout.type_resolutions == [fine, 0.1, 0.1, fine, 0.1]
    n, nb = 160, 40
    # Runs of equal resolution along y: the coarse low border, stones, stairs + grid, stones, gaps + border.
    # Where a coarse run meets a fine one after it, the coarse cell before the fine column is fine's.
    assert [round(b.resolution, 6) for b in layout.hfields] == [0.1, 0.025, 0.1, 0.025, 0.1]
    y0 = layout.grid.origin[1]
    y_lines = [(round((b.extent[2] - y0) / fine), round((b.extent[3] - y0) / fine)) for b in layout.hfields]
    assert y_lines == [(0, nb - k), (nb - k, nb + n), (nb + n, nb + 3 * n - k), (nb + 3 * n - k, nb + 4 * n),
                       (nb + 4 * n, 2 * nb + 5 * n)]
    for level in range(3):
        for t, name in enumerate(MIXED):
            res = layout.type_resolutions[t]
            expect = TERRAIN_TYPES[name].fn(level / 2, np.random.default_rng([1, 1, level, t]), size=4.0,
                                            resolution=res, platform=1.5)
            step = int(round(res / fine))
            i0, j0 = nb + level * n, nb + t * n
            got = layout.grid.heights[i0:i0 + n:step, j0:j0 + n:step]
            np.testing.assert_allclose(got, expect, atol=1e-12)
            # The platform centre of a coarse tile sits between its own (coarser) grid points.
            centre = np.array([i0, j0]) * fine + (len(expect) - 1) / 2 * res - nb * fine
            np.testing.assert_allclose(layout.tile_origins[level, t], centre)
    assert layout.grid.shape == (2 * nb + 3 * n + 1, 2 * nb + 5 * n + 1)  # ends on a coarse grid line


def test_coarse_resolution_leaves_fine_only_layouts_alone():
    fine_types = ["stones_single", "rails"]
    layout = small(2, types=fine_types, coarse_resolution=0.1)
    np.testing.assert_array_equal(layout.grid.heights, small(2, types=fine_types).grid.heights)
    assert layout.hfields == [layout.grid] and layout.type_resolutions == [0.025, 0.025]


@pytest.mark.parametrize("kwargs, match", [
    (dict(stage=3), "stage"), (dict(types=["lava"]), "lava"), (dict(resolution=0.05), "0.05"),
    (dict(max_cells=1000), "max_cells"), (dict(num_levels=0), "num_levels"),
    (dict(max_cells=2**40), str(2**40)), (dict(split="strips"), "'strips'"),
    (dict(coarse_resolution=0.06), r"0\.06 m must be an integer multiple"),
    (dict(coarse_resolution=0.2), r"0\.2 m is coarser than any terrain type allows"),
    (dict(coarse_resolution=0.1, tile_size=4.05, platform=1.5), r"0\.1 m must divide the tile size"),
    (dict(coarse_resolution=0.1, border=1.05), r"border \(1\.05 m\)")])
def test_bad_input_raises(kwargs, match):
    args = dict(stage=1, seed=0) | kwargs
    with pytest.raises(ValueError, match=match):
        TerrainLayout(args.pop("stage"), args.pop("seed"), **args)


@pytest.mark.slow
def test_full_stage2_layout_compiles_in_mujoco_and_warp():
    import mujoco_warp as mjw
    import warp as wp

    layout = TerrainLayout(2, 42)
    assert layout.tile_origins.shape == (10, len(STAGE_TYPES[2]), 2)
    spec = mujoco.MjSpec()
    layout.grid.to_mujoco(spec)
    model = spec.compile()
    nx, ny = layout.grid.shape
    assert (model.hfield_nrow[0], model.hfield_ncol[0]) == (ny, nx)
    with wp.ScopedDevice("cpu"):
        warp_model = mjw.put_model(model)
        assert warp_model.hfield_data.shape == (nx * ny,)
        np.testing.assert_array_equal(warp_model.hfield_data.numpy(), model.hfield_data)
