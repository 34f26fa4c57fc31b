"""``PPOTrainer.update`` on one real rollout, each step against rsl_rl's ``PPO.update`` written out here.

rsl_rl (``rsl_rl/algorithms/ppo.py``): GAE with (gamma, lambda), advantages normalised over the whole
rollout, ``(A - mean) / (std + 1e-8)`` with the unbiased std; the clipped value loss
``max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2)`` times ``value_loss_coef``; gradients clipped
to a total norm of ``max_grad_norm`` before each Adam step; the adaptive rate divided by 1.5 when the exact
Gaussian KL of a minibatch exceeds twice the target and multiplied by 1.5 when it is under half of it
(and above 0), within [lr_min, lr_max]. One trainer (2 robots x 4 steps, the GLAD encoder) and one
rollout serve the module; each test starts from the same weights and optimiser state.
"""

from __future__ import annotations

import copy
import dataclasses

import pytest
import torch

from glad_rl.training import PPOConfig, build_trainer, small_demo_config
from glad_rl.training.distributed import Distributed

pytestmark = pytest.mark.usefixtures("one_torch_thread")

PPO = PPOConfig(steps_per_env=4, epochs=1, minibatches=1, clip_epsilon=0.15, value_coeff=0.7,
                entropy_coeff=0.02, max_grad_norm=1e-3, lr=1e-3, desired_kl=0.01, gamma=0.9, lmbda=0.8)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    cfg = small_demo_config(num_envs=2, iterations=1, out=str(tmp_path_factory.mktemp("run")), ppo=PPO)
    trainer = build_trainer(cfg)
    trainer.policy.train()
    trainer.value_net.train()
    batch = trainer.collector.rollout()
    state = copy.deepcopy({"actor": trainer.actor.state_dict(), "critic": trainer.critic.state_dict(),
                           "optimizer": trainer.optimizer.state_dict(),
                           "rng": trainer.minibatch_rng.get_state()})
    yield trainer, batch, state
    trainer.env.close()


@pytest.fixture
def trainer_and_batch(setup, monkeypatch):
    """The module's trainer reset to its initial weights, optimiser and minibatch stream, and a copy of
    the rollout; ``ppo`` overrides go through ``trainer.cfg.ppo`` (what ``update`` reads)."""
    trainer, batch, state = setup
    trainer.actor.load_state_dict(state["actor"])
    trainer.critic.load_state_dict(state["critic"])
    trainer.optimizer.load_state_dict(copy.deepcopy(state["optimizer"]))
    trainer.minibatch_rng.set_state(state["rng"])
    monkeypatch.setattr(trainer.cfg, "ppo", PPO)
    return trainer, batch.clone()


_AVERAGED: list[set[int]] = []  # per optimiser step, the parameters whose gradients were averaged


class _TwoIdenticalRanks(Distributed):
    """The collectives of a two-rank run whose ranks hold identical data, in one process: sums double,
    pooled statistics are over two copies, averaged gradients are unchanged. The real two-process runs are
    the slow tests of test_distributed.py."""

    def sum_(self, t):
        return t.mul_(2)

    def mean_std(self, x):
        both = torch.cat([x.reshape(-1), x.reshape(-1)])
        return both.mean(), both.std()

    def average_gradients_(self, params):
        _AVERAGED.append({id(p) for p in params})  # the mean of two equal gradients: unchanged


def _ranks(trainer, monkeypatch, ranks):
    """Run ``trainer`` as rank 0 of ``ranks`` (1, or 2 identical ones)."""
    if ranks == 2:
        monkeypatch.setattr(trainer, "dist", _TwoIdenticalRanks(rank=0, world_size=2, backend="gloo"))


def _record_minibatches(trainer, monkeypatch):
    """Wrap ``compute_loss``: the minibatches it saw and the current policy's (loc, scale) on each."""
    seen = []
    original = trainer.compute_loss

    def compute_loss(mb):
        out = original(mb)
        dist = trainer.loss.last_dist
        seen.append((mb.clone(), dist.mean.detach().clone(), dist.stddev.detach().clone()))
        return out

    monkeypatch.setattr(trainer, "compute_loss", compute_loss)
    return seen


