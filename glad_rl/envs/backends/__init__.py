"""Physics backends behind one protocol: ``"cpu"`` (MuJoCo C, threaded) and ``"warp"`` (MuJoCo-Warp).

The backend classes and the protocol load on first use (PEP 562): :data:`BACKENDS` and its names import
without torch or mujoco (a recipe's ``--help`` lists them), and warp loads only for the warp backend.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import mujoco
    import torch

    from glad_rl.envs.backends.base import PhysicsBackend

#: Backend name -> (module, class).
BACKENDS = {"cpu": ("glad_rl.envs.backends.mjcpu", "MujocoCpuBackend"),
            "warp": ("glad_rl.envs.backends.mjwarp", "MujocoWarpBackend")}
BACKEND_NAMES = tuple(BACKENDS)
_LAZY = {cls: module for module, cls in BACKENDS.values()} | {"PhysicsBackend": "glad_rl.envs.backends.base"}

__all__ = ["BACKENDS", "BACKEND_NAMES", "PhysicsBackend", "MujocoCpuBackend", "MujocoWarpBackend",
           "check_backend_name", "make_backend"]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def check_backend_name(name: str) -> None:
    """Raise a ValueError naming ``name`` and the valid choices unless it is one of :data:`BACKENDS`."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; choose one of {sorted(BACKENDS)}")


def make_backend(name: str, model: mujoco.MjModel, num_envs: int, substeps: int,
                 device: str | torch.device = "cpu", **kwargs) -> PhysicsBackend:
    """Build the backend called ``name`` (one of :data:`BACKENDS`) over ``num_envs`` copies of ``model``."""
    check_backend_name(name)
    module, cls = BACKENDS[name]
    return getattr(importlib.import_module(module), cls)(model, num_envs, substeps, device=device, **kwargs)
