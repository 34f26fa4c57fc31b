"""PPO training: typed configs, the trainer, checkpoints, the observation normaliser.

Names load on first use (PEP 562), so that :mod:`glad_rl.training.config`, all the recipe's ``--help``
reads, imports without torch.
"""

from glad_rl._lazy import lazy_exports

_WHERE = {
    "gaussian_kl": "kl",
    "NORM_KEYS": "build", "build_trainer": "build", "g1_actor_critic": "build", "make_logger": "build",
    "make_training_env": "build",
    "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
    "BACKEND_NAMES": "config", "ConfigError": "config", "LOGGER_NAMES": "config", "PPOConfig": "config",
    "TrainConfig": "config", "small_demo_config": "config",
    "Distributed": "distributed", "init_distributed": "distributed",
    "RunningObsNorm": "normalizer",
    "checkpoint_env_config": "trained_policy", "checkpoint_train_config": "trained_policy",
    "load_policy": "trained_policy",
    "NonFiniteError": "trainer", "PPOTrainer": "trainer",
}

__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
