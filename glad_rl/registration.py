"""Gymnasium registration of the G1 terrain env (runs on ``import glad_rl``; cheap: entry points are strings).

``gymnasium.make(ENV_ID, stage=..., terrain=..., backend=..., device=..., seed=..., **env_overrides)`` and
``gymnasium.make_vec(ENV_ID, num_envs=N, ...)``. Without importing glad_rl first, name the module in the id:
``gymnasium.make("glad_rl:glad_rl/G1Terrain-v0")`` (gymnasium 1.x has no plugin entry points).
"""

import gymnasium

ENV_ID = "glad_rl/G1Terrain-v0"

__all__ = ["ENV_ID", "register_gymnasium_envs"]


def register_gymnasium_envs() -> None:
    """Register :data:`ENV_ID` once (no time limit wrapper: the env truncates at ``episode_length_s``)."""
    if ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=ENV_ID,
        entry_point="glad_rl.envs.gymnasium_env:make_gym_env",
        vector_entry_point="glad_rl.envs.gymnasium_env:make_gym_vector_env",
    )
