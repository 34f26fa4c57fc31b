"""GLAD in someone else's TorchRL pipeline: a PPO loop shaped like torchrl's own PPO example
(``sota-implementations/ppo/ppo_mujoco.py``) around an env that is not ours.

The env (``BumpyCorridorEnv``, written here as a stand-in for *your* simulator) is a batched point robot
that runs along a corridor strewn with Gaussian bumps; its observation carries a height scan under its own
keys: ``("agent", "observation")`` (3,) = (vx, vy, y) and ``("agent", "height_scan")`` (17, 11, 3) =
base-frame xyz of scan points 0.1 m apart. GLAD plugs in by tensordict keys and map layout only::

    encoder = GLADEncoder(proprio_dim=3, map_geometry=MapGeometry((17, 11), 0.1, (0.4, 0.0)), k=16)
    terrain_encoder_module(encoder, map_key=SCAN_KEY, proprio_key=OBS_KEY, out_key=EMBEDDING_KEY)

Everything else is stock torchrl: ``TransformedEnv`` (RewardSum, StepCounter), ``ProbabilisticActor`` with
``TanhNormal``, ``ValueOperator``, ``Collector``, a replay buffer with ``SamplerWithoutReplacement``,
``GAE`` and ``ClipPPOLoss``. GLAD adds two lines to the PPO loop (see ``glad_rl.modules.actor_critic``):
the loss runs inside ``replay_gumbel_noise(actor)`` (the loss re-uses the rollout's Gumbel top-K draws, so
the first importance ratio is exactly 1), and ``update_batchnorm_stats(actor, maps)`` runs once per
iteration after the epochs.

    python examples/glad_in_your_pipeline.py                       # tiny default: a few seconds on CPU
    python examples/glad_in_your_pipeline.py --num-envs 64 --iterations 200 --steps-per-env 64
"""

from __future__ import annotations

import argparse
import logging

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, Composite, LazyTensorStorage, TensorDictReplayBuffer, Unbounded
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import (
    EnvBase,
    ExplorationType,
    RewardSum,
    StepCounter,
    TransformedEnv,
    set_exploration_type,
)
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from glad_rl.modules import (
    GLADEncoder,
    MapGeometry,
    replay_gumbel_noise,
    terrain_encoder_module,
    update_batchnorm_stats,
)

OBS_KEY = ("agent", "observation")
SCAN_KEY = ("agent", "height_scan")
EMBEDDING_KEY = ("agent", "terrain_embedding")
CRITIC_EMBEDDING_KEY = ("agent", "critic_terrain_embedding")
GUMBEL_KEY = ("agent", "gumbel_noise")


# ====================================================================
# "Your" environment: any batched torchrl EnvBase whose observation carries a height map
# --------------------------------------------------------------------


