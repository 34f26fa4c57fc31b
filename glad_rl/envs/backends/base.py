"""The physics-backend protocol: the only place where CPU MuJoCo and MuJoCo-Warp differ.

A backend owns ``num_envs`` copies of one compiled ``mujoco.MjModel`` (robot + terrain hfield)
and moves raw MuJoCo state; everything derived from it (observations, rewards, terminations,
contacts read from contact sensors) is shared torch code in the env. All tensors are
float32, batched over envs on ``backend.device``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import mujoco
import torch


@runtime_checkable
class PhysicsBackend(Protocol):
    """Batched MuJoCo physics.

    Attributes:
        model: the host ``mujoco.MjModel`` every env is a copy of; indices (sensor addresses,
            body and geom ids) are read from it.
        num_envs: number of parallel worlds.
        substeps: physics steps per :meth:`step` call (the decimation under PD control).
        action_delay_substeps: the first this many substeps of a :meth:`step` hold its ``held`` targets
            (actuation latency; 0: none).
        device: where the state tensors live.
    """

    model: mujoco.MjModel
    num_envs: int
    substeps: int
    action_delay_substeps: int
    device: torch.device

    @property
    def qpos(self) -> torch.Tensor:
        """Generalised positions, (num_envs, nq); free-joint base first (xyz, wxyz quaternion)."""
        ...

    @property
    def qvel(self) -> torch.Tensor:
        """Generalised velocities, (num_envs, nv); base linear velocity in the world frame first."""
        ...

    @property
    def sensordata(self) -> torch.Tensor:
        """All sensor readings after the last step, (num_envs, nsensordata)."""
        ...

    @property
    def diverged(self) -> torch.Tensor:
        """(num_envs,) bool: the world went unstable during the last :meth:`step` (engine-detected).

        The env also treats non-finite or exploding ``qpos``/``qvel`` as diverged; this flag covers
        engines that hide it (MuJoCo C resets an unstable ``MjData`` to ``qpos0`` itself). A backend
        whose state simply turns NaN may return all False.
        """
        ...

    def step(self, ctrl: torch.Tensor, held: torch.Tensor | None = None) -> None:
        """Advance ``substeps`` physics steps holding ``ctrl`` (num_envs, nu): actuator targets. With
        ``action_delay_substeps`` d > 0 and ``held`` (num_envs, nu), the last step's targets, the first d
        substeps hold ``held`` and the rest ``ctrl``."""
        ...

    def set_state(self, env_mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite the state of envs where ``env_mask`` (num_envs,) bool is set.

        ``qpos`` (num_envs, nq) and ``qvel`` (num_envs, nv) rows of other envs are ignored.
        Masked envs get zero ctrl and warm start, and derived quantities (sensors, poses) are
        recomputed (``mj_forward``) so :attr:`sensordata` is valid right away. Used for resets.
        """
        ...

    def set_qvel(self, env_mask: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite only the velocities ``qvel`` (num_envs, nv) of envs where ``env_mask`` is set.

        Nothing is recomputed and ctrl, warm start, time and sensors stay as they are: the next
        :meth:`step` starts from the new velocities (its first substep runs the forward pass). Used for
        pushes, which need no extra physics pass of their own.
        """
        ...

    def set_friction(self, friction: torch.Tensor) -> None:
        """Sliding friction coefficient of every geom, per env: (num_envs,)."""
        ...

    def set_torso_mass(self, mass_kg: torch.Tensor) -> None:
        """Mass of the torso body per env, (num_envs,) kg (the randomised value, not an offset)."""
        ...

    def close(self) -> None:
        """Release what the backend holds besides memory (threads, device graphs); idempotent.

        Stepping or setting state afterwards raises a RuntimeError.
        """
        ...


def check_action_delay(delay: int, substeps: int) -> int:
    """``delay`` as an int in [0, substeps): ValueError naming it otherwise."""
    if isinstance(delay, bool) or not isinstance(delay, int) or not 0 <= delay < substeps:
        raise ValueError(f"action_delay_substeps must be an int in [0, {substeps}) (the substeps of a policy "
                         f"step), got {delay!r}")
    return delay


def check_targets(ctrl: torch.Tensor, held: torch.Tensor | None, shape: tuple[int, int]) -> None:
    """ValueError naming ``ctrl`` or ``held`` (None: not given) unless it has ``shape`` (num_envs, nu)."""
    for name, value in (("ctrl", ctrl), ("held", held)):
        if value is not None and tuple(value.shape) != tuple(shape):
            raise ValueError(f"{name} must have shape {tuple(shape)}, got {tuple(value.shape)}")
