"""Rollout collection for batched on-device envs."""

from glad_rl.collectors.rollout import RolloutCollector, make_torchrl_collector

__all__ = ["RolloutCollector", "make_torchrl_collector"]