class BumpyCorridorEnv(EnvBase):
    """Point robot at z = 0 on terrain ``h(x, y) = sum_j a_j exp(-|p - c_j|^2 / (2 sigma^2))``.

    Action (2,) in [-1, 1]: velocity (m/s). Reward per 0.1 s step: ``vx - 4 h(p)`` (run forward, around the
    bumps). Terminated when ``|y| > 2`` m (left the corridor), truncated after ``max_steps``. Each reset draws
    new bumps (x in [1, 20] m, |y| < 1.5 m, a in [0.1, 0.4] m, sigma 0.25 m) from the env's generator.
    """

    scan_shape = (17, 11)  # x forward, y left
    scan_resolution = 0.1
    scan_center_xy = (0.4, 0.0)

    def __init__(self, num_envs: int = 8, num_bumps: int = 24, max_steps: int = 100, seed: int = 0,
                 device: str = "cpu"):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_bumps, self.max_steps, self.dt = num_bumps, max_steps, 0.1
        n, f32 = num_envs, dict(dtype=torch.float32, device=self.device)
        length, width = self.scan_shape
        xs = self.scan_center_xy[0] + self.scan_resolution * (torch.arange(length, **f32) - (length - 1) / 2)
        ys = self.scan_center_xy[1] + self.scan_resolution * (torch.arange(width, **f32) - (width - 1) / 2)
        self._scan_xy = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1)  # (L, W, 2)
        self.pos, self.vel = torch.zeros(n, 2, **f32), torch.zeros(n, 2, **f32)
        self.steps = torch.zeros(n, dtype=torch.long, device=self.device)
        self.centers, self.amps = torch.zeros(n, num_bumps, 2, **f32), torch.zeros(n, num_bumps, **f32)
        self._gen = torch.Generator(device=self.device)
        self._set_seed(seed)
        flag = Categorical(2, shape=(n, 1), dtype=torch.bool, device=self.device)
        self.observation_spec = Composite(
            agent=Composite(observation=Unbounded((n, 3), device=self.device),
                            height_scan=Unbounded((n, length, width, 3), device=self.device), shape=(n,)),
            shape=(n,))
        self.action_spec = Bounded(-1.0, 1.0, shape=(n, 2), device=self.device)
        self.reward_spec = Unbounded((n, 1), device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=(n,))

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))

    def _height(self, xy: torch.Tensor) -> torch.Tensor:
        """Terrain height (m) at points ``xy`` (N, ..., 2) of each env's own terrain."""
        n = xy.shape[0]
        flat = xy.reshape(n, -1, 1, 2)
        d2 = (flat - self.centers[:, None]).square().sum(-1)  # (N, P, M)
        h = (self.amps[:, None] * torch.exp(-d2 / (2 * 0.25**2))).sum(-1)
        return h.reshape(xy.shape[:-1])

    def _observe(self) -> dict:
        points = self.pos[:, None, None] + self._scan_xy  # world xy of the scan points
        scan = torch.cat((self._scan_xy.expand(*points.shape), self._height(points)[..., None]), -1)
        obs = torch.cat((self.vel, self.pos[:, 1:]), -1)
        return {"agent": TensorDict(observation=obs, height_scan=scan, batch_size=self.batch_size)}

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        n = self.batch_size[0]
        mask = torch.ones(n, dtype=torch.bool, device=self.device)
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(n)
        u = torch.rand(n, self.num_bumps, 3, generator=self._gen, device=self.device)
        centers = torch.stack((1.0 + 19.0 * u[..., 0], 3.0 * u[..., 1] - 1.5), -1)
        self.centers = torch.where(mask[:, None, None], centers, self.centers)
        self.amps = torch.where(mask[:, None], 0.1 + 0.3 * u[..., 2], self.amps)
        self.pos = torch.where(mask[:, None], 0.0, self.pos)
        self.vel = torch.where(mask[:, None], 0.0, self.vel)
        self.steps = torch.where(mask, 0, self.steps)
        false = torch.zeros(n, 1, dtype=torch.bool, device=self.device)
        return TensorDict({**self._observe(), "done": false, "terminated": false, "truncated": false},
                          batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.vel = tensordict.get("action").clamp(-1.0, 1.0)
        self.pos = self.pos + self.vel * self.dt
        self.steps = self.steps + 1
        reward = self.vel[:, :1] - 4.0 * self._height(self.pos[:, None])
        terminated = self.pos[:, 1:].abs() > 2.0
        truncated = (self.steps >= self.max_steps)[:, None] & ~terminated
        return TensorDict({**self._observe(), "reward": reward, "done": terminated | truncated,
                           "terminated": terminated, "truncated": truncated}, batch_size=self.batch_size)


def make_env(num_envs: int, seed: int, device: str = "cpu") -> TransformedEnv:
    env = TransformedEnv(BumpyCorridorEnv(num_envs=num_envs, seed=seed, device=device))
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    return env


# ====================================================================
# Models: GLAD dropped in by keys, the rest as in torchrl's PPO example
# --------------------------------------------------------------------


def make_ppo_models(proof_env: EnvBase, seed: int = 0) -> tuple[ProbabilisticActor, TensorDictSequential]:
    obs_dim = proof_env.observation_spec[OBS_KEY].shape[-1]
    action_spec = proof_env.action_spec_unbatched
    with torch.random.fork_rng(devices=[]):  # seeded parameter init, global RNG untouched
        torch.manual_seed(seed)
        scan = MapGeometry(BumpyCorridorEnv.scan_shape, BumpyCorridorEnv.scan_resolution,
                           BumpyCorridorEnv.scan_center_xy)
        encoder = GLADEncoder(obs_dim, scan, k=16, seed=seed)
        # The critic shares the CNN and attention, owns its proprio projection and selects by hard top-K
        # (no Gumbel noise: GAE runs the critic under vmap, and the value must not be random).
        critic_encoder = encoder.with_proprio_dim(obs_dim, gumbel=False)
        emb = encoder.output_dim
        policy_mlp = MLP(in_features=obs_dim + emb, out_features=action_spec.shape[-1], num_cells=[64, 64],
                         activation_class=nn.Tanh)
        value_mlp = MLP(in_features=obs_dim + emb, out_features=1, num_cells=[64, 64],
                        activation_class=nn.Tanh)
    policy = TensorDictSequential(
        terrain_encoder_module(encoder, map_key=SCAN_KEY, proprio_key=OBS_KEY, out_key=EMBEDDING_KEY,
                               gumbel_noise_key=GUMBEL_KEY),
        TensorDictModule(policy_mlp, in_keys=[OBS_KEY, EMBEDDING_KEY], out_keys=["loc"]),
        TensorDictModule(AddStateIndependentNormalScale(action_spec.shape[-1], scale_lb=1e-8),
                         in_keys=["loc"], out_keys=["loc", "scale"]),
    )
    actor = ProbabilisticActor(
        policy, in_keys=["loc", "scale"], spec=action_spec, distribution_class=TanhNormal,
        distribution_kwargs={"low": action_spec.space.low, "high": action_spec.space.high, "tanh_loc": False},
        return_log_prob=True, default_interaction_type=ExplorationType.RANDOM)

    critic = TensorDictSequential(
        terrain_encoder_module(critic_encoder, map_key=SCAN_KEY, proprio_key=OBS_KEY,
                               out_key=CRITIC_EMBEDDING_KEY),
        ValueOperator(value_mlp, in_keys=[OBS_KEY, CRITIC_EMBEDDING_KEY]),
    )
    return actor, critic


# ====================================================================
# The PPO loop (structure of torchrl's ppo_mujoco.py)
# --------------------------------------------------------------------


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--steps-per-env", type=int, default=16)
    p.add_argument("--iterations", type=int, default=2)
    p.add_argument("--ppo-epochs", type=int, default=2)
    p.add_argument("--mini-batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    return p.parse_args(argv)


def main(argv=None) -> dict[str, float]:
    """Train; returns the last iteration's statistics (losses, rewards, deterministic-policy reward)."""
    args = parse_args(argv)
    # The script's output is its iteration lines: torchrl's INFO notes (e.g. on the replay buffer's
    # storage) go to stdout with ANSI colour codes.
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    torch.manual_seed(args.seed)  # torch.distributions samples the actions from the global generator
    frames_per_batch = args.num_envs * args.steps_per_env
    actor, critic = make_ppo_models(make_env(args.num_envs, args.seed, args.device), seed=args.seed)
    actor, critic = actor.to(args.device), critic.to(args.device)

    collector = Collector(make_env(args.num_envs, args.seed, args.device), actor,
                          frames_per_batch=frames_per_batch, total_frames=frames_per_batch * args.iterations,
                          device=args.device, auto_register_policy_transforms=False)
    data_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(frames_per_batch, device=args.device),
                                         sampler=SamplerWithoutReplacement(), batch_size=args.mini_batch_size)
    adv_module = GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False)
    loss_module = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2,
                              entropy_coeff=0.0, critic_coeff=1.0, normalize_advantage=True)
    # Actor and critic share the encoder's terrain modules: one optimiser over the deduplicated parameters.
    params = list({id(q): q for q in [*actor.parameters(), *critic.parameters()]}.values())
    optim = torch.optim.Adam(params, lr=args.lr, eps=1e-5)
    test_env = make_env(args.num_envs, args.seed + 1, args.device)

    stats: dict[str, float] = {}
    for i, data in enumerate(collector):
        for _ in range(args.ppo_epochs):
            with torch.no_grad():
                data = adv_module(data)
            data_buffer.extend(data.reshape(-1))
            for batch in data_buffer:
                with replay_gumbel_noise(actor):  # GLAD: the loss replays the rollout's top-K draws
                    loss = loss_module(batch)
                total = loss["loss_objective"] + loss["loss_critic"] + loss["loss_entropy"]
                optim.zero_grad()
                total.backward()
                nn.utils.clip_grad_norm_(params, 1.0)
                optim.step()
        update_batchnorm_stats(actor, data[SCAN_KEY])  # GLAD: BN statistics, after the epochs
        collector.update_policy_weights_()

        actor.eval()  # GLAD eval mode: hard top-K; with the distribution's mode below
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            test = test_env.rollout(32, actor, break_when_any_done=False)
        actor.train()
        done = data["next", "done"]
        ended = data["next", "episode_reward"][done]
        stats = {"iteration": i, "reward_per_step": data["next", "reward"].mean().item(),
                 "episodes_ended": ended.numel(),
                 **({"episode_reward": ended.mean().item()} if ended.numel() else {}),  # none: no mean
                 "loss_objective": loss["loss_objective"].item(), "loss_critic": loss["loss_critic"].item(),
                 "eval_reward_per_step": test["next", "reward"].mean().item()}
        print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in stats.items()))
    collector.shutdown()
    return stats


if __name__ == "__main__":
    main()
