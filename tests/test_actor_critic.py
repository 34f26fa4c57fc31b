"""Actor-critic graph: keys, shared encoder, stored Gumbel noise, TensorDict composition, large batches."""

import copy

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.envs.config import MapConfig
from glad_rl.envs.observations import CRITIC_PROPRIO_DIM, PROPRIO_DIM
from glad_rl.envs.robots.g1 import NUM_JOINTS
from glad_rl.modules import (
    ENCODERS,
    GLADEncoder,
    MapGeometry,
    make_actor_critic,
    replay_gumbel_noise,
    terrain_encoder_module,
    update_batchnorm_stats,
)

#: The G1 env's sizes, from their owners: actor / critic proprio, one action per joint, the map.
G1 = (PROPRIO_DIM, CRITIC_PROPRIO_DIM, NUM_JOINTS, MapConfig())


def _obs(batch, seed=0, map_shape=(33, 21), actor_dim=96, critic_dim=99):
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "height_map": torch.randn(*batch, *map_shape, 3, generator=gen),
            "proprio": torch.randn(*batch, actor_dim, generator=gen),
            "critic_height_map": torch.randn(*batch, *map_shape, 3, generator=gen),
            "critic_proprio": torch.randn(*batch, critic_dim, generator=gen),
        },
        batch,
    )


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_actor_and_critic_write_their_keys(name):
    actor, critic = make_actor_critic(name, *G1)
    td = _obs((2, 3))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
        critic(td)
    assert td["action"].shape == td["loc"].shape == td["scale"].shape == (2, 3, 29)
    assert td["action_log_prob"].shape == (2, 3)
    assert td["state_value"].shape == (2, 3, 1)
    assert ("gumbel_noise" in td.keys()) == (name in ("glad", "glad_no_global"))
    # log-probability of the sampled action under N(loc, scale), summed over the 29 joints
    normal = torch.distributions.Normal(td["loc"], td["scale"])
    torch.testing.assert_close(td["action_log_prob"], normal.log_prob(td["action"]).sum(-1))
    torch.testing.assert_close(td["scale"], torch.ones(2, 3, 29))  # exp(0): rsl_rl's init_noise_std 1
    # loc = policy MLP(concat(proprio, embedding)); value = value MLP(concat(critic proprio, its embedding))
    enc, mlp = actor.module[0][0].module, actor.module[0][1].module
    with torch.no_grad():
        if "gumbel_noise" in td.keys():  # the draw the actor stored
            with replay_gumbel_noise(enc):
                emb, _ = enc.encode(td["height_map"], td["proprio"], td["gumbel_noise"])
        else:
            emb = enc(td["height_map"], td["proprio"])
        loc = mlp(torch.cat([td["proprio"], emb], dim=-1))
        cenc = critic.module.encoder
        value = critic.module.mlp(torch.cat([td["critic_proprio"], cenc(td["critic_height_map"],
                                                                         td["critic_proprio"])], dim=-1))
    torch.testing.assert_close(td["loc"], loc)
    torch.testing.assert_close(td["state_value"], value)


def test_actor_and_critic_share_the_terrain_modules_but_not_the_projection():
    actor, critic = make_actor_critic("glad", *G1)
    actor_params = {id(p) for p in actor.parameters()}
    enc = critic.module.encoder
    for shared in (enc.cnn, enc.saliency, enc.global_logit, enc.query, enc.attention):
        assert all(id(p) in actor_params for p in shared.parameters())
    assert enc.proprio_proj.in_features == 99
    assert all(id(p) not in actor_params for p in enc.proprio_proj.parameters())


def test_construction_is_seeded_and_leaves_global_rng_alone():
    state = torch.random.get_rng_state()
    a1, _ = make_actor_critic("glad", *G1, seed=5)
    assert torch.equal(state, torch.random.get_rng_state())
    a2, _ = make_actor_critic("glad", *G1, seed=5)
    a3, _ = make_actor_critic("glad", *G1, seed=6)
    for p1, p2 in zip(a1.parameters(), a2.parameters(), strict=True):
        assert torch.equal(p1, p2)
    assert not all(torch.equal(p1, p3) for p1, p3 in zip(a1.parameters(), a3.parameters(), strict=True))


