"""Physics backends behind one protocol: ``"cpu"`` (MuJoCo C, threaded) and ``"warp"`` (MuJoCo-Warp).

The backend classes and the protocol load on first use (PEP 562): :data:`BACKENDS` and its names import
without torch or mujoco (a recipe's ``--help`` lists them), and warp loads only for the warp backend.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from glad_rl._lazy import lazy_exports

if TYPE_CHECKING:
    import mujoco
    import torch

    from glad_rl.envs.backends.base import PhysicsBackend

#: Backend name -> (module of this package, class).
BACKENDS = {"cpu": ("mjcpu", "MujocoCpuBackend"), "warp": ("mjwarp", "MujocoWarpBackend")}
BACKEND_NAMES = tuple(BACKENDS)
_WHERE = {cls: module for module, cls in BACKENDS.values()} | {"PhysicsBackend": "base"}

__all__ = ["BACKENDS", "BACKEND_NAMES", "check_backend_name", "make_backend", *_WHERE]
__getattr__, __dir__ = lazy_exports(__name__, _WHERE)


def check_backend_name(name: str) -> None:
    """Raise a ValueError naming ``name`` and the valid choices unless it is one of :data:`BACKENDS`."""
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; choose one of {sorted(BACKENDS)}")


def make_backend(name: str, model: mujoco.MjModel, num_envs: int, substeps: int,
                 device: str | torch.device = "cpu", **kwargs) -> PhysicsBackend:
    """Build the backend called ``name`` (one of :data:`BACKENDS`) over ``num_envs`` copies of ``model``."""
    check_backend_name(name)
    return __getattr__(BACKENDS[name][1])(model, num_envs, substeps, device=device, **kwargs)
