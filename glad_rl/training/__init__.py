"""PPO training: typed configs, the trainer, checkpoints, the observation normaliser.

Names load on first use (PEP 562), so that :mod:`glad_rl.training.config`, all the recipe's ``--help``
reads, imports without torch.
"""

import importlib

_WHERE = {
    "AdaptiveKLSchedule": "adaptive_lr", "gaussian_kl": "adaptive_lr",
    "NORM_KEYS": "build", "build_trainer": "build", "make_logger": "build", "make_training_env": "build",
    "load_checkpoint": "checkpoint", "save_checkpoint": "checkpoint",
    "BACKEND_NAMES": "config", "ConfigError": "config", "LOGGER_NAMES": "config", "PPOConfig": "config",
    "TrainConfig": "config", "small_demo_config": "config",
    "Distributed": "distributed", "init_distributed": "distributed",
    "RunningObsNorm": "normalizer",
    "load_policy": "trained_policy",
    "NonFiniteError": "trainer", "PPOTrainer": "trainer",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name not in _WHERE:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)


def __dir__() -> list[str]:
    return __all__
