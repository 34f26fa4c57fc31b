"""glad_rl: GLAD terrain encoders, a G1 perceptive-locomotion env on MuJoCo / MuJoCo-Warp, and TorchRL PPO."""

from glad_rl.registration import ENV_ID, register_gymnasium_envs

__version__ = "0.1.0"
__all__ = ["ENV_ID", "register_gymnasium_envs"]

register_gymnasium_envs()
