"""Actor-critic graph: a shared terrain encoder feeding separate actor and critic ELU MLPs.

PPO consistency (the importance ratio is exactly 1 before the first gradient step):

- **Gumbel noise.** In training mode the actor's GLAD top-K uses Gumbel-perturbed scores. The encoder's
  TensorDictModule writes the noise it used to ``gumbel_noise_key`` (shape ``(*batch, N)``) next to the
  action. Inside :func:`replay_gumbel_noise` it re-uses that stored entry instead of drawing: wrap the PPO
  loss in it, and ``ClipPPOLoss``'s re-run of the actor sees the rollout's exact selection. Outside it
  (rollouts) fresh noise is drawn every call; this must be the default because torchrl's ``step_mdp``
  (``keep_other=True``) carries a step's policy outputs, the noise included, into the next step's input.
  Keep the actor in ``train()`` for rollout and update; ``eval()`` gives deterministic hard top-K.
- **Critic.** The critic shares the encoder's modules but selects by hard top-K in every mode: the value
  is then a deterministic function of the state, so GAE (which runs the critic under ``vmap``, where
  random draws are refused), value clipping and the value loss all see the same value, and the Gumbel
  perturbation stays what it is for: exploration over the subsets the *policy* attends to.
- **BatchNorm.** :class:`FeatureCNN`'s BN layers always normalise with running statistics, so rollout and
  loss compute the same function. The statistics track the data through :func:`update_batchnorm_stats`,
  a no-grad forward with batch statistics: call it once per PPO iteration *after* the epochs on the
  collected batch (before them, and the loss would no longer match the rollout).

Other choices: action distribution ``IndependentNormal`` with a learned state-independent std
(``exp`` of a parameter initialised to 0, i.e. std 1 as rsl_rl's ``init_noise_std=1.0``); the policy and
value MLPs read ``concat(proprio, terrain_embedding)``.
"""

from __future__ import annotations

import math

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor, ValueOperator

from glad_rl.modules.attention import OneQueryAttention
from glad_rl.modules.encoders import ENCODERS, TerrainEncoder, make_encoder
from glad_rl.modules.feature_cnn import FeatureCNN
from glad_rl.modules.geometry import MapGeometry

MLP_HIDDEN = (512, 256, 128)
"""Actor and critic hidden sizes, ELU (paper, "Network Hyperparameters")."""


def terrain_encoder_module(
    encoder: TerrainEncoder,
    map_key="height_map",
    proprio_key="proprio",
    out_key="terrain_embedding",
    gumbel_noise_key="gumbel_noise",
) -> TensorDictModule:
    """Wrap ``encoder`` as a TensorDictModule reading ``map_key``, ``proprio_key`` and writing ``out_key``.

    Encoders that draw Gumbel noise also write the noise they used to ``gumbel_noise_key`` (zeros in eval
    mode) and read it back (``strict=False``: absent gives None) for replay inside
    :func:`replay_gumbel_noise`.
    """
    if encoder.uses_gumbel:
        return TensorDictModule(
            encoder,
            in_keys=[map_key, proprio_key, gumbel_noise_key],
            out_keys=[out_key, gumbel_noise_key],
            method="encode",
        )
    return TensorDictModule(encoder, in_keys=[map_key, proprio_key], out_keys=[out_key])


class CriticNet(nn.Module):
    """Value network: terrain encoder + ELU MLP over ``concat(proprio, embedding)`` -> value (..., 1).

    Without autograd (GAE over a whole rollout: 98,304 rows, doubled by GAE's vmap over root and next)
    the rows are processed in chunks of ``max_rows`` so activation memory stays bounded (AME's 693
    features x 64 channels are 177 kB per row in fp32); with autograd, chunking would save nothing.
    """

    def __init__(self, encoder: TerrainEncoder, mlp: nn.Module, max_rows: int | None = 16384) -> None:
        super().__init__()
        if max_rows is not None and max_rows < 1:
            raise ValueError(f"max_rows must be >= 1 or None, got {max_rows}")
        self.encoder = encoder
        self.mlp = mlp
        self.max_rows = max_rows

    def forward(self, height_map: torch.Tensor, proprio: torch.Tensor) -> torch.Tensor:
        lead = height_map.shape[:-3]
        rows = lead.numel()
        if torch.is_grad_enabled() or self.max_rows is None or rows <= self.max_rows:
            return self.mlp(proprio, self.encoder(height_map, proprio))
        maps = height_map.reshape(rows, *height_map.shape[-3:]).split(self.max_rows)
        props = proprio.reshape(rows, proprio.shape[-1]).split(self.max_rows)
        values = [self.mlp(p, self.encoder(m, p)) for m, p in zip(maps, props, strict=True)]
        return torch.cat(values).reshape(*lead, 1)


