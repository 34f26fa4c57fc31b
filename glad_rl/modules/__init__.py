"""Terrain encoders (GLAD, AME, AME-GC and the GLAD ablations) and the PPO actor-critic graph."""

from glad_rl.modules.actor_critic import (
    MLP_HIDDEN,
    CriticNet,
    compile_networks,
    make_actor_critic,
    terrain_encoder_module,
    update_batchnorm_stats,
)
from glad_rl.modules.attention import OneQueryAttention, sample_gumbel, straight_through_topk
from glad_rl.modules.encoders import (
    ENCODERS,
    AMEEncoder,
    AMEGCEncoder,
    GLADEncoder,
    TerrainEncoder,
    make_encoder,
    replay_gumbel_noise,
    set_autocast,
)
from glad_rl.modules.feature_cnn import FeatureCNN
from glad_rl.modules.map_holes import fill_map_holes, inject_map_holes

__all__ = [
    "AMEEncoder",
    "AMEGCEncoder",
    "CriticNet",
    "ENCODERS",
    "FeatureCNN",
    "GLADEncoder",
    "MLP_HIDDEN",
    "OneQueryAttention",
    "TerrainEncoder",
    "compile_networks",
    "fill_map_holes",
    "inject_map_holes",
    "make_actor_critic",
    "make_encoder",
    "replay_gumbel_noise",
    "sample_gumbel",
    "set_autocast",
    "straight_through_topk",
    "terrain_encoder_module",
    "update_batchnorm_stats",
]
