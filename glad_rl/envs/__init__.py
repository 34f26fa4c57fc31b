"""G1 locomotion environment, its terrain curriculum, terrain and physics backends.

``G1LocomotionEnv``, ``make_env`` and ``TerrainCurriculum`` load on first use (PEP 562), so that the
torch-free :mod:`glad_rl.envs.config` (presets a recipe's ``--help`` lists) imports without torch.
"""

import importlib

_WHERE = {"G1LocomotionEnv": "locomotion", "make_env": "locomotion", "TerrainCurriculum": "curriculum"}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
