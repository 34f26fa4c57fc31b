"""Assemble a :class:`PPOTrainer` from a :class:`TrainConfig`: env, actor-critic, logger, curriculum."""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.record.loggers import CSVLogger, Logger, TensorboardLogger
from torchrl.record.loggers.csv import CSVExperiment

from glad_rl.envs.config import MapConfig
from glad_rl.envs.observations import CRITIC_PROPRIO_DIM, PROPRIO_DIM
from glad_rl.envs.robots.g1 import NUM_JOINTS
from glad_rl.training.config import LOGGER_NAMES, TrainConfig
from glad_rl.training.distributed import Distributed
from glad_rl.training.trainer import PPOTrainer

# Where the normalisers write; the actor / critic read these instead of the raw observations.
NORM_KEYS = {"actor": ("proprio", "proprio_normalized", PROPRIO_DIM),
             "critic": ("critic_proprio", "critic_proprio_normalized", CRITIC_PROPRIO_DIM)}


def g1_actor_critic(encoder: str, map_config: MapConfig | None = None, *, action_dim: int = NUM_JOINTS,
                    **kwargs) -> tuple[ProbabilisticActor, ValueOperator]:
    """:func:`glad_rl.modules.make_actor_critic` sized for the G1 env from the sizes' owners: the actor's
    and critic's proprio (:mod:`glad_rl.envs.observations`), one action per joint (``g1.NUM_JOINTS``)
    and the map ``map_config`` (the env's ``MapConfig``; None: its defaults, the paper's map).
    ``kwargs`` go to ``make_actor_critic`` (keys, ``seed``, ``device``, encoder arguments)."""
    from glad_rl.modules import make_actor_critic

    return make_actor_critic(encoder, PROPRIO_DIM, CRITIC_PROPRIO_DIM, action_dim,
                             MapConfig() if map_config is None else map_config, **kwargs)


def env_map_config(env: EnvBase, cfg: TrainConfig) -> MapConfig:
    """The map ``env`` observes: a ``G1LocomotionEnv``'s own ``cfg.map`` (under any transforms), or for
    another env (a stand-in with the G1 env's specs) the map of the run's env config ``cfg.env``."""
    from glad_rl.envs import G1LocomotionEnv

    base = env.base_env if isinstance(env, TransformedEnv) else env
    if isinstance(base, G1LocomotionEnv):
        return base.cfg.map
    return cfg.env.map


#: The first row of every scalar CSV file.
CSV_HEADER = "iteration,value"


class _RunCSVExperiment(CSVExperiment):
    """torchrl's CSV experiment, except that it makes a folder only when it writes a file into it (torchrl's
    makes ``scalars/``, ``videos/`` and ``texts/`` up front, and training logs no videos), and that a new
    scalar file starts with the header row :data:`CSV_HEADER`."""

    def __init__(self, log_dir: str, *, video_format="pt", video_fps: int = 30):
        # torchrl's __init__ less its os.makedirs calls (its add_* methods make their own folders).
        self.scalars, self.videos_counter, self.text_counter = defaultdict(list), defaultdict(int), \
            defaultdict(int)
        self.log_dir, self.video_format, self.video_fps = log_dir, video_format, video_fps
        self.files = {}

    def add_scalar(self, name: str, value: float, global_step: int | None = None):
        path = Path(self.log_dir) / "scalars" / f"{name}.csv"
        if str(path) not in self.files and not (path.is_file() and path.stat().st_size > 0):
            path.parent.mkdir(parents=True, exist_ok=True)
            with path.open("a") as f:
                f.write(CSV_HEADER + "\n")
        super().add_scalar(name, value, global_step)


class RunCSVLogger(CSVLogger):
    """torchrl's CSVLogger writing ``<log_dir>/<exp_name>/scalars/<name>.csv`` with a header row, and no
    folder before its first file (see :class:`_RunCSVExperiment`)."""

    def _create_experiment(self) -> CSVExperiment:
        return _RunCSVExperiment(os.path.join(self.log_dir, self.exp_name), video_format=self.video_format,
                                 video_fps=self.video_fps)


