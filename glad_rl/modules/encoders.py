"""Terrain encoders: GLAD (paper, "Global-Local Terrain Encoding"), its two ablations, AME and AME-GC.

Every encoder is built for one map layout (``map_geometry``: a :class:`MapGeometry` or the env's
``MapConfig``, no default) and maps an elevation map ``(..., L, W, 3)`` of that layout (the G1 env's:
33 x 21) and a proprioceptive vector ``(..., P)`` to a terrain embedding ``(..., output_dim)``;
``forward(map, proprio, return_attention=False)`` optionally also returns a dict of attention internals.
Corresponding components are identical across encoders (paper, "Baselines and Ablations"): the same
:class:`FeatureCNN`, a linear proprioceptive projection to D, and the same :class:`OneQueryAttention`
(16 heads, standard output projection, no dropout/norm/residual).
"""

from __future__ import annotations

import contextlib
import copy
import functools

import torch
import torch.nn.functional as F
from torch import nn

from glad_rl.modules import ENCODER_VARIANTS
from glad_rl.modules.attention import OneQueryAttention, sample_gumbel, straight_through_topk
from glad_rl.modules.feature_cnn import FeatureCNN
from glad_rl.modules.geometry import MapGeometry
from glad_rl.modules.validation import check_proprio


class TerrainEncoder(nn.Module):
    """Base class: the CNN, the proprioceptive projection, input checks and the Gumbel generator.

    Attributes:
        cnn: the :class:`FeatureCNN`; ``cnn.feature_xy`` (N, 2) gives the features' nominal base-frame xy.
        map_geometry: the :class:`MapGeometry` of the maps it reads (its CNN's).
        proprio_proj: ``Linear(proprio_dim, D)`` without activation (paper, "Network Hyperparameters"),
            or None when the encoder never reads the proprioception.
        output_dim: size of the terrain embedding.
        uses_gumbel: whether ``forward`` draws Gumbel noise in training mode.
        replay_noise: while True, :meth:`encode` re-uses the stored noise it is given (PPO update).
        autocast_dtype: None (float32), or the dtype (``torch.bfloat16``) the encoder computes in under
            ``torch.autocast``; its embedding is returned as float32 either way (:func:`set_autocast`).
    """

    uses_gumbel = False

    def __init__(self, proprio_dim: int, cnn: FeatureCNN, uses_proprio: bool = True, seed: int = 0) -> None:
        super().__init__()
        if proprio_dim < 1:
            raise ValueError(f"proprio_dim must be >= 1, got {proprio_dim}")
        self.proprio_dim = proprio_dim
        self.embed_dim = cnn.embed_dim
        self.cnn = cnn
        self.proprio_proj = nn.Linear(proprio_dim, self.embed_dim) if uses_proprio else None
        self.seed = seed
        self._generators: dict[torch.device, torch.Generator] = {}
        self.replay_noise = False
        self.autocast_dtype: torch.dtype | None = None

    def _precision(self, device: torch.device):
        """The context the encoder computes in: autocast to :attr:`autocast_dtype`, or nothing."""
        if self.autocast_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(torch.device(device).type, dtype=self.autocast_dtype)

    @property
    def num_features(self) -> int:
        return self.cnn.num_features

    @property
    def map_geometry(self) -> MapGeometry:
        return self.cnn.map_geometry

    @property
    def top_k(self) -> int | None:
        """K of the encoder's top-K feature selection (settable at inference), or None when it attends to
        every feature."""
        return None

    def with_proprio_dim(self, proprio_dim: int, gumbel: bool | None = None) -> TerrainEncoder:
        """A twin that shares every terrain module (CNN, scores, query, attention) but owns a fresh
        ``Linear(proprio_dim, D)`` projection: how actor (96) and critic (99) share one encoder.
        ``gumbel=False`` makes the twin use hard top-K in every mode (None: as this encoder)."""
        twin = copy.copy(self)
        twin._parameters = dict(self._parameters)
        twin._buffers = dict(self._buffers)
        twin._modules = dict(self._modules)
        twin.proprio_dim = proprio_dim
        if gumbel is not None:
            twin.uses_gumbel = self.uses_gumbel and gumbel
        if self.proprio_proj is not None:
            ref = self.proprio_proj.weight
            twin.proprio_proj = nn.Linear(proprio_dim, self.embed_dim, device=ref.device, dtype=ref.dtype)
        return twin

    def draw_gumbel(self, batch_shape: torch.Size, device: torch.device) -> torch.Tensor:
        """Gumbel(0, 1) noise ``(*batch_shape, N)`` from this encoder's seeded per-device generator."""
        device = torch.device(device)
        gen = self._generators.get(device)
        if gen is None:
            gen = torch.Generator(device=device)
            gen.manual_seed(self.seed)
            self._generators[device] = gen
        return sample_gumbel((*batch_shape, self.num_features), gen, device)

    def get_extra_state(self) -> dict[str, torch.Tensor]:
        """Gumbel generator states by device, saved in ``state_dict()`` so a checkpoint resumes the draws."""
        return {str(device): gen.get_state() for device, gen in self._generators.items()}

    def set_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore the saved generators; states of CUDA devices this machine lacks (a GPU run evaluated
        on a CPU) are dropped, so draws there would restart from ``seed``."""
        self._generators.clear()  # twins share this dict, so both resume
        for device, gen_state in state.items():
            if torch.device(device).type == "cuda" and not torch.cuda.is_available():
                continue
            gen = torch.Generator(device=device)
            gen.set_state(gen_state)
            self._generators[torch.device(device)] = gen

    def _features(self, height_map: torch.Tensor, proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flattened CNN features (B, N, D) and proprio (B, P); checks shapes."""
        feats = self.cnn(height_map)
        check_proprio(proprio, self.proprio_dim, height_map.shape[:-3])
        return feats.reshape(-1, *feats.shape[-2:]), proprio.reshape(-1, self.proprio_dim)

    @staticmethod
    def _unflatten(lead: torch.Size, out: torch.Tensor, attention: dict[str, torch.Tensor] | None):
        out = out.reshape(*lead, out.shape[-1])
        if attention is None:
            return out
        return out, {key: val.reshape(*lead, *val.shape[1:]) for key, val in attention.items()}


