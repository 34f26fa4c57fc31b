"""Stage-2 randomisation (paper "Training Details"): observation noise, map scan drift, pushes, torso
mass and friction. Each switch in ``RandomizationConfig``; all draws from the env's ``torch.Generator``,
branch-free (drawn for every env, applied where masked) so draws do not depend on which envs reset."""

from __future__ import annotations

import torch

from glad_rl.envs.config import RandomizationConfig
from glad_rl.envs.robots import g1

__all__ = ["Randomizer"]


def _uniform(shape, low, high, gen: torch.Generator, device) -> torch.Tensor:
    return low + (high - low) * torch.rand(shape, device=device, generator=gen)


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
        self.device = dev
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
        c, n, dev = self.cfg, mask.shape[0], self.device
        xy = _uniform((n, 2), -c.drift_xy, c.drift_xy, gen, dev)
        z = _uniform((n,), -c.drift_z, c.drift_z, gen, dev)
        friction = _uniform((n,), *c.friction_range, gen, dev)
        mass = self._base_mass + _uniform((n,), *c.torso_mass_added_kg, gen, dev)
        if c.map_drift:
            self.drift_xy = torch.where(mask[:, None], xy, self.drift_xy)
            self.drift_z = torch.where(mask, z, self.drift_z)
        if c.friction:
            self.friction = torch.where(mask, friction, self.friction)
            self.backend.set_friction(self.friction)
        if c.torso_mass:
            self.torso_mass = torch.where(mask, mass, self.torso_mass)
            self.backend.set_torso_mass(self.torso_mass)
        self.push_time_left = torch.where(mask, c.push_interval_s, self.push_time_left)

    def step(self, state: dict[str, torch.Tensor], gen: torch.Generator) -> None:
        """Push envs whose push timer ran out: add U(-v, v) m/s to the base xy velocity."""
        c = self.cfg
        if not c.pushes:
            return
        self.push_time_left = self.push_time_left - self.dt
        due = self.push_time_left <= 0.0
        n = due.shape[0]
        kick = _uniform((n, 2), -c.push_vel_xy, c.push_vel_xy, gen, self.device)
        qvel = self.backend.qvel.clone()
        qvel[:, :2] = qvel[:, :2] + kick
        self.backend.set_qvel(due, qvel)  # no forward pass: the next step's first substep runs one
        self.push_time_left = torch.where(due, c.push_interval_s, self.push_time_left)

    def proprio_noise(self, shape, gen: torch.Generator) -> torch.Tensor:
        """Uniform noise (N, 96) for the actor proprio vector (zero on command and previous action)."""
        return _uniform(shape, -1.0, 1.0, gen, self.device) * self._proprio_scale

    def map_drift_args(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """(xy offset (N, 2), z offset (N,)) for :meth:`ElevationMap.__call__`, or Nones when off."""
        return (self.drift_xy, self.drift_z) if self.cfg.map_drift else (None, None)

    def add_map_noise(self, height_map: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """Per-step, per-cell uniform z noise on a map (N, L, W, 3) when observation noise is on."""
        if not self.cfg.obs_noise:
            return height_map
        noise = _uniform(height_map.shape[:-1], -self.cfg.noise_map_z, self.cfg.noise_map_z, gen, self.device)
        return torch.cat((height_map[..., :2], height_map[..., 2:] + noise[..., None]), dim=-1)
