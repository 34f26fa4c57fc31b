"""Rollout collection for batched on-device envs (the classes load on first use, without torch before)."""

from glad_rl._lazy import lazy_exports

#: Collector names (``PPOConfig.collector``, ``--collector``): torchrl's ``Collector``, or the lean loop.
COLLECTORS = ("torchrl", "lean")

_WHERE = dict.fromkeys(("RolloutCollector", "TorchRLRollouts", "make_collector", "make_torchrl_collector"),
                       "rollout")
__all__ = ["COLLECTORS", *_WHERE]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
