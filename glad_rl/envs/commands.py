"""Velocity commands: vx ~ U(vx_range), vy = 0, yaw rate from a heading controller (paper); optionally a
share of standing commands (0, 0, 0) (``CommandConfig.standing_fraction``, mjlab's ``rel_standing_envs``).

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
        standing: (N,) bool, the current command is a standing one (no yaw rate from the heading controller).
    """

    def __init__(self, cfg: CommandConfig, num_envs: int, device: torch.device):
        self.cfg = cfg
        self.command = torch.zeros(num_envs, 3, device=device)
        self.heading = torch.zeros(num_envs, device=device)
        self.time_left = torch.zeros(num_envs, device=device)
        self.lane_heading = torch.full((num_envs,), float("nan"), device=device)  # nan: free heading
        self.standing = torch.zeros(num_envs, dtype=torch.bool, device=device)
        if not 0.0 <= cfg.standing_fraction <= 1.0:
            raise ValueError(f"standing_fraction must be in [0, 1], got {cfg.standing_fraction}")
        fixed = cfg.fixed_command
        self._fixed = None if fixed is None else torch.tensor(fixed, dtype=torch.float32, device=device)

    def draw(self, gen: torch.Generator) -> torch.Tensor:
        """A resample's worth of U(0, 1) draws for every env, (2, N): vx's and the heading's, plus a third
        row, whether to stand, when ``standing_fraction`` > 0."""
        rows = 3 if self.cfg.standing_fraction > 0 else 2
        return torch.rand(rows, self.command.shape[0], device=self.command.device, generator=gen)

    def resample(self, mask: torch.Tensor, draws: torch.Tensor) -> None:
        """New commands where ``mask`` (N,) is set, from ``draws`` = :meth:`draw` (branch-free: drawn for
        all envs, kept where masked, so the draws do not depend on which envs resample)."""
        self.time_left = torch.where(mask, self.cfg.resample_s, self.time_left)
        if self._fixed is not None:
            self.command = torch.where(mask[:, None], self._fixed, self.command)
            return
        (lo, hi), (h_lo, h_hi) = self.cfg.vx_range, self.cfg.heading_range
        vx, heading = lo + (hi - lo) * draws[0], h_lo + (h_hi - h_lo) * draws[1]
        if draws.shape[0] > 2:
            stand = draws[2] < self.cfg.standing_fraction
            vx = torch.where(stand, 0.0, vx)
            self.standing = torch.where(mask, stand, self.standing)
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
            yaw_rate = torch.where(self.standing, 0.0, yaw_rate)
            self.command = torch.cat((self.command[:, :2], yaw_rate[:, None]), dim=-1)
