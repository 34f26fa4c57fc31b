"""TerrainCurriculum: promote / demote / wrap on synthetic distances, in a TransformedEnv, and CurriculumEnv's
fused step against torchrl's generic one."""

import math

import pytest
import torch
from torchrl.envs import Compose, TransformedEnv
from torchrl.envs.utils import check_env_specs

from glad_rl.envs import make_env
from glad_rl.envs.curriculum import CurriculumEnv, TerrainCurriculum, update_levels

LAYOUT = dict(layout_types=("slopes",), layout_tile_size=4.0, layout_resolution=0.05)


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
    env = make_env(num_envs=3, stage=1, seed=0, init_level_max=2, **LAYOUT)
    tenv = TransformedEnv(env, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size, seed=0))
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


def test_curriculum_takes_a_tiled_layout_at_construction():
    cur = TerrainCurriculum(num_levels=10, tile_size=8.0)
    assert cur.num_levels == 10 and cur.promote_distance == 4.0
    for bad, match in (({"num_levels": 0, "tile_size": 8.0}, "num_levels must be an int >= 1, got 0"),
                       ({"num_levels": 2.5, "tile_size": 8.0}, "num_levels must be an int >= 1, got 2.5"),
                       ({"num_levels": 1, "tile_size": math.inf}, "tile_size must be a finite length > 0")):
        with pytest.raises(ValueError, match=match):
            TerrainCurriculum(**bad)


def test_curriculum_and_env_state_round_trip_through_state_dict():
    """The generators and terrain levels are carried by the objects' own state dicts (extra state)."""
    def build(curriculum_seed):
        env = make_env(num_envs=3, stage=1, seed=0, init_level_max=2, **LAYOUT)
        return TransformedEnv(env, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size,
                                                     seed=curriculum_seed))

    a, b = build(0), build(1)
    a.base_env.set_seed(7)
    a.base_env.levels = torch.tensor([1, 0, 1])
    assert not (a.reset() == b.reset()).all()
    b.transform.load_state_dict(a.transform.state_dict())
    b.base_env.load_state_dict(a.base_env.state_dict())
    assert torch.equal(b.transform.get_extra_state()["generator"], a.transform.get_extra_state()["generator"])
    assert torch.equal(b.base_env.levels, a.base_env.levels)
    assert (a.reset() == b.reset()).all()  # same generator state and levels: same spawns, commands, noise
    saved = a.base_env.get_extra_state()
    with pytest.raises(ValueError, match=r"saved terrain levels have shape \(2,\), this env has \(3,\)"):
        b.base_env.load_state_dict({"_extra_state": {**saved, "levels": torch.zeros(2, dtype=torch.long)}})
    with pytest.raises(ValueError, match=r"saved terrain levels must be in \[0, 10\), got \[0, 12, 0\]"):
        b.base_env.load_state_dict({"_extra_state": {**saved, "levels": torch.tensor([0, 12, 0])}})


@pytest.mark.parametrize("branch_free", [False, True])
def test_curriculum_env_fused_step_equals_torchrls_generic_one(branch_free):
    """CurriculumEnv's step_and_maybe_reset (the env's fused reset with the curriculum's hooks) gives what
    torchrl's generic one gives through a TransformedEnv, bit for bit on the CPU, over short episodes so that
    envs reset, partially, and change level many times. ``branch_free`` (the GPU mode) draws every step, so
    the generic pair is handed the fused pair's generator states after each step."""
    from torchrl.envs import EnvBase

    def build(cls):
        env = make_env(num_envs=4, stage=1, seed=3, init_level_max=4, episode_length_s=0.3, **LAYOUT)
        return cls(env, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size, seed=5))

    fused, generic = build(CurriculumEnv), build(TransformedEnv)
    fused.base_env.branch_free_reset = branch_free
    roots = [fused.reset(), generic.reset()]
    gen = torch.Generator().manual_seed(0)
    resets, levels_seen = 0, set()
    for _ in range(40):
        action = torch.randn(4, 29, generator=gen) * 0.5
        roots[0]["action"], roots[1]["action"] = action.clone(), action.clone()
        out_f, roots[0] = fused.step_and_maybe_reset(roots[0])
        out_g, roots[1] = EnvBase.step_and_maybe_reset(generic, roots[1])
        resets += int(out_f["next", "done"].sum())
        levels_seen.update(fused.base_env.levels.tolist())
        assert (out_f == out_g).all(), "step outputs differ"
        assert (roots[0] == roots[1]).all(), "reset roots differ"
        assert torch.equal(fused.base_env.levels, generic.base_env.levels)
        assert fused.transform.mean_level == generic.transform.mean_level
        generic.base_env.load_state_dict(fused.base_env.state_dict())
        generic.transform.load_state_dict(fused.transform.state_dict())
    assert resets >= 8 and len(levels_seen) >= 3
    moves = fused.transform.pop_move_counts()
    assert torch.equal(moves, generic.transform.pop_move_counts()) and moves.sum() > 0


def test_curriculum_env_takes_a_curriculum_and_an_env_with_the_fused_step():
    env = make_env(num_envs=2, stage=1, seed=0, **LAYOUT)
    with pytest.raises(TypeError, match="curriculum must be a TerrainCurriculum, got Compose"):
        CurriculumEnv(env, Compose())
    plain = TransformedEnv(env, Compose())
    with pytest.raises(TypeError, match="TransformedEnv has no fused step_and_maybe_reset"):
        CurriculumEnv(plain, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size))
