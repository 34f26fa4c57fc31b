"""Velocity commands: the paper's (vx ~ U(vx_range), vy = 0, heading-controlled yaw rate) with mjlab's
command mix as options (:class:`~glad_rl.envs.config.CommandConfig`): shares of heading-controlled,
forward-only and standing commands, a random resample interval, and a command-range curriculum on vx.

Pure batched torch on the env's device. The uniform draws come from :meth:`VelocityCommand.draw` (the
env's ``torch.Generator``) and are passed in, so the update itself has no generator and can be fused by
``torch.compile`` with the rest of the env's step; the curriculum's state is tensors (no host read).
"""

from __future__ import annotations

import torch

from glad_rl.envs.config import CommandConfig
from glad_rl.envs.rotations import wrap_to_pi

__all__ = ["VelocityCommand", "FORWARD_MIN_VX"]

#: m/s, the slowest forward-only command (mjlab: ``vx.abs().clamp(min=0.3)``).
FORWARD_MIN_VX = 0.3


def _check_fraction(name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")


class VelocityCommand:
    """Per-env command state.

    Attributes:
        command: (N, 3) current (vx m/s, vy m/s, yaw rate rad/s).
        heading: (N,) target heading (rad, world) of the heading controller.
        lane_heading: (N,) fixed target heading for robots on lane tiles (stepping-stone rows), NaN = free.
        time_left: (N,) seconds until the next resample.
        standing: (N,) bool, the current command is a standing one (0, 0, 0).
        heading_control: (N,) bool, the yaw rate comes from the heading controller.
        vx_max: () m/s, the current top of the vx range (the command-range curriculum's state).
    """

    def __init__(self, cfg: CommandConfig, num_envs: int, device: torch.device):
        self.cfg = cfg
        for name in ("heading_fraction", "forward_fraction", "standing_fraction"):
            _check_fraction(name, getattr(cfg, name))
        interval = cfg.resample_s
        lo, hi = (interval, interval) if isinstance(interval, int | float) else interval
        if not 0.0 < lo <= hi:
            raise ValueError(f"resample_s must be > 0 s (or a range 0 < lo <= hi), got {cfg.resample_s!r}")
        self._resample = (float(lo), float(hi))
        vx_lo, vx_hi = cfg.vx_range
        start = vx_hi if cfg.vx_start_max is None else cfg.vx_start_max
        if not vx_lo <= start <= vx_hi:
            raise ValueError(f"vx_start_max must lie in vx_range {cfg.vx_range}, got {cfg.vx_start_max}")
        self.command = torch.zeros(num_envs, 3, device=device)
        self.heading = torch.zeros(num_envs, device=device)
        self.time_left = torch.zeros(num_envs, device=device)
        self.lane_heading = torch.full((num_envs,), float("nan"), device=device)  # nan: free heading
        self.standing = torch.zeros(num_envs, dtype=torch.bool, device=device)
        self.heading_control = torch.ones(num_envs, dtype=torch.bool, device=device)
        self.vx_max = torch.tensor(float(start), device=device)
        self._err_sum = torch.zeros((), device=device)
        self._err_count = torch.zeros((), device=device)
        self._window_steps = torch.zeros((), dtype=torch.long, device=device)
        fixed = cfg.fixed_command
        self._fixed = None if fixed is None else torch.tensor(fixed, dtype=torch.float32, device=device)
        # Rows of a resample's draws: the paper's two, then one per option in use (so a config that uses
        # none of mjlab's options draws exactly the paper's stream).
        rows = ["vx", "heading"]
        rows += ["stand"] if cfg.standing_fraction > 0 else []
        rows += ["heading_env", "yaw_rate"] if cfg.heading_fraction < 1 else []
        rows += ["forward"] if cfg.forward_fraction > 0 else []
        rows += ["interval"] if lo < hi else []
        self._rows = {name: i for i, name in enumerate(rows)}

    # -- run state ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, torch.Tensor]:
        """The command-range curriculum's state (host tensors): ``vx_max`` and its current window's error
        sum, count and length."""
        return {"vx_max": self.vx_max.cpu().clone(), "err_sum": self._err_sum.cpu().clone(),
                "err_count": self._err_count.cpu().clone(), "window_steps": self._window_steps.cpu().clone()}

    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        dev = self.command.device
        self.vx_max = state["vx_max"].to(dev)
        self._err_sum, self._err_count = state["err_sum"].to(dev), state["err_count"].to(dev)
        self._window_steps = state["window_steps"].to(dev)

    def hold(self, command: torch.Tensor | None) -> None:
        """From now on every env's command is ``command`` (3,) or (N, 3) (vx m/s, vy m/s, yaw rate rad/s), as
        a ``fixed_command`` config holds it (no resampling, no heading controller, no command-range
        curriculum); None goes back to the configured commands at each env's next resample. For a person
        steering the robot (the interactive viewer)."""
        if command is None:
            fixed = self.cfg.fixed_command
            self._fixed = None if fixed is None else torch.tensor(fixed, dtype=torch.float32,
                                                                  device=self.command.device)
            return
        command = torch.as_tensor(command, dtype=torch.float32, device=self.command.device)
        if command.shape[-1:] != (3,) or command.dim() > 2 or not bool(torch.isfinite(command).all()):
            raise ValueError(f"a held command must be finite (3,) or (N, 3) (vx, vy, yaw rate), "
                             f"got {command.tolist()}")
        self._fixed = command
        self.command = command.expand_as(self.command).clone()

    # -- draws and updates -------------------------------------------------------------------------------
    def draw(self, gen: torch.Generator) -> torch.Tensor:
        """A resample's worth of U(0, 1) draws for every env, (rows, N): vx and heading, plus one row per
        mjlab option in use (standing, heading-controlled and its free yaw rate, forward-only, interval)."""
        return torch.rand(len(self._rows), self.command.shape[0], device=self.command.device, generator=gen)

    def resample(self, mask: torch.Tensor, draws: torch.Tensor) -> None:
        """New commands where ``mask`` (N,) is set, from ``draws`` = :meth:`draw` (branch-free: drawn for
        all envs, kept where masked, so the draws do not depend on which envs resample)."""
        cfg, row = self.cfg, self._rows
        lo_s, hi_s = self._resample
        interval = lo_s + (hi_s - lo_s) * draws[row["interval"]] if "interval" in row else lo_s
        self.time_left = torch.where(mask, interval, self.time_left)
        if self._fixed is not None:
            self.command = torch.where(mask[:, None], self._fixed, self.command)
            return
        lo, (h_lo, h_hi) = cfg.vx_range[0], cfg.heading_range
        vx, heading = lo + (self.vx_max - lo) * draws[row["vx"]], h_lo + (h_hi - h_lo) * draws[row["heading"]]
        lane = ~torch.isnan(self.lane_heading)
        control = torch.ones_like(mask)
        yaw_rate = torch.zeros_like(vx)
        if "heading_env" in row:
            control = draws[row["heading_env"]] <= cfg.heading_fraction
            lim = cfg.yaw_rate_limit
            yaw_rate = lim * (2.0 * draws[row["yaw_rate"]] - 1.0)
        if "forward" in row:
            forward = draws[row["forward"]] <= cfg.forward_fraction
            vx = torch.where(forward, vx.clamp(min=FORWARD_MIN_VX), vx)
            yaw_rate = torch.where(forward, 0.0, yaw_rate)
        control = control | lane
        stand = draws[row["stand"]] <= cfg.standing_fraction if "stand" in row else torch.zeros_like(mask)
        vx, yaw_rate = torch.where(stand, 0.0, vx), torch.where(stand, 0.0, yaw_rate)
        self.standing = torch.where(mask, stand, self.standing)
        self.heading_control = torch.where(mask, control, self.heading_control)
        heading = torch.where(lane, self.lane_heading, heading)
        self.heading = torch.where(mask, heading, self.heading)
        new = torch.stack((vx, torch.zeros_like(vx), yaw_rate), -1)
        self.command = torch.where(mask[:, None], new, self.command)

    def update(self, base_yaw: torch.Tensor, dt: float, draws: torch.Tensor) -> None:
        """Advance by ``dt`` s: resample expired commands (from ``draws`` = :meth:`draw`) and recompute the
        heading-controlled yaw rate toward ``heading`` for bases at ``base_yaw`` (N,) rad."""
        self.time_left = self.time_left - dt
        self.resample(self.time_left <= 0.0, draws)
        if self._fixed is None:
            lim = self.cfg.yaw_rate_limit
            controlled = (self.cfg.heading_stiffness * wrap_to_pi(self.heading - base_yaw)).clamp(-lim, lim)
            yaw_rate = torch.where(self.heading_control & ~self.standing, controlled, self.command[:, 2])
            self.command = torch.cat((self.command[:, :2], yaw_rate[:, None]), dim=-1)

    def track(self, lin_vel_b: torch.Tensor, dt: float) -> None:
        """The command-range curriculum (a no-op when ``vx_start_max`` is None): fold this step's xy
        tracking errors |cmd_xy - v_xy| (base frame, ``lin_vel_b`` (N, 3) m/s) of the robots commanded within
        ``vx_widen_step`` of ``vx_max`` into the window; at the window's end widen ``vx_max`` by a step if
        their mean error is under ``vx_widen_error`` (and a robot was in the band), then start a new one."""
        cfg = self.cfg
        if cfg.vx_start_max is None or self._fixed is not None:
            return
        band = (self.command[:, 0] >= self.vx_max - cfg.vx_widen_step - 1e-6) & ~self.standing
        err = (self.command[:, :2] - lin_vel_b[:, :2]).norm(dim=-1)
        self._err_sum = self._err_sum + (err * band).sum()
        self._err_count = self._err_count + band.sum()
        self._window_steps = self._window_steps + 1
        end = self._window_steps >= max(1, round(cfg.vx_widen_window_s / dt))
        good = end & (self._err_count > 0) & (self._err_sum < cfg.vx_widen_error * self._err_count)
        self.vx_max = torch.where(good, (self.vx_max + cfg.vx_widen_step).clamp(max=cfg.vx_range[1]),
                                  self.vx_max)
        self._err_sum = torch.where(end, 0.0, self._err_sum)
        self._err_count = torch.where(end, 0.0, self._err_count)
        self._window_steps = torch.where(end, 0, self._window_steps)