class GLADEncoder(TerrainEncoder):
    """GLAD: global attention pooling + Gumbel top-K saliency sparsification + state-conditioned MHA.

    Paper, "Global-Local Attention Decomposition", with the defaults of "Network Hyperparameters":
    D = 64, K = 32 retained features, 16 heads, straight-through softmax temperature tau = 1.

    - global branch: ``u_i = v.k_i + b_u``, ``beta = softmax_N(u)``, ``c = sum_i beta_i k_i`` (D).
    - local branch: ``s_i = w.k_i + b_s``; in training mode the top-K of ``s + g`` (Gumbel noise g) with
      straight-through softmax weights (value 1, gradient of ``softmax(s + g)``); in eval mode hard top-K
      of ``s``. Query ``q = Linear(concat(c, Linear(proprio)))``; MHA over the K kept features -> ``f`` (D).
    - output ``concat(c, f)`` (2D).

    Ablations (paper, "Baselines and Ablations"):
    - ``global_branch=False`` ("GLAD w/o global attention"): no pooling, no c; keeps the saliency top-K and
      the MHA with query ``Linear(Linear(proprio))``; outputs ``f`` (D).
    - ``local_branch=False`` ("GLAD w/o local attention"): no saliency, top-K, query or MHA (and no
      proprioceptive projection); outputs ``c`` (D). The policy still sees the proprioception directly.

    Args:
        proprio_dim: proprioceptive input size (the G1 env's: 96 actor, 99 critic).
        map_geometry: the map layout, passed to :class:`FeatureCNN` (a :class:`MapGeometry` or the env's
            ``MapConfig``).
        embed_dim, k, num_heads: D, K and heads (paper: 64, 32, 16). ``k`` may be changed after training.
        tau: straight-through softmax temperature (paper: 1).
        seed: seed of the Gumbel-noise generator.
    """

    def __init__(
        self,
        proprio_dim: int,
        map_geometry: MapGeometry,
        embed_dim: int = 64,
        k: int = 32,
        num_heads: int = 16,
        global_branch: bool = True,
        local_branch: bool = True,
        tau: float = 1.0,
        seed: int = 0,
    ) -> None:
        if not (global_branch or local_branch):
            raise ValueError("GLADEncoder needs at least one of global_branch / local_branch")
        cnn = FeatureCNN(map_geometry, 3, 16, embed_dim, 2)
        super().__init__(proprio_dim, cnn, uses_proprio=local_branch, seed=seed)
        self.global_branch = global_branch
        self.local_branch = local_branch
        self.uses_gumbel = local_branch
        self.tau = tau
        self.global_logit = nn.Linear(embed_dim, 1) if global_branch else None
        self.saliency = nn.Linear(embed_dim, 1) if local_branch else None
        if local_branch:
            self.query = nn.Linear(2 * embed_dim if global_branch else embed_dim, embed_dim)
            self.attention = OneQueryAttention(embed_dim, num_heads)
            self.k = k
        self.output_dim = embed_dim * (int(global_branch) + int(local_branch))

    @property
    def k(self) -> int:
        return self._k

    @k.setter
    def k(self, value: int) -> None:
        if not 1 <= value <= self.num_features:
            raise ValueError(f"K={value} must satisfy 1 <= K <= N={self.num_features}")
        self._k = int(value)

    @property
    def top_k(self) -> int | None:
        return self.k if self.local_branch else None

    def forward(
        self,
        height_map: torch.Tensor,
        proprio: torch.Tensor,
        return_attention: bool = False,
        gumbel_noise: torch.Tensor | None = None,
    ):
        """``(..., L, W, 3)``, ``(..., P)`` -> embedding ``(..., output_dim)`` [, attention dict].

        ``gumbel_noise`` (..., N): the perturbation to use in training mode; drawn from the encoder's
        generator when None. Ignored in eval mode (hard top-K). Attention dict: ``"global_weights"``
        (..., N) if the global branch exists; ``"local_indices"`` (..., K) int64 and ``"local_weights"``
        (..., K, MHA weights averaged over heads) if the local branch exists.
        """
        gumbel_noise = self._noise(height_map, gumbel_noise)
        with self._precision(height_map.device):
            out, attention = self._run(height_map, proprio, gumbel_noise, return_attention)
        attention = None if attention is None else {k: _f32(v) for k, v in attention.items()}
        return self._unflatten(height_map.shape[:-3], out.float(), attention)

    def encode(self, height_map, proprio, stored_noise=None):
        """TensorDict entry point: embedding and the Gumbel noise actually used ``(..., N)`` (zeros in eval
        mode), for storage next to the action.

        ``stored_noise`` (what the tensordict holds) is replayed only while :attr:`replay_noise` is set
        (see :func:`replay_gumbel_noise`); otherwise fresh noise is drawn, because torchrl's ``step_mdp``
        carries a step's policy outputs into the next step's tensordict, where they are stale.
        """
        lead = height_map.shape[:-3]
        gumbel_noise = None
        if self.replay_noise and self.training and self.uses_gumbel:
            if stored_noise is None:
                raise ValueError(
                    "replay_gumbel_noise is active but the tensordict holds no stored Gumbel noise"
                )
            gumbel_noise = stored_noise
        noise = self._noise(height_map, gumbel_noise)
        with self._precision(height_map.device):
            out, _ = self._run(height_map, proprio, noise, False)
        if noise is None:
            noise = torch.zeros(*lead, self.num_features, device=height_map.device)
        return out.float().reshape(*lead, self.output_dim), noise.reshape(*lead, self.num_features)

    def _noise(self, height_map: torch.Tensor, gumbel_noise: torch.Tensor | None) -> torch.Tensor | None:
        """The Gumbel perturbation of this call (..., N): None in eval mode or without a local branch,
        else ``gumbel_noise`` (checked) or a fresh draw. Drawn here, outside :meth:`_run`, so that the
        tensor math stays free of generators (``torch.compile``)."""
        if not (self.local_branch and self.training and self.uses_gumbel):
            return None
        lead = height_map.shape[:-3]
        if gumbel_noise is None:
            return self.draw_gumbel(lead, height_map.device)
        if tuple(gumbel_noise.shape) != (*lead, self.num_features):
            raise ValueError(f"gumbel_noise must have shape {(*lead, self.num_features)}, "
                             f"got {tuple(gumbel_noise.shape)}")
        return gumbel_noise

    def _run(self, height_map, proprio, noise, return_attention):
        """Embedding (B, output_dim) [and attention dict] for the flattened batch; ``noise`` from
        :meth:`_noise`."""
        feats, proprio = self._features(height_map, proprio)
        attention = {} if return_attention else None
        # Both linear scores (u_i global logit, s_i saliency) in one pass over the memory-bound features.
        layers = [m for m in (self.global_logit, self.saliency) if m is not None]
        logits = F.linear(
            feats, torch.cat([m.weight for m in layers]), torch.cat([m.bias for m in layers])
        )  # (B, N, len(layers))
        parts = []
        if self.global_branch:
            beta = torch.softmax(logits[..., 0].float(), dim=-1).to(feats.dtype)
            context = torch.einsum("bn,bnd->bd", beta, feats)
            parts.append(context)
            if return_attention:
                attention["global_weights"] = beta
        if self.local_branch:
            if noise is not None:
                noise = noise.reshape(-1, self.num_features)
            scores = logits[..., -1]
            indices, st_weights = straight_through_topk(scores, self.k, noise, self.tau)
            kept = feats.gather(1, indices.unsqueeze(-1).expand(-1, -1, feats.shape[-1]))
            if st_weights is not None:
                kept = kept * st_weights.unsqueeze(-1)
            query_in = self.proprio_proj(proprio)
            if self.global_branch:
                query_in = torch.cat([context, query_in], dim=-1)
            local, weights = self.attention(self.query(query_in), kept)
            parts.append(local)
            if return_attention:
                attention["local_indices"] = indices
                attention["local_weights"] = weights
        out = parts[0] if len(parts) == 1 else torch.cat(parts, dim=-1)
        return out, attention


