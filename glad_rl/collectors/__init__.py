"""Rollout collection for batched on-device envs."""

from glad_rl.collectors.rollout import RolloutCollector, TorchRLRollouts, make_torchrl_collector

COLLECTORS = ("torchrl", "lean")

__all__ = ["COLLECTORS", "RolloutCollector", "TorchRLRollouts", "make_torchrl_collector"]
