"""The lean RolloutCollector on the real env: layout, carry-over, parity with torchrl's Collector."""

from __future__ import annotations

import pytest
import torch

from glad_rl.collectors import RolloutCollector, TorchRLRollouts, make_collector, make_torchrl_collector
from glad_rl.envs import make_env
from glad_rl.training.build import g1_actor_critic

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, T = 2, 5


def make(seed=0, encoder="glad"):
    torch.manual_seed(seed)  # the Gaussian policy samples from torch's default generator
    env = make_env(num_envs=N, terrain="flat", seed=seed)
    actor, _ = g1_actor_critic(encoder, seed=seed)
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
    with pytest.raises(ValueError, match=r"unknown collector 'fast'; choose one of \('torchrl', 'lean'\)"):
        make_collector("fast", env, actor, T)


def test_make_collector_picks_by_name_and_only_the_lean_one_drops_keys():
    env, actor = make()
    drop = [("next", "height_map")]
    lean = make_collector("lean", env, actor, T, exclude_keys=drop)
    assert isinstance(lean, RolloutCollector) and lean.exclude_keys == drop
    assert isinstance(make_collector("torchrl", env, actor, T, exclude_keys=drop), TorchRLRollouts)


@pytest.fixture
def host_reads(monkeypatch):
    """Counts the tensor -> Python reads (``bool``, ``item``, ``tolist``, ``int``, ``float``, ``nonzero``)
    made while ``host_reads.on`` is set: each one is a host sync on a GPU. (The CPU backend's own numpy
    hand-off is the physics' transfer, not a read of a device value, and is not counted.)"""
    class Reads(list):
        on = False

    reads = Reads()
    for name in ("__bool__", "item", "tolist", "__int__", "__float__", "nonzero"):
        orig = getattr(torch.Tensor, name)

        def patched(self, *args, _orig=orig, _name=name, **kwargs):
            if reads.on:
                reads.append(_name)
            return _orig(self, *args, **kwargs)

        monkeypatch.setattr(torch.Tensor, name, patched)
    return reads


def test_the_curriculum_env_keeps_the_rollout_free_of_host_reads(host_reads):
    """On the curriculum layout the training env is a CurriculumEnv: the same sync-free rollout, levels
    moving, where a plain TransformedEnv would take torchrl's generic step_and_maybe_reset (host reads every
    step)."""
    from torchrl.envs import EnvBase, TransformedEnv

    from glad_rl.envs.curriculum import CurriculumEnv, TerrainCurriculum

    def build(cls):
        env = make_env(num_envs=3, stage=1, seed=0, episode_length_s=0.2, check_action=False,
                       layout_types=("slopes",), layout_tile_size=4.0, layout_resolution=0.05)
        env.branch_free_reset = True
        return cls(env, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size, seed=0))

    env = build(CurriculumEnv)
    actor, _ = g1_actor_critic("glad")
    collector = RolloutCollector(env, actor, 24)
    collector.rollout()
    host_reads.on = True
    batch = collector.rollout()
    host_reads.on = False
    assert batch["next", "done"].any() and host_reads == []
    assert env.transform.pop_move_counts().sum() > 0  # the curriculum decided levels on the way
    plain = build(TransformedEnv)
    td = plain.reset().set("action", torch.zeros(3, 29))
    host_reads.on = True
    EnvBase.step_and_maybe_reset(plain, td)
    host_reads.on = False
    assert len(host_reads) >= 2


def test_branch_free_rollout_reads_nothing_back_to_the_host(host_reads):
    """The GPU hot path (branch-free resets, no action check, lean collector) has no host sync per step,
    resets and diverged worlds included; torchrl's generic step_and_maybe_reset reads done flags back."""
    from torchrl.envs import EnvBase

    env = make_env(num_envs=3, terrain="flat", stage=2, seed=0, episode_length_s=0.2, check_action=False)
    env.branch_free_reset = True
    actor, _ = g1_actor_critic("glad")
    collector = RolloutCollector(env, actor, 24)
    collector.rollout()
    qvel = env.backend.qvel.clone()
    qvel[1, 0] = float("nan")
    env.backend.set_state(torch.tensor([False, True, False]), env.backend.qpos, qvel)
    host_reads.on = True
    batch = collector.rollout()
    host_reads.on = False
    assert batch["next", "done"].any() and batch["next", "nan_reset"].any()
    assert host_reads == []
    td = collector.root
    td["action"] = torch.zeros(3, 29)
    host_reads.on = True
    EnvBase.step_and_maybe_reset(env, td)
    host_reads.on = False
    assert len(host_reads) >= 2