class AMEEncoder(TerrainEncoder):
    """AME baseline (He et al. 2025, as the GLAD paper describes it in "Global-Local Terrain Encoding"
    and "Baselines and Ablations"): state-conditioned MHA over *all* N local features.

    Defaults match the paper's comparison: "Under the shared CNN strided-downsampling configuration"
    (Training Efficiency) and "GLAD (K=187), AME, and AME-GC all attend over the same 187 features"
    (Attention-Foothold Alignment), so AME uses GLAD's CNN: ``stride=2``, ``convolve_coordinates=True``
    (N = 187). The original AME reading (convolve heights only, one-to-one features, xyz concatenated to the
    CNN output and mapped back to D by a linear layer) is ``stride=1, convolve_coordinates=False``
    (N = 693). ``map_geometry`` as :class:`GLADEncoder`'s. Everything else matches GLAD: same conv widths,
    ReLU + BN, D = 64, 16 heads, query = ``Linear(Linear(proprio))``. Output: ``f`` (D).
    """

    def __init__(
        self,
        proprio_dim: int,
        map_geometry: MapGeometry,
        embed_dim: int = 64,
        num_heads: int = 16,
        stride: int = 2,
        convolve_coordinates: bool = True,
        seed: int = 0,
    ) -> None:
        in_channels = 3 if convolve_coordinates else 1
        cnn = FeatureCNN(map_geometry, in_channels, 16, embed_dim, stride)
        super().__init__(proprio_dim, cnn, seed=seed)
        self.position_proj = None if convolve_coordinates else nn.Linear(embed_dim + 3, embed_dim)
        self.query = nn.Linear(self._query_in_dim(), embed_dim)
        self.attention = OneQueryAttention(embed_dim, num_heads)
        self.output_dim = embed_dim

    def _query_in_dim(self) -> int:
        return self.embed_dim

    def _local_features(self, height_map, proprio):
        feats, proprio = self._features(height_map, proprio)
        if self.position_proj is not None:
            points = self.cnn.cell_points(height_map).reshape(feats.shape[0], -1, 3).to(feats.dtype)
            feats = self.position_proj(torch.cat([feats, points], dim=-1))
        return feats, proprio

    def forward(self, height_map: torch.Tensor, proprio: torch.Tensor, return_attention: bool = False):
        """``(..., L, W, 3)``, ``(..., P)`` -> ``f`` (..., D) [, {"local_indices" (..., N) = arange(N),
        "local_weights" (..., N)}]."""
        with self._precision(height_map.device):
            feats, proprio = self._local_features(height_map, proprio)
            out, weights = self.attention(self.query(self.proprio_proj(proprio)), feats)
        return self._unflatten(height_map.shape[:-3], out.float(),
                               self._attention_dict(weights.float(), return_attention))

    def _attention_dict(self, weights, return_attention):
        if not return_attention:
            return None
        indices = torch.arange(weights.shape[-1], device=weights.device).expand(weights.shape[0], -1)
        return {"local_indices": indices, "local_weights": weights}


