"""Checkpoint -> ready-to-run policy in one call (for evaluation and rendering)."""

from __future__ import annotations

import os

import torch
from tensordict.nn import ProbabilisticTensorDictSequential

from glad_rl.envs.config import EnvConfig, env_config_from_dict
from glad_rl.training.build import NORM_KEYS, g1_actor_critic
from glad_rl.training.checkpoint import load_checkpoint
from glad_rl.training.config import TrainConfig
from glad_rl.training.normalizer import RunningObsNorm


def checkpoint_env_config(checkpoint: str | os.PathLike | dict) -> EnvConfig:
    """The env configuration a checkpoint (a path, or a state from :func:`load_checkpoint`) was trained in,
    exactly as it was saved, whatever today's defaults are (a version-1 or -2 file's is re-derived by
    :func:`load_checkpoint`, which notes so)."""
    state = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    return env_config_from_dict(state["env_config"])


def checkpoint_train_config(checkpoint: str | os.PathLike | dict) -> TrainConfig:
    """The run configuration of a checkpoint (a path or a loaded state), its env from
    :func:`checkpoint_env_config`."""
    state = checkpoint if isinstance(checkpoint, dict) else load_checkpoint(checkpoint)
    return TrainConfig.from_dict({**state["config"], "env": state["env_config"]})


def load_policy(path: str | os.PathLike, device: str | torch.device = "cpu", encoder: str | None = None,
                **encoder_kwargs) -> ProbabilisticTensorDictSequential:
    """The trained actor with its frozen observation normaliser in front, in eval mode.

    Reads ``"proprio"`` (..., 96) and ``"height_map"`` (..., 33, 21, 3) from a TensorDict and writes
    ``"action"`` (..., 29); eval mode gives GLAD's deterministic hard top-K, and under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` the action is the Gaussian's mean. The
    normaliser never updates here (only the trainer calls ``update``). ``encoder`` (optional) is
    checked against the checkpoint's; ``encoder_kwargs`` (e.g. ``k``) go to the encoder constructor.
    The encoder is built for the map of the env the checkpoint was trained in
    (:func:`checkpoint_env_config`).
    """
    state = load_checkpoint(path, encoder=encoder)
    raw, norm_key, dim = NORM_KEYS["actor"]
    actor, _ = g1_actor_critic(state["encoder"], checkpoint_env_config(state).map,
                               action_dim=int(state["action_dim"]), proprio_key=norm_key,
                               critic_proprio_key=NORM_KEYS["critic"][1], device=device, **encoder_kwargs)
    actor.load_state_dict(state["actor"])
    norm = RunningObsNorm([raw], [norm_key], [(dim,)]).to(device)
    norm.load_state_dict(state["actor_norm"])
    policy = ProbabilisticTensorDictSequential(norm, *actor.module, return_composite=False)
    return policy.eval()
