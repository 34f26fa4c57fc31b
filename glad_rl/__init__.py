"""glad_rl: GLAD terrain encoders, a G1 perceptive-locomotion env on MuJoCo / MuJoCo-Warp, and TorchRL PPO."""

__version__ = "0.1.0"