class AMEGCEncoder(AMEEncoder):
    """AME-GC baseline (AME-2's global context, Zhang et al. 2026, as adapted in the GLAD paper):
    AME plus an ELU MLP [256, 128] over every feature followed by max pooling over N; the pooled global
    feature g (128) is concatenated to the query input and to the output, which is ``concat(f, g)``
    (D + 128). Same CNN/attention defaults as :class:`AMEEncoder`.
    """

    def __init__(
        self, proprio_dim: int, map_geometry: MapGeometry, *args,
        global_hidden: tuple[int, ...] = (256, 128), **kwargs
    ) -> None:
        self._global_dim = global_hidden[-1]
        super().__init__(proprio_dim, map_geometry, *args, **kwargs)
        layers, width = [], self.embed_dim
        for hidden in global_hidden:
            layers += [nn.Linear(width, hidden), nn.ELU()]
            width = hidden
        self.global_mlp = nn.Sequential(*layers)
        self.output_dim = self.embed_dim + self._global_dim

    def _query_in_dim(self) -> int:
        return self.embed_dim + self._global_dim

    def forward(self, height_map: torch.Tensor, proprio: torch.Tensor, return_attention: bool = False):
        """``(..., L, W, 3)``, ``(..., P)`` -> ``concat(f, g)`` (..., D + 128) [, attention dict as AME]."""
        with self._precision(height_map.device):
            feats, proprio = self._local_features(height_map, proprio)
            glob = self.global_mlp(feats).amax(dim=1)
            query = self.query(torch.cat([self.proprio_proj(proprio), glob], dim=-1))
            out, weights = self.attention(query, feats)
            out = torch.cat([out, glob.to(out.dtype)], dim=-1)
        return self._unflatten(height_map.shape[:-3], out.float(),
                               self._attention_dict(weights.float(), return_attention))


