"""TerrainLayout: tiles, spawn origins, limits, and compiling the full stage-2 layout in MuJoCo(-Warp)."""

import mujoco
import numpy as np
import pytest
import torch

from glad_rl.envs.terrain import STAGE_TYPES, TERRAIN_TYPES, TerrainLayout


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


@pytest.mark.parametrize("stage", [1, 2])
def test_spawn_platforms_flat_under_sampler(stage):
    layout = small(stage)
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


@pytest.mark.parametrize("kwargs, match", [
    (dict(stage=3), "stage"), (dict(types=["lava"]), "lava"), (dict(resolution=0.05), "0.05"),
    (dict(max_cells=1000), "max_cells"), (dict(num_levels=0), "num_levels"),
    (dict(max_cells=2**40), str(2**40))])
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
