"""Velocity commands: vx ~ U(vx_range), vy = 0, yaw rate from a heading controller (paper).

Pure batched torch on the env's device; all draws from the env's ``torch.Generator``.
"""

from __future__ import annotations

import torch

from glad_rl.envs.config import CommandConfig
from glad_rl.envs.rotations import wrap_to_pi

__all__ = ["VelocityCommand"]


class VelocityCommand:
    """Per-env command state.

    Attributes:
        command: (N, 3) current (vx m/s, vy m/s, yaw rate rad/s).
        heading: (N,) target heading (rad, world) of the heading controller.
        lane_heading: (N,) fixed target heading for robots on lane tiles (stepping-stone rows), NaN = free.
        time_left: (N,) seconds until the next resample.
    """

    def __init__(self, cfg: CommandConfig, num_envs: int, device: torch.device):
        self.cfg = cfg
        self.command = torch.zeros(num_envs, 3, device=device)
        self.heading = torch.zeros(num_envs, device=device)
        self.time_left = torch.zeros(num_envs, device=device)
        self.lane_heading = torch.full((num_envs,), float("nan"), device=device)  # nan: free heading
        fixed = cfg.fixed_command
        self._fixed = None if fixed is None else torch.tensor(fixed, dtype=torch.float32, device=device)

    def resample(self, mask: torch.Tensor, gen: torch.Generator) -> None:
        """New commands where ``mask`` (N,) is set (branch-free: draws for all envs, keeps the masked)."""
        n, dev = mask.shape[0], mask.device
        lo, hi = self.cfg.vx_range
        vx = lo + (hi - lo) * torch.rand(n, device=dev, generator=gen)
        h_lo, h_hi = self.cfg.heading_range
        heading = h_lo + (h_hi - h_lo) * torch.rand(n, device=dev, generator=gen)
        if self._fixed is not None:
            self.command = torch.where(mask[:, None], self._fixed.expand(n, 3), self.command)
        else:
            self.command[:, 0] = torch.where(mask, vx, self.command[:, 0])
            self.command[:, 1] = torch.where(mask, 0.0, self.command[:, 1])
            heading = torch.where(torch.isnan(self.lane_heading), heading, self.lane_heading)
            self.heading = torch.where(mask, heading, self.heading)
        self.time_left = torch.where(mask, self.cfg.resample_s, self.time_left)

    def update(self, base_yaw: torch.Tensor, dt: float, gen: torch.Generator) -> None:
        """Advance by ``dt`` s: resample expired commands and recompute the heading-controlled yaw rate."""
        self.time_left = self.time_left - dt
        self.resample(self.time_left <= 0.0, gen)
        if self._fixed is None:
            err = wrap_to_pi(self.heading - base_yaw)
            lim = self.cfg.yaw_rate_limit
            self.command[:, 2] = (self.cfg.heading_stiffness * err).clamp(-lim, lim)