def make_actor_critic(
    encoder: str,
    actor_proprio_dim: int,
    critic_proprio_dim: int,
    action_dim: int,
    map_geometry: MapGeometry,
    *,
    proprio_key="proprio",
    map_key="height_map",
    critic_proprio_key="critic_proprio",
    critic_map_key="critic_height_map",
    action_key="action",
    embedding_key="terrain_embedding",
    gumbel_noise_key="gumbel_noise",
    value_key="state_value",
    seed: int = 42,
    device: torch.device | str | None = None,
    critic_max_rows: int | None = 16384,
    init_action_std: float = 1.0,
    **encoder_kwargs,
) -> tuple[ProbabilisticActor, ValueOperator]:
    """Build the PPO actor and critic around one shared terrain encoder.

    Actor: ``map_key`` (..., L, W, 3), ``proprio_key`` (..., actor_proprio_dim) -> ``embedding_key``,
    ``"loc"``, ``"scale"``, ``action_key`` (..., action_dim) and its log-probability ``"action_log_prob"``
    (...,). Critic: ``critic_map_key``, ``critic_proprio_key`` (..., critic_proprio_dim) -> ``value_key``
    (..., 1). No size has a default here: the env owns them (for the G1 env, 96 / 99 in
    ``glad_rl.envs.observations``, 29 joints, the ``MapConfig`` in ``glad_rl.envs.config``), and
    ``glad_rl.training.build.g1_actor_critic`` passes them. Both share the CNN and
    attention (one set of parameters); each has its own proprioceptive projection and ELU MLP
    [512, 256, 128] (paper, "Network Hyperparameters"). The actor writes the Gumbel noise it used to
    ``gumbel_noise_key`` (GLAD variants with the local branch); the critic draws none (module doc).

    Args:
        encoder: one of :data:`ENCODERS` (glad, ame, ame_gc, glad_no_global, glad_no_local).
        actor_proprio_dim, critic_proprio_dim, action_dim: the proprio vectors' and the action's sizes.
        map_geometry: the layout of both maps (a :class:`~glad_rl.modules.geometry.MapGeometry` or the
            env's ``MapConfig``).
        seed: seeds parameter initialisation (under a forked RNG, global state untouched) and the Gumbel
            generator (paper: seed 42 for everything).
        critic_max_rows: rows per chunk of a no-grad critic pass (:class:`CriticNet`; None: no chunking).
        init_action_std: the action std the policy starts from, in policy units (rsl_rl's
            ``init_noise_std``, 1.0).
        encoder_kwargs: forwarded to the encoder constructor (e.g. ``k``, ``num_heads``, ``embed_dim``).
    """
    if encoder not in ENCODERS:
        raise ValueError(f"unknown encoder {encoder!r}; valid: {sorted(ENCODERS)}")
    if not init_action_std > 0:
        raise ValueError(f"init_action_std must be > 0, got {init_action_std!r}")
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        actor_encoder = make_encoder(encoder, actor_proprio_dim, map_geometry, seed=seed, **encoder_kwargs)
        critic_encoder = actor_encoder.with_proprio_dim(critic_proprio_dim, gumbel=False)
        emb = actor_encoder.output_dim
        hidden = list(MLP_HIDDEN)
        policy_mlp = MLP(actor_proprio_dim + emb, action_dim, num_cells=hidden, activation_class=nn.ELU)
        value_mlp = MLP(critic_proprio_dim + emb, 1, num_cells=hidden, activation_class=nn.ELU)
        scale = AddStateIndependentNormalScale(action_dim, scale_mapping="exp",
                                               init_value=math.log(init_action_std))
    backbone = TensorDictSequential(
        terrain_encoder_module(actor_encoder, map_key, proprio_key, embedding_key, gumbel_noise_key),
        TensorDictModule(policy_mlp, in_keys=[proprio_key, embedding_key], out_keys=["loc"]),
        TensorDictModule(scale, in_keys=["loc"], out_keys=["loc", "scale"]),
    )
    actor = ProbabilisticActor(
        backbone,
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        distribution_class=IndependentNormal,
        return_log_prob=True,
    )
    critic = ValueOperator(
        CriticNet(critic_encoder, value_mlp, critic_max_rows),
        in_keys=[critic_map_key, critic_proprio_key],
        out_keys=[value_key],
    )
    if device is not None:
        actor.to(device)
        critic.to(device)
    return actor, critic


def update_batchnorm_stats(
    module: nn.Module, height_map: torch.Tensor, max_samples: int | None = 16384
) -> None:
    """Momentum-update the BN running statistics of every :class:`FeatureCNN` inside ``module``.

    ``height_map`` (..., L, W, 3) is flattened over its leading dims; at most ``max_samples`` evenly strided
    samples are used (None: all). Call once per PPO iteration, after the update epochs (see module doc).
    """
    if max_samples is not None and max_samples < 1:
        raise ValueError(f"max_samples must be >= 1 or None, got {max_samples}")
    cnns = {id(m): m for m in module.modules() if isinstance(m, FeatureCNN)}
    if not cnns:
        raise ValueError(f"{type(module).__name__} contains no FeatureCNN")
    flat = height_map.reshape(-1, *height_map.shape[-3:])
    if max_samples is not None and flat.shape[0] > max_samples:
        flat = flat[:: flat.shape[0] // max_samples][:max_samples]
    for cnn in cnns.values():
        cnn.update_running_stats(flat)


def compile_networks(*modules: nn.Module, **compile_kwargs) -> int:
    """``torch.compile`` in place (``nn.Module.compile``) the tensor-heavy blocks inside ``modules``: every
    :class:`FeatureCNN`, :class:`OneQueryAttention` and torchrl ``MLP``, each once (actor and critic share
    theirs). The blocks are pure tensor code (no generators, no host reads), so each compiles whole; the
    glue between them (top-K, gathers, the TensorDict plumbing) stays eager. Parameters and state-dict
    keys do not change. ``compile_kwargs`` go to ``torch.compile`` (default ``dynamic=True``: rollout,
    minibatch and critic-chunk batch sizes share one graph). Returns how many blocks were compiled."""
    compile_kwargs = {"dynamic": True, **compile_kwargs}
    blocks = {id(m): m for module in modules for m in module.modules()
              if isinstance(m, FeatureCNN | OneQueryAttention | MLP)}
    for block in blocks.values():
        block.compile(**compile_kwargs)
    return len(blocks)
