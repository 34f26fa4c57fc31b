"""Terrain encoders (GLAD, AME, AME-GC and the GLAD ablations) and the PPO actor-critic graph.

Names load on first use (PEP 562), so that :data:`ENCODER_VARIANTS` / :data:`ENCODER_NAMES` (the choices
a recipe's ``--help`` lists) import without torch.
"""

from glad_rl._lazy import lazy_exports

#: Terrain encoder name -> (class of :mod:`glad_rl.modules.encoders`, its keyword arguments): the
#: paper's GLAD, its two ablations, AME and AME-GC. :data:`ENCODERS` holds the constructors.
ENCODER_VARIANTS = {
    "ame": ("AMEEncoder", {}),
    "ame_gc": ("AMEGCEncoder", {}),
    "glad": ("GLADEncoder", {}),
    "glad_no_global": ("GLADEncoder", {"global_branch": False}),
    "glad_no_local": ("GLADEncoder", {"local_branch": False}),
}
ENCODER_NAMES = tuple(ENCODER_VARIANTS)

_WHERE = {
    "MLP_HIDDEN": "actor_critic", "CriticNet": "actor_critic", "compile_networks": "actor_critic",
    "make_actor_critic": "actor_critic", "terrain_encoder_module": "actor_critic",
    "update_batchnorm_stats": "actor_critic",
    "OneQueryAttention": "attention", "sample_gumbel": "attention", "straight_through_topk": "attention",
    "ENCODERS": "encoders", "AMEEncoder": "encoders", "AMEGCEncoder": "encoders", "GLADEncoder": "encoders",
    "TerrainEncoder": "encoders", "make_encoder": "encoders", "replay_gumbel_noise": "encoders",
    "set_autocast": "encoders",
    "FeatureCNN": "feature_cnn",
    "MapGeometry": "geometry",
    "fill_map_holes": "map_holes", "inject_map_holes": "map_holes",
}

__all__ = sorted([*_WHERE, "ENCODER_NAMES", "ENCODER_VARIANTS"])
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)
