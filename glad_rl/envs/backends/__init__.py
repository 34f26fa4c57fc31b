"""Physics backends behind one protocol: ``"cpu"`` (MuJoCo C, threaded) and ``"warp"`` (MuJoCo-Warp)."""

from __future__ import annotations

import importlib

import mujoco
import torch

from glad_rl.envs.backends.base import PhysicsBackend

BACKENDS = {"cpu": ("glad_rl.envs.backends.mjcpu", "MujocoCpuBackend"),
            "warp": ("glad_rl.envs.backends.mjwarp", "MujocoWarpBackend")}

__all__ = ["BACKENDS", "PhysicsBackend", "MujocoCpuBackend", "MujocoWarpBackend", "check_backend_name",
           "make_backend"]


def __getattr__(name: str):
    # Lazy, so importing the package does not import warp (slow) unless the warp backend is used.
    for module, cls in BACKENDS.values():
        if name == cls:
            return getattr(importlib.import_module(module), cls)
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
