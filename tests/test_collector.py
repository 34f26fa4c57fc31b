"""The lean RolloutCollector on the real env: layout, carry-over, parity with torchrl's Collector."""

from __future__ import annotations

import pytest
import torch

from glad_rl.collectors import RolloutCollector, make_torchrl_collector
from glad_rl.envs import make_env
from glad_rl.modules import make_actor_critic

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, T = 2, 5




def make(seed=0, encoder="glad"):
    torch.manual_seed(seed)  # the Gaussian policy samples from torch's default generator
    env = make_env(num_envs=N, terrain="flat", seed=seed)
    actor, _ = make_actor_critic(encoder, seed=seed)
    return env, actor


def test_rollout_layout_and_excluded_keys():
    env, actor = make()
    collector = RolloutCollector(env, actor, T, exclude_keys=[("next", "height_map")])
    batch = collector.rollout()
    assert batch.batch_size == (N, T)
    assert batch["action"].shape == (N, T, 29) and batch["height_map"].shape == (N, T, 33, 21, 3)
    assert batch["next", "reward"].shape == (N, T, 1)
    assert batch["next", "critic_height_map"].shape[:2] == (N, T)
    assert ("next", "height_map") not in batch.keys(True)
    assert batch["action_log_prob"].shape == (N, T) and batch["gumbel_noise"].shape == (N, T, 187)
    assert batch.device == env.device
    # Consecutive steps chain: the next observation of step t is the observation of step t+1 (no reset here).
    done = batch["next", "done"].squeeze(-1)
    same = batch["next", "proprio"][:, :-1] == batch["proprio"][:, 1:]
    assert same.all(-1)[~done[:, :-1]].all()


def test_episodes_carry_over_between_rollouts():
    env, actor = make()
    collector = RolloutCollector(env, actor, T)
    first = collector.rollout().clone()
    second = collector.rollout()
    assert torch.equal(second["proprio"][:, 0], first["next", "proprio"][:, -1])


def test_matches_torchrl_collector():
    # AME: no Gumbel draws (torchrl's Collector runs the policy once at construction, which would
    # advance GLAD's Gumbel generator); everything else must agree bit for bit.
    env, actor = make(seed=3, encoder="ame")
    lean = RolloutCollector(env, actor, T).rollout().clone()
    env, actor = make(seed=3, encoder="ame")
    collector = make_torchrl_collector(env, actor, T)
    ref = next(iter(collector))
    collector.shutdown()
    for key in ("action", "proprio", "critic_height_map", ("next", "reward"), ("next", "critic_proprio")):
        torch.testing.assert_close(lean[key], ref[key], rtol=0, atol=0, msg=str(key))


def test_bad_arguments():
    env, actor = make()
    with pytest.raises(ValueError, match="steps_per_env"):
        RolloutCollector(env, actor, 0)
