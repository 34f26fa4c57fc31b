"""Stage-2 randomisation (paper "Training Details"): observation noise, map scan drift, pushes, torso
mass and friction. Each switch in ``RandomizationConfig``; all draws from the env's ``torch.Generator``,
branch-free (drawn for every env, applied where masked) so draws do not depend on which envs reset. The
per-step draws (``draw_*``) are made before the step's tensor math and passed in, so that math has no
generator and ``torch.compile`` can fuse it."""

from __future__ import annotations

import torch

from glad_rl.envs.config import RandomizationConfig
from glad_rl.envs.robots import g1

__all__ = ["Randomizer"]


def _scale(u: torch.Tensor, low: float, high: float) -> torch.Tensor:
    """U(0, 1) draws ``u`` mapped to U(low, high)."""
    return low + (high - low) * u


def _uniform(shape, low, high, gen: torch.Generator, device) -> torch.Tensor:
    return _scale(torch.rand(shape, device=device, generator=gen), low, high)


class Randomizer:
    """Per-env randomisation state over ``backend`` (whose friction / torso mass it sets).

    Attributes:
        drift_xy: (N, 2) per-episode scan xy offset (m, world). drift_z: (N,) per-episode z offset (m).
        friction: (N,) current friction. torso_mass: (N,) current torso mass (kg).
        push_time_left: (N,) s until the next push.
    """

    def __init__(self, cfg: RandomizationConfig, backend, dt: float):
        self.cfg, self.backend, self.dt = cfg, backend, dt
        n, dev = backend.num_envs, backend.device
        self.device, self.num_envs = dev, n
        self.drift_xy = torch.zeros(n, 2, device=dev)
        self.drift_z = torch.zeros(n, device=dev)
        self.push_time_left = torch.full((n,), cfg.push_interval_s, device=dev)
        model = backend.model
        self._base_mass = float(model.body_mass[model.body(g1.TORSO_BODY).id])
        self.torso_mass = torch.full((n,), self._base_mass, device=dev)
        self.friction = torch.ones(n, device=dev)
        nj = g1.NUM_JOINTS
        scale = [cfg.noise_ang_vel] * 3 + [cfg.noise_gravity] * 3 + [0.0] * 3 + [cfg.noise_joint_pos] * nj
        self._proprio_scale = torch.tensor(scale + [cfg.noise_joint_vel] * nj + [0.0] * nj, device=dev)

    def reset(self, mask: torch.Tensor, gen: torch.Generator) -> None:
        """New per-episode draws for envs where ``mask`` (N,) is set."""
        c, n = self.cfg, mask.shape[0]
        # One draw for all of them, in the order xy (N, 2), z, friction, mass: drawn even when off.
        u = torch.rand(5 * n, device=self.device, generator=gen)
        if c.map_drift:
            xy = _scale(u[:2 * n].view(n, 2), -c.drift_xy, c.drift_xy)
            self.drift_xy = torch.where(mask[:, None], xy, self.drift_xy)
            self.drift_z = torch.where(mask, _scale(u[2 * n:3 * n], -c.drift_z, c.drift_z), self.drift_z)
        if c.friction:
            self.friction = torch.where(mask, _scale(u[3 * n:4 * n], *c.friction_range), self.friction)
            self.backend.set_friction(self.friction)
        if c.torso_mass:
            mass = self._base_mass + _scale(u[4 * n:], *c.torso_mass_added_kg)
            self.torso_mass = torch.where(mask, mass, self.torso_mass)
            self.backend.set_torso_mass(self.torso_mass)
        self.push_time_left = torch.where(mask, c.push_interval_s, self.push_time_left)

    def draw_push(self, gen: torch.Generator) -> torch.Tensor | None:
        """This step's push kicks (N, 2) m/s ~ U(-v, v) for every env (used where due), or None when off."""
        c = self.cfg
        if not c.pushes:
            return None
        return _uniform((self.num_envs, 2), -c.push_vel_xy, c.push_vel_xy, gen, self.device)

    def push(self, kick: torch.Tensor | None) -> None:
        """Advance the push timers; add ``kick`` (N, 2) (:meth:`draw_push`) to the base xy velocity of envs
        whose timer ran out. No-op when pushes are off (``kick`` None)."""
        if kick is None:
            return
        c = self.cfg
        self.push_time_left = self.push_time_left - self.dt
        due = self.push_time_left <= 0.0
        self.kick(due, kick)
        self.push_time_left = torch.where(due, c.push_interval_s, self.push_time_left)

    def kick(self, mask: torch.Tensor, kick: torch.Tensor) -> None:
        """Add ``kick`` (N, 2) m/s to the world-frame base xy velocity of the ``mask`` (N,) envs now (the
        timed pushes, or a person pushing the robot in the viewer)."""
        qvel = self.backend.qvel.clone()
        qvel[:, :2] = qvel[:, :2] + kick
        self.backend.set_qvel(mask, qvel)  # no forward pass: the next step's first substep runs one

    def draw_proprio_noise(self, gen: torch.Generator) -> torch.Tensor | None:
        """Uniform noise (N, 96) for the actor proprio vector (zero on command and previous action), or
        None when observation noise is off."""
        if not self.cfg.obs_noise:
            return None
        shape = (self.num_envs, self._proprio_scale.shape[0])
        return _uniform(shape, -1.0, 1.0, gen, self.device) * self._proprio_scale

    def map_drift_args(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(xy offset (N, 2), z offset (N,)) for :meth:`ElevationMap.__call__`, or Nones when off."""
        return (self.drift_xy, self.drift_z) if self.cfg.map_drift else (None, None)

    def draw_map_noise(self, map_cells: tuple[int, int], gen: torch.Generator) -> torch.Tensor | None:
        """Per-cell uniform z noise (N, L, W) m for ``map_cells`` = (L, W), or None when observation
        noise is off."""
        if not self.cfg.obs_noise:
            return None
        a = self.cfg.noise_map_z
        return _uniform((self.num_envs, *map_cells), -a, a, gen, self.device)

    @staticmethod
    def add_map_noise(height_map: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        """``height_map`` (N, L, W, 3) with ``noise`` (N, L, W) (:meth:`draw_map_noise`) added to z."""
        if noise is None:
            return height_map
        return torch.cat((height_map[..., :2], height_map[..., 2:] + noise[..., None]), dim=-1)
