"""Observation normalisation that lives in front of the policy, so a checkpoint holds it.

Hand-written rather than torchrl's ``VecNorm``/``ObservationNorm`` because PPO needs the
statistics frozen for a whole iteration: ``VecNorm`` updates on every forward call, so the
rollout's log-probabilities (computed with step-t statistics) would disagree with the loss's
(computed with the final ones) and PPO's first ratio would not be 1. Here the statistics
only move when :meth:`RunningObsNorm.update` is called (the trainer calls it once per
iteration, after the PPO update, on the raw observations just collected), and ``forward`` is
a pure function of the buffers — eval simply never calls ``update``. Same estimator as
rsl_rl's ``EmpiricalNormalization`` (running mean/variance, ``(x - mean) / (std + eps)``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn

Reducer = Callable[[torch.Tensor], torch.Tensor]  # in-place sum over processes, returns its input


class _RunningStats(nn.Module):
    """Running mean / variance over a feature shape, merged batch-wise (Chan et al.)."""

    def __init__(self, shape: Sequence[int]):
        super().__init__()
        self.register_buffer("mean", torch.zeros(shape))
        self.register_buffer("var", torch.ones(shape))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor, all_reduce: Reducer | None = None) -> None:
        x = x.reshape(-1, *self.mean.shape).to(self.mean.dtype)
        if all_reduce is None:
            n = x.shape[0]
            batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        else:  # pooled over every rank's samples: count and sum, then the squares about the pooled mean
            xd = x.double()
            head = all_reduce(torch.cat([xd.sum(0).reshape(-1), xd.new_tensor([x.shape[0]])]))
            n = head[-1]
            pooled_mean = (head[:-1] / n).reshape(self.mean.shape)
            batch_var = (all_reduce((xd - pooled_mean).pow(2).sum(0)) / n).to(self.mean.dtype)
            batch_mean = pooled_mean.to(self.mean.dtype)
        total = self.count + n
        w = (n / total).to(self.mean.dtype)
        delta = batch_mean - self.mean
        self.mean += delta * w
        self.var.copy_(self.var * (1 - w) + batch_var * w + delta.pow(2) * w * (1 - w))
        self.count.copy_(total)


class RunningObsNorm(TensorDictModuleBase):
    """Normalises ``in_keys`` (each (..., *feature_shape)) into ``out_keys``.

    Args:
        in_keys: raw observation keys, e.g. ``["proprio", "critic_proprio"]``.
        out_keys: where the normalised values go (distinct keys, so the raw data stays in the
            rollout for :meth:`update` and the loss re-normalises exactly like the rollout did).
        feature_shapes: trailing shape per key, e.g. ``[(96,), (99,)]``.
        eps: added to the std (rsl_rl uses 1e-2 for ``EmpiricalNormalization``).
    """

    def __init__(self, in_keys: Sequence[NestedKey], out_keys: Sequence[NestedKey],
                 feature_shapes: Sequence[Sequence[int]], eps: float = 1e-2):
        super().__init__()
        if not len(in_keys) == len(out_keys) == len(feature_shapes):
            raise ValueError(f"in_keys {in_keys}, out_keys {out_keys} and feature_shapes {feature_shapes} "
                             "must have the same length")
        if set(map(str, in_keys)) & set(map(str, out_keys)):
            raise ValueError(f"out_keys {out_keys} must differ from in_keys {in_keys}")
        self.in_keys = list(in_keys)
        self.out_keys = list(out_keys)
        self.eps = eps
        self.stats = nn.ModuleList(_RunningStats(s) for s in feature_shapes)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        for key_in, key_out, st in zip(self.in_keys, self.out_keys, self.stats, strict=True):
            x = tensordict.get(key_in)
            tensordict.set(key_out, (x - st.mean) / (st.var.sqrt() + self.eps))
        return tensordict

    @torch.no_grad()
    def update(self, tensordict: TensorDictBase, all_reduce: Reducer | None = None) -> None:
        """Fold the raw ``in_keys`` of ``tensordict`` (any batch shape) into the statistics.

        ``all_reduce`` (e.g. :meth:`glad_rl.training.distributed.Distributed.sum_`) sums a tensor over
        the processes of a data-parallel run in place and returns it: then every process folds in the
        pooled batch of all processes, so the statistics agree everywhere and equal one process's over
        all the samples (up to float rounding).
        """
        for key_in, st in zip(self.in_keys, self.stats, strict=True):
            st.update(tensordict.get(key_in), all_reduce)
