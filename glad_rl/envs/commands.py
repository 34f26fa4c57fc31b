"""Velocity commands: vx ~ U(vx_range), vy = 0, yaw rate from a heading controller (paper).

Pure batched torch on the env's device. The uniform draws come from :meth:`VelocityCommand.draw` (the
env's ``torch.Generator``) and are passed in, so the update itself has no generator and can be fused by
``torch.compile`` with the rest of the env's step.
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

    def draw(self, gen: torch.Generator) -> torch.Tensor:
        """A resample's worth of U(0, 1) draws for every env, (2, N): vx's and the heading's."""
        return torch.rand(2, self.command.shape[0], device=self.command.device, generator=gen)

    def resample(self, mask: torch.Tensor, draws: torch.Tensor) -> None:
        """New commands where ``mask`` (N,) is set, from ``draws`` = :meth:`draw` (branch-free: drawn for
        all envs, kept where masked, so the draws do not depend on which envs resample)."""
        self.time_left = torch.where(mask, self.cfg.resample_s, self.time_left)
        if self._fixed is not None:
            self.command = torch.where(mask[:, None], self._fixed, self.command)
            return
        (lo, hi), (h_lo, h_hi) = self.cfg.vx_range, self.cfg.heading_range
        vx, heading = lo + (hi - lo) * draws[0], h_lo + (h_hi - h_lo) * draws[1]
        heading = torch.where(torch.isnan(self.lane_heading), heading, self.lane_heading)
        self.heading = torch.where(mask, heading, self.heading)
        vxy = torch.where(mask[:, None], torch.stack((vx, torch.zeros_like(vx)), -1), self.command[:, :2])
        self.command = torch.cat((vxy, self.command[:, 2:]), dim=-1)

    def update(self, base_yaw: torch.Tensor, dt: float, draws: torch.Tensor) -> None:
        """Advance by ``dt`` s: resample expired commands (from ``draws`` = :meth:`draw`) and recompute the
        heading-controlled yaw rate toward ``heading`` for bases at ``base_yaw`` (N,) rad."""
        self.time_left = self.time_left - dt
        self.resample(self.time_left <= 0.0, draws)
        if self._fixed is None:
            lim = self.cfg.yaw_rate_limit
            yaw_rate = (self.cfg.heading_stiffness * wrap_to_pi(self.heading - base_yaw)).clamp(-lim, lim)
            self.command = torch.cat((self.command[:, :2], yaw_rate[:, None]), dim=-1)