def _f32(x: torch.Tensor) -> torch.Tensor:
    return x.float() if x.is_floating_point() else x


def set_autocast(module: nn.Module, dtype: torch.dtype | None) -> None:
    """Make every :class:`TerrainEncoder` inside ``module`` compute under ``torch.autocast(dtype)``
    (``torch.bfloat16``), or in float32 (None). Only the encoders: the MLPs, the action distribution and
    the log-probabilities stay float32, and the embedding is handed to them as float32."""
    if dtype not in (None, torch.bfloat16, torch.float16):
        raise ValueError(f"autocast dtype must be None, torch.bfloat16 or torch.float16, got {dtype!r}")
    for m in module.modules():
        if isinstance(m, TerrainEncoder):
            m.autocast_dtype = dtype


@contextlib.contextmanager
def replay_gumbel_noise(*modules: nn.Module):
    """Within this context every :class:`TerrainEncoder` inside ``modules`` replays the Gumbel noise stored
    in the tensordict instead of drawing fresh noise: wrap PPO's loss (its re-run of the actor) in it, so
    the importance ratio starts at exactly 1. Rollouts run outside it and always draw fresh noise."""
    encoders = {id(m): m for module in modules for m in module.modules() if isinstance(m, TerrainEncoder)}
    previous = {key: enc.replay_noise for key, enc in encoders.items()}
    for enc in encoders.values():
        enc.replay_noise = True
    try:
        yield
    finally:
        for key, enc in encoders.items():
            enc.replay_noise = previous[key]


def _constructor(cls_name: str, kwargs: dict):
    cls = {c.__name__: c for c in (GLADEncoder, AMEEncoder, AMEGCEncoder)}[cls_name]
    return functools.partial(cls, **kwargs) if kwargs else cls


ENCODERS = {name: _constructor(*variant) for name, variant in ENCODER_VARIANTS.items()}
"""Encoder name -> constructor ``(proprio_dim, map_geometry, **kwargs) -> TerrainEncoder``, built from
:data:`glad_rl.modules.ENCODER_VARIANTS`."""


def make_encoder(name: str, proprio_dim: int, map_geometry: MapGeometry, **kwargs) -> TerrainEncoder:
    """Build the encoder ``name`` (one of :data:`ENCODERS`) for maps of ``map_geometry`` (a
    :class:`MapGeometry` or the env's ``MapConfig``); unknown names raise a ValueError."""
    if name not in ENCODERS:
        raise ValueError(f"unknown encoder {name!r}; valid: {sorted(ENCODERS)}")
    return ENCODERS[name](proprio_dim, map_geometry, **kwargs)