def test_stored_gumbel_noise_is_replayed_only_inside_the_replay_context():
    actor, _ = make_actor_critic("glad", *G1)
    td = _obs((16,))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
        with replay_gumbel_noise(actor):
            replay = actor.get_dist(td.clone()).log_prob(td["action"])
        fresh = actor.get_dist(td.clone()).log_prob(td["action"])
        message = "^replay_gumbel_noise is active but the tensordict holds no stored Gumbel noise"
        with replay_gumbel_noise(actor), pytest.raises(ValueError, match=message):
            actor(td.exclude("gumbel_noise"))
    torch.testing.assert_close(replay, td["action_log_prob"], atol=1e-5, rtol=0)
    assert not torch.allclose(fresh, td["action_log_prob"], atol=1e-5, rtol=0)  # the noise matters
    assert not actor.module[0][0].module.replay_noise  # the context restored the flag


def test_critic_is_deterministic_in_train_mode():
    _, critic = make_actor_critic("glad", *G1)
    td = _obs((8,))
    assert critic.training
    with torch.no_grad():
        first = critic(td.clone())["state_value"]
        second = critic(td.clone())["state_value"]
    assert torch.equal(first, second)


def test_no_grad_critic_pass_is_chunked_without_changing_values():
    _, whole = make_actor_critic("ame", *G1, critic_max_rows=None)
    _, chunked = make_actor_critic("ame", *G1, critic_max_rows=7)
    td = _obs((4, 6))
    with torch.no_grad():
        expected = whole(td.clone())["state_value"]
        got = chunked(td.clone())["state_value"]
    assert got.shape == (4, 6, 1)
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="max_rows"):
        make_actor_critic("glad", *G1, critic_max_rows=0)


def test_eval_mode_actor_is_deterministic():
    actor, _ = make_actor_critic("glad", *G1)
    actor.eval()
    td = _obs((4,))
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a = actor(td.clone())["action"]
        b = actor(td.clone())["action"]
    assert torch.equal(a, b)
    torch.testing.assert_close(a, actor(td.clone())["loc"])


def test_custom_keys_inside_a_tensordict_sequential():
    enc = GLADEncoder(7, MapConfig(), k=8).train()
    head = torch.nn.Linear(128, 2)
    seq = TensorDictSequential(
        terrain_encoder_module(enc, ("obs", "map"), ("obs", "prop"), ("latent", "terrain"), ("aux", "noise")),
        TensorDictModule(head, in_keys=[("latent", "terrain")], out_keys=["out"]),
    )
    gen = torch.Generator().manual_seed(0)
    td = TensorDict(
        {"obs": {"map": torch.randn(5, 33, 21, 3, generator=gen), "prop": torch.randn(5, 7, generator=gen)}},
        [5],
    )
    seq(td)
    assert td["out"].shape == (5, 2) and td["aux", "noise"].shape == (5, 187)
    first, noise = td["out"].clone(), td["aux", "noise"].clone()
    seq(td)  # outside the replay context: fresh noise
    assert not torch.equal(noise, td["aux", "noise"])
    td["aux", "noise"] = noise
    with replay_gumbel_noise(seq):
        seq(td)
    assert torch.equal(first, td["out"])


def test_make_actor_critic_custom_keys():
    actor, critic = make_actor_critic(
        "ame_gc",
        actor_proprio_dim=10,
        critic_proprio_dim=12,
        action_dim=3,
        map_geometry=MapConfig(),
        proprio_key=("policy", "prop"),
        map_key=("policy", "map"),
        critic_proprio_key=("critic", "prop"),
        critic_map_key=("critic", "map"),
        value_key="v",
    )
    gen = torch.Generator().manual_seed(0)
    td = TensorDict(
        {
            "policy": {
                "prop": torch.randn(4, 10, generator=gen),
                "map": torch.randn(4, 33, 21, 3, generator=gen),
            },
            "critic": {
                "prop": torch.randn(4, 12, generator=gen),
                "map": torch.randn(4, 33, 21, 3, generator=gen),
            },
        },
        [4],
    )
    with torch.no_grad():
        actor(td)
        critic(td)
    assert td["action"].shape == (4, 3) and td["v"].shape == (4, 1)


def test_unknown_encoder_name_raises_listing_valid():
    with pytest.raises(ValueError, match="glad_no_local"):
        make_actor_critic("gladx", *G1)


@pytest.mark.parametrize("std", [1.0, 0.5])
def test_the_policy_starts_from_the_given_action_std(std):
    actor, _ = make_actor_critic("glad", *G1, init_action_std=std)
    td = actor(_obs((4,)))
    assert torch.allclose(td["scale"], torch.full((4, NUM_JOINTS), std))


def test_a_non_positive_action_std_is_refused():
    with pytest.raises(ValueError, match="init_action_std must be > 0, got 0.0"):
        make_actor_critic("glad", *G1, init_action_std=0.0)


