"""Stand check: does a policy keep the G1 up, tall and in place at a zero command?

16 robots on flat ground (CPU MuJoCo) run the zero command ``(0, 0, 0)`` for 10 s with the policy's mean
action. Each robot counts on its first episode only: once it terminates it is out. The check passes when

- at least 90 % of the robots are still up at the end (``up_fraction``),
- their mean base height is at least 0.6 m (``base_height``: the pelvis above the ground plane, averaged
  over every step of the robots that stayed up; the G1 stands at 0.755 m and falls below 0.35 m),
- the mean horizontal drift is at most 0.5 m (``drift``: the xy distance from the spawn at the end, over
  every robot; a fallen one counts where it fell).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["StandCheckConfig", "StandResult", "run_stand", "stand_check"]


@dataclass
class StandCheckConfig:
    """What :func:`run_stand` runs and the thresholds it passes at."""

    num_robots: int = 16
    duration_s: float = 10.0
    seed: int = 0
    min_up_fraction: float = 0.9
    min_base_height: float = 0.6  # m
    max_drift: float = 0.5  # m

    def validate(self) -> None:
        if self.num_robots < 1:
            raise ValueError(f"num_robots must be >= 1, got {self.num_robots}")
        if not self.duration_s > 0:
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")


@dataclass
class StandResult:
    """The numbers of one stand check (see the module docstring) and the thresholds they are held to."""

    robots: int
    fallen: int
    base_height: float  # m, NaN when no robot stayed up
    drift: float  # m
    config: StandCheckConfig

    @property
    def up_fraction(self) -> float:
        return (self.robots - self.fallen) / self.robots

    @property
    def passed(self) -> bool:
        c = self.config
        return (self.up_fraction >= c.min_up_fraction and self.base_height >= c.min_base_height
                and self.drift <= c.max_drift)

    def to_dict(self) -> dict:
        """Plain numbers for JSON (``base_height`` NaN becomes None)."""
        height = None if math.isnan(self.base_height) else self.base_height
        return {"robots": self.robots, "fallen": self.fallen, "up_fraction": self.up_fraction,
                "base_height": height, "drift": self.drift, "passed": self.passed,
                "thresholds": asdict(self.config)}

    def summary(self) -> str:
        verdict = "PASSED" if self.passed else "FAILED"
        return (f"stand check {verdict}: {self.robots - self.fallen}/{self.robots} up, base height "
                f"{self.base_height:.3f} m, drift {self.drift:.3f} m")


def run_stand(policy: TensorDictModuleBase, env: EnvBase, cfg: StandCheckConfig,
              progress: Callable[[int], None] | None = None) -> StandResult:
    """Run every robot of ``env`` (flat ground, the fixed command (0, 0, 0)) for ``cfg.duration_s``."""
    cfg.validate()
    n, dev = env.batch_size[0], env.device
    steps = math.ceil(cfg.duration_s / env.dt - 1e-9)
    alive = torch.ones(n, dtype=torch.bool, device=dev)
    height_sum = torch.zeros(n, device=dev)
    env.set_seed(cfg.seed)
    td = env.reset()
    spawn_xy = td.get("base_pos_w")[:, :2].clone()
    last_xy = spawn_xy.clone()
    for _ in range(steps):
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = policy(td)
        step, td = env.step_and_maybe_reset(td)
        nxt = step.get("next")
        base = nxt.get("base_pos_w")
        last_xy = torch.where(alive[:, None], base[:, :2], last_xy)
        alive = alive & ~nxt.get("terminated").reshape(-1)
        height_sum += base[:, 2] * alive
        if progress is not None:
            progress(1)
    up = int(alive.sum())
    height = float(height_sum[alive].sum()) / (up * steps) if up else math.nan
    drift = float((last_xy - spawn_xy).norm(dim=-1).mean())
    return StandResult(n, n - up, height, drift, cfg)


def stand_check(checkpoint: str | os.PathLike, cfg: StandCheckConfig | None = None,
                progress: bool = True) -> StandResult:
    """The stand check of a training checkpoint: its policy and env settings, stage 1, flat ground, CPU
    MuJoCo, the zero command, ``cfg.num_robots`` robots for ``cfg.duration_s``."""
    from tqdm import tqdm

    from glad_rl.envs import make_env
    from glad_rl.envs.config import with_stage
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy

    cfg = StandCheckConfig() if cfg is None else cfg
    cfg.validate()
    env_cfg = with_stage(checkpoint_env_config(checkpoint), 1)
    policy = load_policy(checkpoint, device="cpu")
    policy.eval()
    env = make_env(backend="cpu", num_envs=cfg.num_robots, terrain="flat", device="cpu", seed=cfg.seed,
                   config=env_cfg, fixed_command=(0.0, 0.0, 0.0), episode_length_s=cfg.duration_s + 1)
    try:
        with tqdm(total=math.ceil(cfg.duration_s / env.dt - 1e-9), desc="stand check", unit="step",
                  disable=not progress, dynamic_ncols=True) as bar:
            return run_stand(policy, env, cfg, progress=bar.update)
    finally:
        env.close()
