"""rsl_rl's KL-adaptive learning rate (not in torchrl, so written here; a dozen lines).

After every minibatch rsl_rl compares the mean KL between the rollout policy and the current
policy with a target: ``kl > 2 * target`` divides the learning rate by 1.5, ``kl < target / 2``
multiplies it by 1.5, clamped to ``[lr_min, lr_max]`` (``rsl_rl/algorithms/ppo.py``, schedule
"adaptive").
"""

from __future__ import annotations

import torch
from torch.distributions import Distribution, Independent, Normal, kl_divergence


def gaussian_kl(old_loc: torch.Tensor, old_scale: torch.Tensor, dist: Distribution) -> torch.Tensor:
    """Mean over the batch of KL(old || new), summed over action dims.

    ``dist`` is the current policy: a diagonal Gaussian, possibly wrapped (``Independent``,
    or a tanh ``TransformedDistribution``: KL is invariant under the bijection, so the base
    Gaussians give it). Exact, as rsl_rl computes it, rather than a sampled estimate.
    """
    base = dist
    while not isinstance(base, Normal):
        if not hasattr(base, "base_dist"):
            raise ValueError(f"adaptive KL needs a (wrapped) Normal distribution, got {type(dist).__name__}")
        base = base.base_dist
    old = Independent(Normal(old_loc, old_scale), 1)
    new = Independent(Normal(base.loc, base.scale), 1)
    return kl_divergence(old, new).mean()


class AdaptiveKLSchedule:
    """Holds the learning rate of ``optimizer`` and adapts it to a KL target."""

    def __init__(self, optimizer: torch.optim.Optimizer, desired_kl: float, lr_min: float, lr_max: float,
                 factor: float = 1.5):
        if desired_kl <= 0:
            raise ValueError(f"desired_kl must be > 0, got {desired_kl}")
        self.optimizer = optimizer
        self.desired_kl, self.lr_min, self.lr_max, self.factor = desired_kl, lr_min, lr_max, factor

    @property
    def lr(self) -> float:
        return self.optimizer.param_groups[0]["lr"]

    def step(self, kl: float) -> float:
        """Update the learning rate from one minibatch's KL; returns the new rate."""
        lr = self.lr
        if kl > 2.0 * self.desired_kl:
            lr = max(self.lr_min, lr / self.factor)
        elif 0.0 < kl < 0.5 * self.desired_kl:
            lr = min(self.lr_max, lr * self.factor)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr
