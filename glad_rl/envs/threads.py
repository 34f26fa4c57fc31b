"""One torch intra-op thread while the CPU physics backend's threads step."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch

__all__ = ["single_threaded_torch"]


@contextmanager
def single_threaded_torch(device: torch.device | str) -> Iterator[None]:
    """On a CPU ``device``, run torch on one intra-op thread inside the block; restore the count after.

    The env's tensors are small (N x 693 map points) and gain nothing from threads, while torch's
    OpenMP workers keep spinning for a while after each parallel op and steal the cores
    ``mujoco.rollout`` steps on; so the whole env call, torchrl's bookkeeping included, runs on one
    thread (docs/BENCHMARKS.md, "Env speed on CPU", has the A/B runs). A no-op for other devices.
    """
    if torch.device(device).type != "cpu":
        yield
        return
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(threads)
