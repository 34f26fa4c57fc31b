"""G1 locomotion environment, its terrain curriculum, terrain and physics backends.

``G1LocomotionEnv``, ``make_env``, ``TerrainCurriculum`` and ``CurriculumEnv`` load on first use (PEP 562),
so that the torch-free :mod:`glad_rl.envs.config` (presets a recipe's ``--help`` lists) imports without
torch.
"""

from glad_rl._lazy import lazy_exports

_WHERE = {"G1LocomotionEnv": "locomotion", "make_env": "locomotion", "TerrainCurriculum": "curriculum",
          "CurriculumEnv": "curriculum"}

__all__ = sorted(_WHERE)
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
