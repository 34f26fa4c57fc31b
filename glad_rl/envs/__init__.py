"""G1 locomotion environment, terrain and physics backends."""

from glad_rl.envs.locomotion import G1LocomotionEnv, make_env

__all__ = ["G1LocomotionEnv", "make_env"]
