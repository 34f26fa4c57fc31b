"""TerrainCurriculum: promote / demote / wrap on synthetic distances, and in a TransformedEnv."""

import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from glad_rl.envs import make_env
from glad_rl.envs.transforms import TerrainCurriculum, update_levels


def test_promote_demote_wrap_rule():
    gen = torch.Generator().manual_seed(0)
    levels = torch.tensor([3, 3, 3, 0, 9, 5, 5])
    distance = torch.tensor([5.0, 1.0, 3.0, 0.0, 6.0, 5.0, 0.0])
    commanded = torch.tensor([10.0, 10.0, 4.0, 10.0, 10.0, 10.0, 10.0])
    mask = torch.tensor([True, True, True, True, True, False, False])
    new = update_levels(levels, distance, commanded, mask, num_levels=10, promote_distance=4.0, gen=gen)
    assert new[0] == 4  # walked > half a tile: promoted
    assert new[1] == 2  # walked < half the commanded distance: demoted
    assert new[2] == 3  # neither
    assert new[3] == 0  # demotion stops at level 0
    assert 0 <= new[4] < 10  # cleared the top level: sent to a random level
    assert new[5] == 5 and new[6] == 5  # not reset: unchanged
    # the wrap draws a uniformly random level
    n = 2000
    wrapped = update_levels(torch.full((n,), 9), torch.full((n,), 9.0), torch.zeros(n),
                            torch.ones(n, dtype=torch.bool), 10, 4.0, gen)
    counts = torch.bincount(wrapped, minlength=10)
    assert counts.min() > 0.5 * n / 10


def test_curriculum_in_transformed_env_moves_reset_envs():
    env = make_env(num_envs=3, stage=1, seed=0, layout_types=("slopes",), layout_tile_size=4.0,
                   layout_resolution=0.05, init_level_max=2)
    tenv = TransformedEnv(env, TerrainCurriculum(seed=0))
    check_env_specs(tenv, seed=0)
    td = tenv.reset()
    td["action"] = torch.zeros(3, 29)
    td = tenv.step(td)["next"]
    levels = td["terrain_level"].clone()
    # env 0 "walked" far, env 1 walked nothing while commanded far; env 2 is not reset.
    tr = tenv.transform
    tr._last["episode_distance"] = torch.tensor([3.0, 0.0, 0.0])
    tr._last["commanded_distance"] = torch.tensor([0.0, 5.0, 5.0])
    td["_reset"] = torch.tensor([[True], [True], [False]])
    out = tenv.reset(td)
    expected0 = (levels[0] + 1) if levels[0] + 1 < 10 else out["terrain_level"][0]
    assert out["terrain_level"][0] == expected0
    assert out["terrain_level"][1] == max(int(levels[1]) - 1, 0)
    assert out["terrain_level"][2] == levels[2]
    assert torch.equal(env.levels, out["terrain_level"])
    # the reset robots spawn on their new level's tile
    spawn = env.scene.tile_origins[env.levels[:2], env.types[:2]]
    assert torch.allclose(out["base_pos_w"][:2, :2], spawn, atol=1e-5)
    assert tr.mean_level == out["terrain_level"].float().mean()
