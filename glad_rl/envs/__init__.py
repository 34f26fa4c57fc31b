"""G1 locomotion environment, terrain and physics backends.

``G1LocomotionEnv`` and ``make_env`` load on first use (PEP 562), so that the torch-free
:mod:`glad_rl.envs.config` (presets a recipe's ``--help`` lists) imports without torch.
"""

import importlib

__all__ = ["G1LocomotionEnv", "make_env"]


def __getattr__(name: str):
    if name in __all__:
        return getattr(importlib.import_module(f"{__name__}.locomotion"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
