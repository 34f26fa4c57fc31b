"""One ClipPPOLoss + GAE update per encoder on random data, and PPO's ratio == 1 before any step."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from glad_rl.modules import ENCODERS, replay_gumbel_noise, update_batchnorm_stats
from glad_rl.training.build import g1_actor_critic

ENVS, STEPS, MINIBATCH = 4, 8, 16


def _obs(gen):
    return {
        "height_map": torch.randn(ENVS, STEPS, 33, 21, 3, generator=gen) * 0.3 + 0.5,
        "proprio": torch.randn(ENVS, STEPS, 96, generator=gen),
        "critic_height_map": torch.randn(ENVS, STEPS, 33, 21, 3, generator=gen) * 0.3 + 0.5,
        "critic_proprio": torch.randn(ENVS, STEPS, 99, generator=gen),
    }


def _rollout(actor, critic, seed=0):
    """Random (env, time) batch with the actor's actions/log-probs/noise and GAE advantages."""
    gen = torch.Generator().manual_seed(seed)
    done = torch.zeros(ENVS, STEPS, 1, dtype=torch.bool)
    done[:, -1] = True
    nxt = {
        **_obs(gen),
        "reward": torch.randn(ENVS, STEPS, 1, generator=gen),
        "done": done,
        "terminated": done,
    }
    td = TensorDict({**_obs(gen), "next": TensorDict(nxt, [ENVS, STEPS])}, [ENVS, STEPS])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        actor(td)
        GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)(td)
    return td


def _setup(name):
    actor, critic = g1_actor_critic(name)
    # Non-trivial BN statistics, as after some training.
    warm = torch.randn(64, 33, 21, 3, generator=torch.Generator().manual_seed(9)) * 0.3 + 0.5
    update_batchnorm_stats(actor, warm)
    actor.train()
    critic.train()
    return actor, critic


def _first_minibatch(td):
    flat = td.reshape(-1)
    perm = torch.randperm(flat.shape[0], generator=torch.Generator().manual_seed(1))
    return flat[perm[:MINIBATCH]]


def _ratio(actor, minibatch):
    with torch.no_grad(), replay_gumbel_noise(actor):
        log_prob = actor.get_dist(minibatch.clone()).log_prob(minibatch["action"])
    return (log_prob - minibatch["action_log_prob"]).exp()


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_ratio_is_one_on_first_minibatch(name):
    actor, critic = _setup(name)
    td = _rollout(actor, critic)
    minibatch = _first_minibatch(td)
    ratio = _ratio(actor, minibatch)
    assert (ratio - 1).abs().max() < 1e-5
    with replay_gumbel_noise(actor):
        out = ClipPPOLoss(actor, critic)(minibatch)
    assert abs(out["max_ratio"].item() - 1) < 1e-5 and abs(out["mean_ratio"].item() - 1) < 1e-5
    assert out["clip_fraction"].item() == 0.0


def test_ratio_check_detects_batch_statistics_and_fresh_noise():
    """Negative controls: the two mechanisms are what makes the ratio exactly 1."""
    actor, critic = _setup("glad")
    td = _rollout(actor, critic)
    minibatch = _first_minibatch(td)
    with torch.no_grad():  # outside the replay context the loss would see fresh noise
        fresh = actor.get_dist(minibatch.clone()).log_prob(minibatch["action"])
    assert ((fresh - minibatch["action_log_prob"]).exp() - 1).abs().max() > 1e-3
    cnn = critic.module.encoder.cnn
    cnn.bn1.train(True)  # classic BN: the minibatch's own statistics
    try:
        assert (_ratio(actor, minibatch) - 1).abs().max() > 1e-3
    finally:
        cnn.train()


@pytest.mark.parametrize("name", sorted(ENCODERS))
def test_one_ppo_update_changes_the_parameters(name):
    actor, critic = _setup(name)
    td = _rollout(actor, critic)
    loss_module = ClipPPOLoss(actor, critic, entropy_coeff=0.01)
    params = list({id(p): p for p in [*actor.parameters(), *critic.parameters()]}.values())
    before = [p.detach().clone() for p in params]
    optim = torch.optim.Adam(params, lr=1e-3)
    minibatch = _first_minibatch(td)
    with replay_gumbel_noise(actor):
        out = loss_module(minibatch)
    loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    assert torch.isfinite(loss)
    optim.zero_grad()
    loss.backward()
    grads = [None if p.grad is None else p.grad.clone() for p in params]
    optim.step()
    # Adam's first step from zero moments, bias-corrected: m = g, v = g^2, so p -= lr g / (|g| + eps)
    for p, b, g in zip(params, before, grads, strict=True):
        want = b if g is None else b - 1e-3 * g / (g.abs() + 1e-8)
        torch.testing.assert_close(p.detach(), want, atol=1e-7, rtol=1e-5)
    encoder = critic.module.encoder
    must_change = [
        encoder.cnn.conv1.weight,
        encoder.cnn.bn2.weight,
        encoder.proprio_proj,
        critic.module.mlp[0],
    ]
    must_change += [actor.module[0][0].module.cnn.conv2.weight, actor.module[0][1].module[-1].weight]
    if name in ("glad", "glad_no_global"):
        must_change += [encoder.saliency.weight, encoder.attention.out_proj.weight]
    graded = {id(p): g is not None and bool(g.abs().max() > 0) for p, g in zip(params, grads, strict=True)}
    for item in must_change:
        if item is None:  # glad_no_local has no proprioceptive projection
            continue
        for p in item.parameters() if isinstance(item, torch.nn.Module) else [item]:
            assert graded[id(p)], f"{name}: a parameter of shape {tuple(p.shape)} got no gradient"
    assert (_ratio(actor, minibatch) - 1).abs().max() > 1e-5  # the step moved the policy


def test_critic_loss_alone_trains_the_shared_encoder():
    actor, critic = _setup("glad")
    td = _rollout(actor, critic)
    minibatch = _first_minibatch(td)
    loss = ClipPPOLoss(actor, critic)
    out = loss(minibatch.clone())
    out["loss_critic"].backward()
    conv1 = critic.module.encoder.cnn.conv1.weight
    # torchrl's default critic loss: critic_coeff (1) * mean Huber(V - R) (smooth L1, beta 1), no clipping
    assert loss.critic_coeff in (None, 1.0) and loss.clip_value is None
    assert loss.loss_critic_type == "smooth_l1"
    err = critic(minibatch.clone())["state_value"] - minibatch["value_target"]
    huber = torch.where(err.abs() < 1, 0.5 * err**2, err.abs() - 0.5)
    want, = torch.autograd.grad(huber.mean(), conv1)
    assert want.abs().max() > 0
    torch.testing.assert_close(conv1.grad, want, atol=1e-8, rtol=1e-4)


def test_gae_with_a_chunked_critic_matches_the_whole_pass():
    """GAE runs the critic under vmap over (root, next); the no-grad chunking must work there too."""
    results = []
    for max_rows in (None, 5):
        actor, critic = g1_actor_critic("glad", critic_max_rows=max_rows)
        results.append(_rollout(actor, critic))
    for key in ("advantage", "value_target", "state_value"):
        torch.testing.assert_close(results[1][key], results[0][key], atol=1e-5, rtol=1e-5)