def _gae_by_hand(trainer, batch, gamma, lmbda):
    """(advantages, value targets) (N, T, 1) of the rollout, backwards over time from the critic's values:
    delta_t = r_t + gamma V(s_t+1) (1 - terminated_t) - V(s_t), A_t = delta_t + gamma lambda (1 - done_t)
    A_t+1."""
    with torch.no_grad():
        value = trainer.value_net(batch.exclude("next").clone())["state_value"]
        next_value = trainer.value_net(batch["next"].clone())["state_value"]
    nxt = batch["next"]
    reward, terminated = nxt["reward"], nxt["terminated"].float()
    done = nxt["done"].float()
    adv = torch.zeros_like(value)
    running = torch.zeros_like(value[:, 0])
    for t in reversed(range(value.shape[1])):
        delta = reward[:, t] + gamma * next_value[:, t] * (1 - terminated[:, t]) - value[:, t]
        running = delta + gamma * lmbda * (1 - done[:, t]) * running
        adv[:, t] = running
    return adv, adv + value


@pytest.mark.parametrize("ranks", [1, 2])
def test_advantages_are_gae_normalised_over_the_rollout(trainer_and_batch, monkeypatch, ranks):
    """Over every rank's samples: two identical ranks pool 2 x 8 advantages (same mean, the unbiased std
    of 16 values)."""
    trainer, batch = trainer_and_batch
    _ranks(trainer, monkeypatch, ranks)
    adv, target = _gae_by_hand(trainer, batch, PPO.gamma, PPO.lmbda)
    seen = _record_minibatches(trainer, monkeypatch)
    trainer.update(batch)
    (mb, _, _), = seen  # one epoch of one minibatch: every sample once, in the generator's order
    pooled = adv.reshape(-1).repeat(ranks)
    want = (adv - pooled.mean()) / (pooled.std() + 1e-8)  # torch.std: unbiased, as rsl_rl's
    torch.testing.assert_close(mb["advantage"].sort(0).values, want.reshape(-1, 1).sort(0).values,
                               atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(mb["value_target"].sort(0).values, target.reshape(-1, 1).sort(0).values,
                               atol=1e-5, rtol=1e-5)
    monkeypatch.setattr(trainer.cfg, "ppo", dataclasses.replace(PPO, normalize_advantage=False))
    adv, _ = _gae_by_hand(trainer, batch, PPO.gamma, PPO.lmbda)  # the critic has moved
    trainer.update(batch.clone())
    torch.testing.assert_close(seen[1][0]["advantage"].sort(0).values, adv.reshape(-1, 1).sort(0).values,
                               atol=1e-5, rtol=1e-5)


def test_the_value_loss_is_clipped_around_the_rollouts_values(trainer_and_batch):
    """Stored values moved by +-0.5 (beyond eps = 0.15) on alternate samples: the loss is rsl_rl's clipped
    one, not the plain squared error."""
    trainer, batch = trainer_and_batch
    with torch.no_grad():
        trainer.gae(batch)
    flat = batch.exclude("next").reshape(-1)
    shift = torch.tensor([0.5, -0.5]).repeat(flat.shape[0] // 2)[:, None]
    flat.set("state_value", flat["state_value"] + shift)
    old, ret = flat["state_value"].clone(), flat["value_target"]
    out = trainer.compute_loss(flat.clone())
    with torch.no_grad():
        v = trainer.value_net(flat.clone())["state_value"]
    clipped = old + (v - old).clamp(-PPO.clip_epsilon, PPO.clip_epsilon)
    want = PPO.value_coeff * torch.maximum((v - ret) ** 2, (clipped - ret) ** 2).mean()
    torch.testing.assert_close(out["loss_critic"].detach(), want, atol=1e-6, rtol=1e-5)
    assert not torch.allclose(want, PPO.value_coeff * ((v - ret) ** 2).mean())  # the clip mattered


def test_gradients_are_clipped_to_the_max_norm_and_adam_takes_its_first_step(trainer_and_batch,
                                                                             monkeypatch):
    """With one minibatch the step is computable: the loss's gradient (objective + value + entropy terms)
    scaled to norm ``max_grad_norm``, then Adam's first step ``-lr g / (|g| + 1e-8)`` (bias-corrected
    moments g and g^2)."""
    trainer, batch = trainer_and_batch
    params = trainer.optimizer.param_groups[0]["params"]
    before = [p.detach().clone() for p in params]
    seen = _record_minibatches(trainer, monkeypatch)
    stepped = []
    original_step = trainer.optimizer.step
    monkeypatch.setattr(trainer.optimizer, "step", lambda: (stepped.append(
        [None if p.grad is None else p.grad.clone() for p in params]), original_step())[1])
    trainer.update(batch)
    after = [p.detach().clone() for p in params]
    with torch.no_grad():  # back to the weights the minibatch's gradient was taken at
        for p, b in zip(params, before, strict=True):
            p.copy_(b)
    (mb, _, _), = seen
    out = trainer.compute_loss(mb.clone())
    total = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
    raw = torch.autograd.grad(total, params, allow_unused=True)
    norm = torch.sqrt(sum((g**2).sum() for g in raw if g is not None))
    assert norm > 10 * PPO.max_grad_norm  # the clip is active
    (used,) = stepped
    for g_raw, g_used, b, a in zip(raw, used, before, after, strict=True):
        if g_raw is None:
            assert g_used is None
            continue
        g = g_raw * PPO.max_grad_norm / (norm + 1e-6)  # torch's clip_grad_norm_ coefficient
        torch.testing.assert_close(g_used, g, atol=1e-9, rtol=1e-4)
        torch.testing.assert_close(a, b - PPO.lr * g / (g.abs() + 1e-8), atol=1e-7, rtol=1e-4)


def _kl_by_hand(loc0, scale0, loc1, scale1):
    """Mean over the minibatch of KL(N(loc0, scale0) || N(loc1, scale1)), summed over action dims."""
    per_dim = torch.log(scale1 / scale0) + (scale0**2 + (loc0 - loc1) ** 2) / (2 * scale1**2) - 0.5
    return per_dim.sum(-1).mean()


@pytest.mark.parametrize("ranks", [1, 2])
def test_the_learning_rate_follows_each_minibatchs_exact_kl(trainer_and_batch, monkeypatch, ranks):
    """Two epochs of two minibatches at a rate that overshoots the target KL: each step's rate is the one the
    rule gives from the previous step's rate and KL (its mean over ranks), and the logged KL and rates are
    their means and extremes."""
    trainer, batch = trainer_and_batch
    _ranks(trainer, monkeypatch, ranks)
    ppo = dataclasses.replace(PPO, epochs=2, minibatches=2)
    monkeypatch.setattr(trainer.cfg, "ppo", ppo)
    for group in trainer.optimizer.param_groups:
        group["lr"] = 5e-3  # large enough to move the policy past the target within one iteration
    seen = _record_minibatches(trainer, monkeypatch)
    used = []
    original_step = trainer.optimizer.step
    monkeypatch.setattr(trainer.optimizer, "step",
                        lambda: (used.append(trainer.optimizer.param_groups[0]["lr"]), original_step())[1])
    stats = trainer.update(batch)
    kls = [float(_kl_by_hand(mb["loc"], mb["scale"], loc, scale)) for mb, loc, scale in seen]
    assert kls[0] == pytest.approx(0.0, abs=1e-7)  # the first minibatch: the rollout's own policy
    assert max(kls) > 2 * ppo.desired_kl  # the rule's decrease is exercised
    lr, want = 5e-3, []
    for kl in kls:
        want.append(lr)
        if kl > 2 * ppo.desired_kl:
            lr = max(ppo.lr_min, lr / 1.5)
        elif 0 < kl < ppo.desired_kl / 2:
            lr = min(ppo.lr_max, lr * 1.5)
    assert used == pytest.approx(want, rel=1e-9)
    assert stats["kl"] == pytest.approx(sum(kls) / 4, rel=1e-4, abs=1e-9)
    assert stats["lr"] == pytest.approx(lr, rel=1e-9)
    assert (stats["lr_mean"], stats["lr_min"], stats["lr_max"]) == pytest.approx(
        (sum(want) / 4, min(want), max(want)), rel=1e-9)
    monkeypatch.setattr(trainer.cfg, "ppo", dataclasses.replace(ppo, adaptive_lr=False))
    used.clear()
    assert trainer.update(batch.clone())["lr"] == pytest.approx(lr)  # a fixed rate
    assert used == pytest.approx([lr] * 4)


@pytest.mark.parametrize("ranks", [1, 2])
def test_update_statistics_are_the_means_over_the_minibatch_steps(trainer_and_batch, monkeypatch, ranks):
    """The means over the minibatch steps and over the ranks; the minibatches are the seeded generator's
    permutation, split in order."""
    trainer, batch = trainer_and_batch
    _ranks(trainer, monkeypatch, ranks)
    perms = torch.Generator().manual_seed(0)
    perms.set_state(trainer.minibatch_rng.get_state())
    order = torch.cat([torch.randperm(8, generator=perms) for _ in range(2)])  # two epochs
    actions = batch.exclude("next").reshape(-1)["action"]
    monkeypatch.setattr(trainer.cfg, "ppo", dataclasses.replace(PPO, epochs=2, minibatches=2))
    outs = []
    original = trainer.compute_loss
    monkeypatch.setattr(trainer, "compute_loss", lambda mb: outs.append(original(mb)) or outs[-1])
    seen = _record_minibatches(trainer, monkeypatch)
    adv, target = _gae_by_hand(trainer, batch, PPO.gamma, PPO.lmbda)
    explained = 1 - adv.var() / target.var()  # target - value = advantage: the critic's fit before the update
    _AVERAGED.clear()
    stats = trainer.update(batch)
    assert len(outs) == 4
    for i, (mb, _, _) in enumerate(seen):  # epoch e, minibatch m: samples order[8e + 4m : 8e + 4m + 4]
        assert torch.equal(mb["action"], actions[order[4 * i:4 * i + 4]])
        assert "next" not in mb.keys()  # GAE has used it; the minibatches do not copy it
    assert stats["value_explained_variance"] == pytest.approx(float(explained), rel=1e-4)
    params = {id(p) for p in trainer.optimizer.param_groups[0]["params"]}
    assert _AVERAGED == ([params] * 4 if ranks == 2 else [])  # every step averages every parameter's gradient
    for key in ("loss_objective", "loss_critic", "loss_entropy", "entropy", "clip_fraction"):
        want = sum(float(o[key].detach()) for o in outs) / 4
        assert stats[key] == pytest.approx(want, rel=1e-5, abs=1e-7), key
    monkeypatch.setattr(trainer.cfg, "ppo", dataclasses.replace(PPO, minibatches=2))
    trainer.update(batch[:1, :2].clone())  # minibatches of one sample
    with pytest.raises(ValueError, match="^3 minibatches need at least as many samples, got 2$"):
        monkeypatch.setattr(trainer.cfg, "ppo", dataclasses.replace(PPO, minibatches=3))
        trainer.update(batch[:1, :2].clone())


@pytest.mark.parametrize("poisoned", ["critic", "actor"])
def test_a_non_finite_loss_or_kl_stops_the_update_before_any_step(trainer_and_batch, poisoned):
    """A NaN value (critic: the advantages and the value loss) or a NaN action mean (actor: the objective
    and the KL) raises NonFiniteError naming the iteration, before the optimiser moves anything."""
    from glad_rl.training.trainer import NonFiniteError

    trainer, batch = trainer_and_batch
    layer = trainer.critic.module.mlp[-1] if poisoned == "critic" else trainer.actor.module[0][1].module[-1]
    with torch.no_grad():
        layer.bias.fill_(float("nan"))
    params = trainer.optimizer.param_groups[0]["params"]
    before = [p.detach().clone() for p in params]
    message = r"^non-finite loss or KL at iteration 0 \(rank 0's losses: \{'loss_objective': .*\}, KL \S+\)$"
    with pytest.raises(NonFiniteError, match=message):
        trainer.update(batch)
    for p, b in zip(params, before, strict=True):
        assert torch.equal(p.detach().nan_to_num(), b.nan_to_num())


def test_explained_variance_of_targets_with_a_small_spread(trainer_and_batch):
    """1 - Var(target - value) / Var(target) for targets whose variance is far below 1 (values 0.01 apart)."""
    from tensordict import TensorDict

    trainer, _ = trainer_and_batch
    target = torch.tensor([[0.01], [0.02], [0.03], [0.04]])
    value = target + torch.tensor([[0.005], [-0.005], [0.005], [-0.005]])
    td = TensorDict({"value_target": target, "state_value": value}, batch_size=[4])
    want = 1 - (target - value).var() / target.var()  # 1 - (1/3 * 1e-4) / (5/3 * 1e-4) = 0.8
    assert float(want) == pytest.approx(0.8, rel=1e-4)
    assert trainer._explained_variance(td) == pytest.approx(float(want), rel=1e-4)
