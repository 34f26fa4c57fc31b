"""Read an encoder's attention for the inputs the policy just used, without reaching into its internals."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn

from glad_rl.modules import TerrainEncoder


class AttentionProbe:
    """The policy's terrain encoder and the tensordict keys it reads (map, proprioception).

    After the policy has run on a tensordict (so any normalised inputs it writes are there), calling
    the probe re-runs the encoder on exactly those inputs with ``return_attention=True``. In eval
    mode the encoder is deterministic (hard top-K, frozen BatchNorm), so this is the attention the
    action came from; one extra encoder pass per step is the price of not patching the policy.

    Args:
        policy: a tensordict module holding exactly one ``TensorDictModule`` around a
            :class:`glad_rl.modules.TerrainEncoder` (as :func:`glad_rl.modules.make_actor_critic` builds).

    Raises:
        ValueError: when there is no such module, or several different encoders.
    """

    def __init__(self, policy: nn.Module):
        found = {id(m.module): m for m in policy.modules()
                 if isinstance(m, TensorDictModule) and isinstance(m.module, TerrainEncoder)}
        if len(found) != 1:
            raise ValueError("expected one TensorDictModule around a TerrainEncoder in the policy, "
                             f"found {len(found)}")
        wrapper = next(iter(found.values()))
        self.encoder: TerrainEncoder = wrapper.module
        self.map_key, self.proprio_key = wrapper.in_keys[:2]

    def __call__(self, td: TensorDictBase) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """Attention dict of the encoder on ``td`` and the (B, L, W, 3) map it read."""
        height_map = td.get(self.map_key)
        if self.encoder.training:
            raise ValueError("put the policy in eval mode before probing attention "
                             "(training mode draws Gumbel noise)")
        with torch.no_grad():
            _, attention = self.encoder(height_map, td.get(self.proprio_key), return_attention=True)
        return attention, height_map
