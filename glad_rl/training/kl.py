"""The exact KL that drives the adaptive learning rate (torchrl's :class:`~torchrl.objectives.KLAdaptiveLR`).

rsl_rl's adaptive schedule reads the closed-form KL between the rollout's diagonal Gaussian (its stored
``mu`` / ``sigma``) and the current one (``rsl_rl/algorithms/ppo.py``), not a sampled estimate such as
``ClipPPOLoss``'s ``kl_approx``; this is that KL.
"""

from __future__ import annotations

import torch
from torch.distributions import Distribution, Independent, Normal, kl_divergence


def gaussian_kl(old_loc: torch.Tensor, old_scale: torch.Tensor, dist: Distribution) -> torch.Tensor:
    """Mean over the batch of KL(old || new), summed over action dims.

    ``dist`` is the current policy: a diagonal Gaussian, possibly wrapped (``Independent``,
    or a tanh ``TransformedDistribution``: KL is invariant under the bijection, so the base
    Gaussians give it).
    """
    base = dist
    while not isinstance(base, Normal):
        if not hasattr(base, "base_dist"):
            raise ValueError(f"adaptive KL needs a (wrapped) Normal distribution, got {type(dist).__name__}")
        base = base.base_dist
    old = Independent(Normal(old_loc, old_scale), 1)
    new = Independent(Normal(base.loc, base.scale), 1)
    return kl_divergence(old, new).mean()
