"""Data-parallel PPO over ``torch.distributed``: one process (rank) per GPU, launched by ``torchrun``.

Every rank owns its own envs (seed ``seed + rank``) and a full replica of the actor-critic. The
replicas stay identical because they start from rank 0's parameters (:meth:`Distributed.broadcast_`)
and every optimiser step sees the same gradients (:meth:`Distributed.average_gradients_`, an explicit
all-reduce after ``backward``, before clipping) and the same learning rate (the adaptive-KL rule reads
the all-reduced KL). Statistics that shape the computation are reduced over all ranks' samples so
they equal those of one process holding every rank's envs: the observation normaliser
(:meth:`Distributed.sum_` as its reducer), advantage normalisation (:meth:`Distributed.mean_std`),
BatchNorm running statistics (:meth:`Distributed.global_batch_norm`) and the logged metrics.

:class:`Distributed` with its defaults is the single-process case: every collective is a no-op, so
the trainer has one code path. NCCL serves CUDA tensors, gloo the CPU. NCCL's own environment
(e.g. ``NCCL_NVLS_ENABLE=0``, which some multi-GPU hosts need) is read by NCCL and never
changed here.
"""

from __future__ import annotations

import contextlib
import functools
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import torch
import torch.distributed as tdist
import torch.nn.functional as F
from torch import nn

TORCHRUN_VARS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass(frozen=True)
class Distributed:
    """This process's place in the run; the defaults are a single process (collectives do nothing).

    Attributes:
        rank: global rank, 0 logs and checkpoints.
        world_size: number of ranks.
        local_rank: rank on this host (the CUDA device index).
        backend: ``"nccl"``, ``"gloo"``, or ``""`` for a single process.
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str = ""

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world_size > 1

    @property
    def comm_device(self) -> torch.device:
        """Where the tensors of small collectives (flags, counts) live: NCCL only moves CUDA tensors."""
        return torch.device("cuda", self.local_rank) if self.backend == "nccl" else torch.device("cpu")

    def device_for(self, requested: str | torch.device) -> torch.device:
        """This rank's device for a run configured with ``requested``: ``cuda`` -> ``cuda:LOCAL_RANK``."""
        dev = torch.device(requested)
        if dev.type != "cuda" or not self.active:
            return dev
        if dev.index is not None:
            raise ValueError(f"device {str(requested)!r}: in a distributed run each rank uses "
                             "cuda:LOCAL_RANK; pass device 'cuda'")
        return torch.device("cuda", self.local_rank)

    # ---------------------------------------------------------------- reductions (in place, return input)
    def sum_(self, t: torch.Tensor) -> torch.Tensor:
        """All-reduce ``t`` to its sum over ranks, in place."""
        if self.active:
            tdist.all_reduce(t, op=tdist.ReduceOp.SUM)
        return t

    def max_(self, t: torch.Tensor) -> torch.Tensor:
        """All-reduce ``t`` to its elementwise maximum over ranks, in place (NaN: map it to inf first)."""
        if self.active:
            tdist.all_reduce(t, op=tdist.ReduceOp.MAX)
        return t

    def any(self, flag: bool) -> bool:
        """True on every rank when ``flag`` is true on any rank (a collective stop decision)."""
        if not self.active:
            return bool(flag)
        t = torch.tensor([1.0 if flag else 0.0], device=self.comm_device)
        return bool(self.sum_(t).item() > 0)

    def mean_std(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and unbiased std of ``x`` pooled over every rank's elements (two-pass, float64 sums)."""
        if not self.active:
            return x.mean(), x.std()
        head = self.sum_(torch.stack([x.sum(dtype=torch.float64),
                                      torch.tensor(x.numel(), dtype=torch.float64, device=x.device)]))
        n, mean = head[1], head[0] / head[1]
        m2 = self.sum_((x.double() - mean).pow(2).sum().reshape(1))[0]
        return mean.to(x.dtype), (m2 / (n - 1)).sqrt().to(x.dtype)

    # ---------------------------------------------------------------- replicas
    def broadcast_(self, tensors: Iterable[torch.Tensor]) -> None:
        """Overwrite ``tensors`` (parameters, buffers) with rank 0's values, in place."""
        if not self.active:
            return
        with torch.no_grad():
            for t in _unique(tensors):
                tdist.broadcast(t.data, src=0)

    def average_gradients_(self, params: Iterable[torch.Tensor]) -> None:
        """Replace each ``p.grad`` with its mean over ranks: one all-reduce per dtype of a flat buffer.

        Call after ``backward`` and before clipping / ``optimizer.step``. Parameters without a gradient
        are skipped; every rank runs the same model and loss, so the same ones are skipped everywhere.
        """
        if not self.active:
            return
        by_dtype: dict[torch.dtype, list[torch.Tensor]] = {}
        for p in _unique(params):
            if p.grad is not None:
                by_dtype.setdefault(p.grad.dtype, []).append(p.grad)
        for grads in by_dtype.values():
            flat = torch.cat([g.reshape(-1) for g in grads])
            self.sum_(flat).div_(self.world_size)
            for g, avg in zip(grads, flat.split([g.numel() for g in grads]), strict=True):
                g.copy_(avg.view_as(g))

    def check_replicas_equal(self, named: dict[str, torch.Tensor]) -> None:
        """Raise RuntimeError on every rank if any rank's ``named`` tensors differ bitwise from rank 0's."""
        if not self.active:
            return
        differ = []
        for name, t in named.items():
            ref = t.detach().clone()
            tdist.broadcast(ref, src=0)
            if not torch.equal(ref, t.detach()):
                differ.append(name)
        if self.any(bool(differ)):
            raise RuntimeError(f"rank {self.rank}: model replicas diverged from rank 0's "
                               f"(differing here: {differ[:5] or 'none; another rank differs'})")

    def gather_objects(self, obj) -> list | None:
        """``[obj of rank 0, ..., obj of rank N-1]`` on rank 0, None on the others (pickled, CPU)."""
        if not self.active:
            return [obj]
        out = [None] * self.world_size if self.is_main else None
        tdist.gather_object(obj, out, dst=0)
        return out

    @contextlib.contextmanager
    def global_batch_norm(self, module: nn.Module) -> Iterator[None]:
        """Inside, every BatchNorm of ``module`` normalises with (and momentum-updates its running
        statistics from) the statistics of all ranks' inputs pooled, like ``nn.SyncBatchNorm`` in
        training mode, on any backend (``SyncBatchNorm`` refuses CPU tensors). Use around
        :func:`glad_rl.modules.update_batchnorm_stats`; a no-op for a single process."""
        if not self.active:
            yield
            return
        bns = list(_unique(m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)))
        for bn in bns:
            if bn.running_mean is None:
                raise ValueError(f"{bn} keeps no running statistics; nothing to synchronise")
            bn.forward = functools.partial(_pooled_batch_norm, bn, self)
        try:
            yield
        finally:
            for bn in bns:
                del bn.forward

    def close(self) -> None:
        """Leave the process group (end of the run)."""
        if self.active and tdist.is_initialized():
            tdist.destroy_process_group()


