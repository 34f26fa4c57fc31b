"""GLAD on the G1 env, trained by torchrl's own ``torchrl.trainers.algorithms.PPOTrainer``.

The actor-critic is ours (``g1_actor_critic``: GLAD encoder shared by an ELU actor and critic), the env is
ours (``make_env``: the G1 on flat ground, here with a coarse 17 x 11 map); everything that trains is
torchrl's: ``Collector``, ``ClipPPOLoss``, ``GAE``, a replay buffer with ``SamplerWithoutReplacement``,
and ``PPOTrainer``'s loop, hooks and gradient clipping. GLAD's two PPO steps ride on the trainer's hooks
(:class:`GLADHooks`): the loss replays the rollout's Gumbel top-K draws (so the first ratio is exactly 1),
and the BatchNorm statistics follow the collected maps once per batch, after the epochs.

Left out against ``glad_rl.training.PPOTrainer``: the observation normaliser, the adaptive learning rate
(``KLAdaptiveLR.step`` needs each minibatch's KL; the trainer's ``lr_scheduler`` hook steps once per batch
without arguments), the terrain curriculum, checkpoints and the data-parallel ranks.

    python examples/glad_with_torchrl_trainer.py                 # 3 iterations, 4 robots x 16 steps, CPU
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import warnings

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE
from torchrl.trainers import TrainerHookBase
from torchrl.trainers.algorithms import PPOTrainer

from glad_rl.envs import make_env
from glad_rl.modules import replay_gumbel_noise, update_batchnorm_stats
from glad_rl.training import g1_actor_critic

COARSE_MAP = {"length_points": 17, "width_points": 11, "resolution": 0.1, "x_offset": 0.4}


class GLADHooks(TrainerHookBase):
    """GLAD's PPO steps as torchrl trainer hooks.

    ``pre_optim_steps`` enters :func:`replay_gumbel_noise` (every loss pass re-uses the rollout's draws) and
    ``post_steps`` leaves it, so the collector draws fresh noise; ``post_steps_log``, the first hook after
    the epochs that receives the collected batch, runs :func:`update_batchnorm_stats` on its maps.
    """

    def __init__(self, actor: torch.nn.Module, map_key="height_map"):
        self.actor, self.map_key = actor, map_key
        self._replay = contextlib.ExitStack()

    def enter_replay(self) -> None:
        self._replay.enter_context(replay_gumbel_noise(self.actor))

    def leave_replay(self) -> None:
        self._replay.close()

    def update_batchnorm(self, batch: TensorDictBase) -> None:
        update_batchnorm_stats(self.actor, batch.get(self.map_key))

    def register(self, trainer, name: str = "glad") -> None:
        trainer.register_op("pre_optim_steps", self.enter_replay)
        trainer.register_op("post_steps", self.leave_replay)
        trainer.register_op("post_steps_log", self.update_batchnorm)

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state_dict: dict) -> None:
        """Nothing to restore: the hook keeps no state of its own (the BN statistics are the actor's)."""


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--steps-per-env", type=int, default=16)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--minibatch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args(argv)


def make_trainer(args: argparse.Namespace) -> PPOTrainer:
    """torchrl's PPOTrainer over our env and modules, with :class:`GLADHooks` registered."""
    torch.manual_seed(args.seed)  # torch.distributions samples the actions from the global generator
    env = make_env(num_envs=args.num_envs, terrain="flat", seed=args.seed, **COARSE_MAP)
    actor, critic = g1_actor_critic("glad", env.cfg.map, action_dim=env.action_spec.shape[-1], k=8,
                                    seed=args.seed, critic_max_rows=None)
    frames = args.num_envs * args.steps_per_env
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * args.iterations,
                          # The policy is feed-forward: it needs no InitTracker or other policy transforms.
                          auto_register_policy_transforms=False)
    loss = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=True)
    # Actor and critic share the encoder: one optimiser over the deduplicated parameters.
    params = list({id(q): q for q in [*actor.parameters(), *critic.parameters()]}.values())
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(),
                                    batch_size=min(args.minibatch_size, frames))
    with warnings.catch_warnings():  # the trainer's notes: "experimental", and its own hooks' future stages
        warnings.filterwarnings("ignore", message=".*experimental/prototype", category=UserWarning)
        warnings.filterwarnings("ignore", message="The '.*' hook stage will be", category=FutureWarning)
        trainer = PPOTrainer(
            collector=collector, total_frames=frames * args.iterations, frame_skip=1,
            optim_steps_per_batch=None, loss_module=loss, optimizer=torch.optim.Adam(params, lr=args.lr),
            replay_buffer=buffer, gae=GAE(gamma=0.99, lmbda=0.95, value_network=critic, average_gae=False),
            num_epochs=args.epochs, clip_norm=1.0, progress_bar=False, log_interval=0)
    GLADHooks(actor).register(trainer)
    return trainer


def main(argv=None) -> list[dict[str, float]]:
    """Train; returns the average losses of each iteration (a list of dicts of floats)."""
    args = parse_args(argv)
    logging.getLogger("torchrl").setLevel(logging.WARNING)
    trainer = make_trainer(args)
    history: list[dict[str, float]] = []

    def record(optim_steps: int, average_losses: TensorDictBase | None) -> None:
        stats = {k: float(v) for k, v in average_losses.items() if v.numel() == 1}
        history.append(stats)
        print(f"iteration={len(history) - 1} " + " ".join(f"{k}={v:.4g}" for k, v in sorted(stats.items())))

    trainer.register_op("post_optim_complete_log", record)
    trainer.train()
    return history


if __name__ == "__main__":
    main()