def make_logger(cfg: TrainConfig) -> Logger:
    """:class:`RunCSVLogger` (``<out>/logs/scalars/<name>.csv``, rows ``iteration,value`` under a header) or
    torchrl's TensorboardLogger (``<out>/tb``)."""
    if cfg.logger == "csv":
        return RunCSVLogger(exp_name="logs", log_dir=str(Path(cfg.out)))
    if cfg.logger == "tensorboard":
        return TensorboardLogger(exp_name="tb", log_dir=str(Path(cfg.out)))
    raise ValueError(f"unknown logger {cfg.logger!r}; choose one of {LOGGER_NAMES}")


def build_trainer(cfg: TrainConfig, env: EnvBase | None = None, logger: Logger | None = None,
                  dist: Distributed | None = None) -> PPOTrainer:
    """Build the env (unless given), the encoder's actor-critic and the trainer for ``cfg``.

    ``dist``: this process's rank of a data-parallel run (:func:`glad_rl.training.distributed.
    init_distributed`). Each rank seeds its envs, RNGs and Gumbel draws with ``cfg.seed + rank``, runs
    ``cfg.num_envs`` envs on its own device, and starts from rank 0's parameters; only rank 0 makes
    a logger (``logger`` is ignored on the others).
    """
    from glad_rl.envs.curriculum import TerrainCurriculum

    cfg.validate()
    dist = Distributed() if dist is None else dist
    seed = cfg.seed + dist.rank
    # torch.distributions (the Gaussian policy's action samples) only draws from torch's default
    # generator; it is seeded here, and the trainer's checkpoints keep its state.
    torch.manual_seed(seed)
    if env is None:
        env = make_training_env(cfg, dist)
    actor, critic = g1_actor_critic(
        cfg.encoder, env_map_config(env, cfg), action_dim=env.action_spec.shape[-1],
        proprio_key=NORM_KEYS["actor"][1], critic_proprio_key=NORM_KEYS["critic"][1],
        seed=seed, device=env.device, init_action_std=cfg.ppo.init_action_std)
    curriculum = None
    if isinstance(env, TransformedEnv):
        transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
        curriculum = next((t for t in transforms if isinstance(t, TerrainCurriculum)), None)
    if not dist.is_main:
        logger = None
    elif logger is None:
        logger = make_logger(cfg)
    return PPOTrainer(cfg, env, actor, critic, NORM_KEYS, logger=logger, curriculum=curriculum, dist=dist)


def make_training_env(cfg: TrainConfig, dist: Distributed | None = None) -> EnvBase:
    """``make_env`` for ``cfg`` (its env config ``cfg.env``), with the ten-level ``TerrainCurriculum`` on the
    curriculum layout and, with ``cfg.init_at_random_ep_len``, random episode clocks on every full reset.

    With ``dist``, rank r builds on its own device (``cuda:LOCAL_RANK``) with seed ``cfg.seed + r``: its
    own terrain layout draw, spawns, commands and curriculum draws.
    """
    from glad_rl.envs import make_env
    from glad_rl.envs.curriculum import CurriculumEnv, TerrainCurriculum

    dist = Distributed() if dist is None else dist
    seed = cfg.seed + dist.rank
    # No per-step action check (a host sync on the GPU): a non-finite action is in the rollout, whose
    # check stops the run before the optimiser step (PPOTrainer.train_iteration).
    env = make_env(backend=cfg.backend, num_envs=cfg.num_envs, terrain=cfg.terrain,
                   device=str(dist.device_for(cfg.device)), seed=seed, config=cfg.env, check_action=False)
    env.random_episode_clock = cfg.init_at_random_ep_len
    if cfg.terrain is None:
        env = CurriculumEnv(env, TerrainCurriculum(env.scene.num_levels, env.scene.tile_size, seed=seed))
    return env
