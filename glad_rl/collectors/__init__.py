"""Rollout collection for batched on-device envs (the classes load on first use, without torch before)."""

import importlib

#: Collector names (``PPOConfig.collector``, ``--collector``): torchrl's ``Collector``, or the lean loop.
COLLECTORS = ("torchrl", "lean")

__all__ = ["COLLECTORS", "RolloutCollector", "TorchRLRollouts", "make_collector", "make_torchrl_collector"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module(f"{__name__}.rollout"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