def init_distributed(device: str | torch.device) -> Distributed:
    """Join the process group ``torchrun`` set up (env:// rendezvous): NCCL for ``cuda``, gloo for ``cpu``.

    For CUDA it also makes ``cuda:LOCAL_RANK`` this process's current device. Raises RuntimeError when
    torchrun's variables (:data:`TORCHRUN_VARS`) are missing, ValueError for a device of another type.
    """
    missing = [k for k in TORCHRUN_VARS if k not in os.environ]
    if missing:
        raise RuntimeError(f"a distributed run needs torchrun's environment; missing {', '.join(missing)}. "
                           "Launch: torchrun --nproc-per-node N recipes/ppo_glad.py --distributed ...")
    rank, world, local = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    dev = torch.device(device)
    if dev.type == "cuda":
        if local >= torch.cuda.device_count():
            raise RuntimeError(f"LOCAL_RANK={local} but this host has {torch.cuda.device_count()} CUDA "
                               "device(s); start at most that many processes per node")
        torch.cuda.set_device(local)
        tdist.init_process_group("nccl", init_method="env://", device_id=torch.device("cuda", local))
        backend = "nccl"
    elif dev.type == "cpu":
        tdist.init_process_group("gloo", init_method="env://")
        backend = "gloo"
    else:
        raise ValueError(f"distributed training runs on 'cuda' (NCCL) or 'cpu' (gloo), "
                         f"got device {str(device)!r}")
    return Distributed(rank=rank, world_size=world, local_rank=local, backend=backend)


def _unique(tensors: Iterable) -> list:
    """``tensors`` without repeats (actor and critic share the terrain encoder's tensors)."""
    return list({id(t): t for t in tensors}.values())


def _pooled_batch_norm(bn: nn.modules.batchnorm._BatchNorm, dist: Distributed,
                       x: torch.Tensor) -> torch.Tensor:
    """Training-mode BatchNorm over ``x`` (B, C, ...) of every rank: pooled mean / biased variance
    (two-pass, float64) normalise ``x``; the running statistics take the unbiased variance, as torch's."""
    dims = [0, *range(2, x.dim())]
    xd = x.double()
    head = dist.sum_(torch.cat([xd.sum(dims), xd.new_tensor([x.numel() // x.shape[1]])]))
    n, mean = head[-1], head[:-1] / head[-1]
    shape = (1, -1) + (1,) * (x.dim() - 2)
    var = dist.sum_((xd - mean.view(shape)).pow(2).sum(dims)) / n
    with torch.no_grad():
        bn.num_batches_tracked += 1
        factor = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
        bn.running_mean.mul_(1 - factor).add_(mean.to(bn.running_mean.dtype), alpha=factor)
        unbiased = var * n / (n - 1).clamp(min=1)
        bn.running_var.mul_(1 - factor).add_(unbiased.to(bn.running_var.dtype), alpha=factor)
    return F.batch_norm(x, mean.to(x.dtype), var.to(x.dtype), bn.weight, bn.bias, False, 0.0, bn.eps)