def test_sizes_and_map_come_from_the_caller():
    """make_actor_critic keeps no default sizes or map: the env owns them, and g1_actor_critic passes
    them; an actor built for one map refuses another, naming both."""
    from glad_rl.training.build import g1_actor_critic

    with pytest.raises(TypeError, match="actor_proprio_dim.*map_geometry"):
        make_actor_critic("glad")
    coarse = MapConfig(length_points=17, width_points=11, resolution=0.1, x_offset=0.4)
    actor, critic = g1_actor_critic("glad", coarse)
    enc = critic.module.encoder
    assert enc.map_geometry == MapGeometry((17, 11), 0.1, (0.4, 0.0)) and enc.num_features == 54
    assert enc.proprio_dim == CRITIC_PROPRIO_DIM == 99
    td = _obs((2,), map_shape=(17, 11))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        assert actor(td)["action"].shape == (2, NUM_JOINTS) and critic(td)["state_value"].shape == (2, 1)
    with pytest.raises(ValueError, match=r"\(batch\.\.\., 17, 11, 3\).*MapGeometry.*got \(2, 33, 21, 3\)"):
        actor(_obs((2,)))


def test_update_batchnorm_stats_changes_only_running_stats():
    actor, critic = make_actor_critic("glad", *G1)
    td = _obs((6, 5))
    cnn = critic.module.encoder.cnn
    twin = copy.deepcopy(cnn)
    params = [p.clone() for p in actor.parameters()]
    update_batchnorm_stats(actor, td["height_map"], max_samples=8)
    # 30 rows, at most 8: every 30 // 8 = 3rd row from the first, one momentum update of the shared CNN
    twin.update_running_stats(td["height_map"].reshape(30, 33, 21, 3)[0:24:3])
    for bn, want in ((cnn.bn1, twin.bn1), (cnn.bn2, twin.bn2)):  # shared CNN: the critic sees it too
        assert torch.equal(bn.running_mean, want.running_mean)
        assert torch.equal(bn.running_var, want.running_var)
        assert not torch.equal(bn.running_var, torch.ones_like(bn.running_var))
    assert all(torch.equal(a, b) for a, b in zip(params, actor.parameters(), strict=True))
    with pytest.raises(ValueError, match="max_samples"):
        update_batchnorm_stats(actor, td["height_map"], max_samples=0)
    with pytest.raises(ValueError, match="no FeatureCNN"):
        update_batchnorm_stats(torch.nn.Linear(2, 2), td["height_map"])


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_whole_rollout_batch_passes(name):
    """4096 envs x 24 steps = 98,304 rows through policy and value (beyond fused-attention's 65,535).

    A reduced map and width keep this within the CPU test budget; the row count is the real one."""
    n = 4096 * 24
    small = {"embed_dim": 16, "num_heads": 4}
    if name.startswith("glad") and name != "glad_no_local":
        small["k"] = 4
    if name == "ame_gc":
        small["global_hidden"] = (16, 8)
    actor, critic = make_actor_critic(
        name, 8, 9, 3, MapGeometry((9, 5), 0.05, (0.0, 0.0)), critic_max_rows=None, **small
    )  # one unchunked pass each
    td = _obs((n,), map_shape=(9, 5), actor_dim=8, critic_dim=9)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
        critic(td)
        chunk = critic(td[:1000].clone())["state_value"]
    assert td["action_log_prob"].shape == (n,) and torch.isfinite(td["action_log_prob"]).all()
    assert td["state_value"].shape == (n, 1)
    torch.testing.assert_close(td["state_value"][:1000], chunk, atol=1e-5, rtol=1e-5)


def test_env_rollout_draws_fresh_noise_each_step_and_stores_it():
    from glad_rl.envs import make_env

    env = make_env(num_envs=3, terrain="flat", seed=0)
    actor, _ = make_actor_critic("glad", *G1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        rollout = env.rollout(4, actor)
    noise = rollout["gumbel_noise"]
    assert noise.shape == (3, 4, 187)
    assert ("next", "gumbel_noise") not in rollout.keys(True)
    for t in range(1, 4):
        assert not torch.equal(noise[:, t], noise[:, t - 1])
    with torch.no_grad(), replay_gumbel_noise(actor):
        replay = actor.get_dist(rollout.clone()).log_prob(rollout["action"])
    torch.testing.assert_close(replay, rollout["action_log_prob"], atol=1e-5, rtol=0)
    env.close()
