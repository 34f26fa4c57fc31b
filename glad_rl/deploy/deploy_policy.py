"""The deterministic actor as one plain ``nn.Module`` of two tensors: what gets exported for the robot.

:class:`DeployPolicy` is cut out of the very graph training and evaluation run (``load_policy``:
normaliser -> terrain encoder -> ELU MLP -> Gaussian mean), sharing its modules, so it computes the
same function with no tensordict, no Gumbel draw and no distribution object in the way.
"""

from __future__ import annotations

import os

import torch
from tensordict.nn import TensorDictModule
from torch import nn

from glad_rl.envs.observations import PROPRIO_DIM
from glad_rl.envs.robots import g1
from glad_rl.modules import TerrainEncoder
from glad_rl.training.checkpoint import load_checkpoint
from glad_rl.training.normalizer import RunningObsNorm
from glad_rl.training.trained_policy import checkpoint_env_config, load_policy

__all__ = ["DeployPolicy", "load_deploy_policy", "checkpoint_env_config"]


class DeployPolicy(nn.Module):
    """``proprio`` (B, 96) raw, ``height_map`` (B, 33, 21, 3) -> ``action``, ``joint_target_offset``.

    - ``action`` (B, 29): the Gaussian's mean, clipped to ``[-action_clip, action_clip]`` exactly as the env
      clips what it executes (policy units; the next observation's ``prev_action``).
    - ``joint_target_offset`` (B, 29) rad: ``action * action_scale``; PD position target = default
      joint pose + offset.

    The observation normaliser is part of the graph (``(x - mean) / (sqrt(var) + eps)``, frozen), the
    encoder runs in eval mode (GLAD: hard top-K of the saliency, no Gumbel noise), BatchNorm uses its
    running statistics.

    Args:
        norm: the actor's :class:`RunningObsNorm` (one key of size 96).
        encoder: the actor's terrain encoder.
        mlp: the ELU MLP ``(proprio_normalized, embedding) -> loc``.
        action_clip: env's ``action_clip`` (policy units).
        action_scale: (29,) rad per policy unit (``g1.action_scale``).
    """

    def __init__(self, norm: RunningObsNorm, encoder: TerrainEncoder, mlp: nn.Module, action_clip: float,
                 action_scale: torch.Tensor):
        super().__init__()
        if len(norm.stats) != 1 or tuple(norm.stats[0].mean.shape) != (PROPRIO_DIM,):
            raise ValueError(f"expected the actor's normaliser over one ({PROPRIO_DIM},) key, got "
                             f"{[tuple(s.mean.shape) for s in norm.stats]}")
        if not action_clip > 0:
            raise ValueError(f"action_clip must be > 0, got {action_clip}")
        self.obs_stats, self.obs_eps = norm.stats[0], float(norm.eps)
        self.encoder, self.mlp = encoder, mlp
        self.action_clip = float(action_clip)
        self.register_buffer("action_scale", torch.as_tensor(action_scale, dtype=torch.float32).clone())
        self.eval()

    @property
    def k(self) -> int | None:
        """The encoder's top-K (:attr:`TerrainEncoder.top_k`), None for encoders without top-K."""
        return self.encoder.top_k

    def forward(self, proprio: torch.Tensor, height_map: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        stats = self.obs_stats
        x = (proprio - stats.mean) / (stats.var.sqrt() + self.obs_eps)  # RunningObsNorm.forward, verbatim
        loc = self.mlp(x, self.encoder(height_map, x))
        action = loc.clamp(-self.action_clip, self.action_clip)
        return action, action * self.action_scale.to(action.dtype)

    @classmethod
    def from_policy(cls, policy: nn.Module, action_clip: float, action_scale: torch.Tensor) -> DeployPolicy:
        """Cut the plain module out of a :func:`glad_rl.training.load_policy` graph (modules shared).

        Raises:
            ValueError: when ``policy`` is not normaliser -> encoder -> MLP -> ``"loc"`` wired by keys.
        """
        norms = [m for m in policy.modules() if isinstance(m, RunningObsNorm)]
        wrappers = list({id(m): m for m in policy.modules() if isinstance(m, TensorDictModule)}.values())
        encoders = [m for m in wrappers if isinstance(m.module, TerrainEncoder)]
        heads = [m for m in wrappers if list(m.out_keys) == ["loc"]]
        if len(norms) != 1 or len(encoders) != 1 or len(heads) != 1:
            raise ValueError(f"not an actor graph: found {len(norms)} normalisers, {len(encoders)} terrain "
                             f"encoders and {len(heads)} modules writing 'loc' (want one of each)")
        norm, enc, head = norms[0], encoders[0], heads[0]
        normalized = norm.out_keys[0]
        embedding = enc.out_keys[0]
        if enc.in_keys[1] != normalized or list(head.in_keys) != [normalized, embedding]:
            raise ValueError(f"actor graph wired unexpectedly: normaliser writes {normalized!r}, "
                             f"encoder reads {enc.in_keys}, MLP reads {head.in_keys}")
        return cls(norm, enc.module, head.module, action_clip, action_scale)


def load_deploy_policy(path: str | os.PathLike, k: int | None = None) -> tuple[DeployPolicy, dict]:
    """Checkpoint -> (:class:`DeployPolicy` on CPU in eval mode, the validated checkpoint dict).

    ``k`` (GLAD-family encoders with top-K only) overrides the trained K at inference.

    Raises:
        ValueError: ``path`` is not a glad_rl actor checkpoint (any other file, a checkpoint without an
            actor, or actor weights that do not fit the encoder it names), or ``k`` does not apply.
    """
    try:
        state = load_checkpoint(path)
        policy = load_policy(path)
    except (ValueError, RuntimeError, KeyError) as err:  # RuntimeError: state dict of another network
        raise ValueError(f"cannot export {str(path)!r}: not a glad_rl actor checkpoint ({err})") from err
    cfg = checkpoint_env_config(state)
    action_scale = torch.as_tensor(g1.action_scale(g1.build_model()), dtype=torch.float32)
    module = DeployPolicy.from_policy(policy, cfg.action_clip, action_scale)
    if k is not None:
        if module.k is None:
            raise ValueError(f"encoder {state['encoder']!r} has no top-K selection, so k={k} does not apply")
        module.encoder.k = k
    return module, state
