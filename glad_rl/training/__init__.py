"""PPO training: typed configs, the trainer, checkpoints, the observation normaliser."""

from glad_rl.training.adaptive_lr import AdaptiveKLSchedule, gaussian_kl
from glad_rl.training.build import NORM_KEYS, build_trainer, make_logger, make_training_env
from glad_rl.training.checkpoint import load_checkpoint, save_checkpoint
from glad_rl.training.config import BACKEND_NAMES, LOGGER_NAMES, PPOConfig, TrainConfig, small_demo_config
from glad_rl.training.distributed import Distributed, init_distributed
from glad_rl.training.normalizer import RunningObsNorm
from glad_rl.training.policy import load_policy
from glad_rl.training.trainer import NonFiniteError, PPOTrainer

__all__ = ["AdaptiveKLSchedule", "BACKEND_NAMES", "Distributed", "LOGGER_NAMES", "NORM_KEYS",
           "NonFiniteError", "PPOConfig", "PPOTrainer", "RunningObsNorm", "TrainConfig", "build_trainer",
           "gaussian_kl", "init_distributed", "load_checkpoint", "load_policy", "make_logger",
           "make_training_env", "save_checkpoint", "small_demo_config"]
