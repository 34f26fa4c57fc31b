"""Locomotion-quality check: does a policy walk, and how well does it track a forward command?

N robots per command run a fixed forward command ``(vx, 0, 0)`` (no heading controller) for a fixed
time with the policy's mean action, on flat ground or on one level of the stage-1 curriculum layout.
Each robot counts on its first episode only: once it falls (any termination) it is out. After a settle
time the check reports, per command, how many robots stayed up (``WalkResult.standing``) and:

- ``forward_speed`` (m/s): mean base-frame forward velocity;
- ``tracking_error`` (m/s): mean ``|v_xy - (vx, 0)|`` in the base frame;
- ``yaw_drift`` (rad): mean ``|heading change|`` over the measured window, from the base yaw rate;
- ``fall_rate``: share of robots that terminated before the end;
- ``distance`` (m): mean xy distance from the spawn at the end (fallen robots: where they fell);
- ``air_time`` (s): mean swing duration of the touchdowns in the window;
- ``stance_slip`` (m/s): mean horizontal foot speed while the foot stays in contact;
- ``fast_joint_steps``: share of the steps in which some joint turns faster than :data:`JOINT_SPEED_BOUND`
  (10 rad/s), the G1 bridge's damping bound: each such step on the robot would have ended in damping. The
  check samples at the policy's 50 Hz, the bridge at the state's 500 Hz, so on the robot it trips more often.

Every metric but ``fall_rate`` and ``distance`` is over the robots that stayed up to the end: a falling
robot's speed says nothing about walking. With none up they are NaN: ``-`` in the table, ``null`` in
``walk.json``.

Everything is read from the env's outputs (``critic_proprio`` for the velocities, ``foot_pos_w``,
``foot_contact``, ``touchdown``, ``base_pos_w``); nothing reaches into the physics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.envs.observations import critic_base_velocities, critic_joint_velocities
from glad_rl.eval.tables import strict_json

__all__ = ["WalkCheckConfig", "WalkResult", "run_walk", "walk_check", "walk_markdown", "write_walk_results",
           "WALK_METRICS", "ALL_ROBOT_METRICS", "JOINT_SPEED_BOUND"]

#: Reported metrics, in table order, with their units.
WALK_METRICS = {"forward_speed": "m/s", "tracking_error": "m/s", "yaw_drift": "rad", "fall_rate": "",
                "distance": "m", "air_time": "s", "stance_slip": "m/s", "fast_joint_steps": ""}
#: The metrics over every robot; the others are over the robots that stayed up.
ALL_ROBOT_METRICS = ("fall_rate", "distance")
#: rad/s: the G1 bridge's ``SafetyConfig.max_joint_vel``, Unitree's ``joint_vel_out_of_limit`` default.
JOINT_SPEED_BOUND = 10.0


@dataclass
class WalkCheckConfig:
    """What :func:`walk_check` runs (defaults: 64 robots, 0.5 / 1.0 / 1.5 m/s, 10 s, 2 s settle)."""

    commands: tuple[float, ...] = (0.5, 1.0, 1.5)
    num_robots: int = 64
    duration_s: float = 10.0
    settle_s: float = 2.0
    terrain: str = "flat"  # "flat" or "layout" (the stage's curriculum layout at ``level``)
    level: int = 0
    seed: int = 0

    def validate(self) -> None:
        if not self.commands:
            raise ValueError("commands must name at least one forward speed")
        if self.num_robots < 1:
            raise ValueError(f"num_robots must be >= 1, got {self.num_robots}")
        if not 0 <= self.settle_s < self.duration_s:
            raise ValueError(f"need 0 <= settle_s < duration_s, got settle_s={self.settle_s}, "
                             f"duration_s={self.duration_s}")
        if self.terrain not in ("flat", "layout"):
            raise ValueError(f"terrain must be 'flat' or 'layout', got {self.terrain!r}")
        if self.level < 0:
            raise ValueError(f"level must be >= 0, got {self.level}")


@dataclass
class WalkResult:
    """One command's numbers (see the module docstring); ``robots`` ran, ``fallen`` of them fell."""

    command_vx: float
    robots: int
    fallen: int
    metrics: dict[str, float] = field(default_factory=dict)

    @property
    def standing(self) -> int:
        """Robots that stayed up to the end: the ones the gait metrics are over."""
        return self.robots - self.fallen


class _Window:
    """Running per-robot sums of one command's run (robots on their first episode only)."""

    def __init__(self, n: int, device: torch.device):
        z = dict(device=device)
        self.alive = torch.ones(n, dtype=torch.bool, **z)
        self.sums = {k: torch.zeros(n, **z) for k in
                     ("speed", "err", "steps", "air", "touchdowns", "slip", "stance", "fast")}
        self.heading = torch.zeros(n, **z)
        self.air = torch.zeros(n, 2, **z)  # s each foot has been off the ground, through the last step
        self.prev_foot: torch.Tensor | None = None
        self.prev_contact: torch.Tensor | None = None
        self.spawn_xy: torch.Tensor | None = None
        self.last_xy: torch.Tensor | None = None


def run_walk(policy: TensorDictModuleBase, env: EnvBase, vx: float, cfg: WalkCheckConfig,
             progress: Callable[[int], None] | None = None) -> WalkResult:
    """Run every robot of ``env`` (built with the fixed command ``(vx, 0, 0)``) for ``cfg.duration_s``."""
    n, dt, dev = env.batch_size[0], env.dt, env.device
    steps = math.ceil(cfg.duration_s / dt - 1e-9)
    settle = math.ceil(cfg.settle_s / dt - 1e-9)
    w = _Window(n, dev)
    env.set_seed(cfg.seed)
    td = env.reset(_reset_input(env, cfg))
    w.spawn_xy = td.get("base_pos_w")[:, :2].clone()
    w.last_xy = w.spawn_xy.clone()
    for t in range(steps):
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = policy(td)
        step, td = env.step_and_maybe_reset(td)
        _accumulate(w, step.get("next"), vx, dt, measuring=t >= settle)
        if progress is not None:
            progress(1)
    up = w.alive
    s = {k: float(v[up].sum()) for k, v in w.sums.items()}  # the robots that stayed up

    def ratio(num: str, den: str) -> float:
        return s[num] / s[den] if s[den] else math.nan

    fallen = int((~up).sum())
    metrics = {
        "forward_speed": ratio("speed", "steps"),
        "tracking_error": ratio("err", "steps"),
        "yaw_drift": float(w.heading[up].abs().mean()) if up.any() else math.nan,
        "fall_rate": fallen / n,
        "distance": float((w.last_xy - w.spawn_xy).norm(dim=-1).mean()),
        "air_time": ratio("air", "touchdowns"),
        "stance_slip": ratio("slip", "stance"),
        "fast_joint_steps": ratio("fast", "steps"),
    }
    return WalkResult(float(vx), n, fallen, metrics)


def _reset_input(env: EnvBase, cfg: WalkCheckConfig) -> TensorDict | None:
    """On the layout, the env's ``terrain_level`` reset input putting every robot on ``cfg.level``."""
    if cfg.terrain != "layout":
        return None
    level = torch.full(env.batch_size, cfg.level, dtype=torch.long, device=env.device)
    return TensorDict({"terrain_level": level}, batch_size=env.batch_size, device=env.device)


def _accumulate(w: _Window, nxt: TensorDictBase, vx: float, dt: float, measuring: bool) -> None:
    """Fold one step's outputs into ``w``: robots that terminate leave (this step is their last)."""
    ended = nxt.get("terminated").reshape(-1)
    alive = w.alive & ~ended
    lin_vel, ang_vel = critic_base_velocities(nxt.get("critic_proprio"))
    lin, yaw_rate = lin_vel[:, 0:2], ang_vel[:, 2]
    foot, contact = nxt.get("foot_pos_w"), nxt.get("foot_contact")
    w.last_xy = torch.where(w.alive[:, None], nxt.get("base_pos_w")[:, :2], w.last_xy)
    swing = w.air + dt  # a foot touching down in this step was in the air this long
    w.air = torch.where(contact, 0.0, swing)
    if measuring:
        m = alive.float()
        cmd = torch.tensor([vx, 0.0], device=lin.device)
        w.sums["speed"] += lin[:, 0] * m
        w.sums["err"] += (lin - cmd).norm(dim=-1) * m
        w.sums["steps"] += m
        joint_speed = critic_joint_velocities(nxt.get("critic_proprio")).abs()
        w.sums["fast"] += (joint_speed > JOINT_SPEED_BOUND).any(-1).float() * m
        w.heading += yaw_rate * dt * m
        touchdown = nxt.get("touchdown") & alive[:, None]
        w.sums["air"] += (swing * touchdown).sum(-1)
        w.sums["touchdowns"] += touchdown.sum(-1)
        if w.prev_foot is not None:
            still = contact & w.prev_contact & alive[:, None]
            speed = (foot[..., :2] - w.prev_foot[..., :2]).norm(dim=-1) / dt
            w.sums["slip"] += (speed * still).sum(-1)
            w.sums["stance"] += still.sum(-1)
    w.prev_foot, w.prev_contact = foot.clone(), contact.clone()
    w.alive = alive


def walk_check(policy: TensorDictModuleBase, make_env: Callable[[float], EnvBase], cfg: WalkCheckConfig
               ) -> list[WalkResult]:
    """:func:`run_walk` for every command of ``cfg``; ``make_env(vx)`` builds the env for one command."""
    from tqdm import tqdm

    cfg.validate()
    results = []
    policy.eval()
    with tqdm(total=None, desc="walk check", unit="step", dynamic_ncols=True) as bar:
        for vx in cfg.commands:
            env = make_env(vx)
            if bar.total is None:
                bar.total = len(cfg.commands) * math.ceil(cfg.duration_s / env.dt - 1e-9)
                bar.refresh()
            bar.set_description(f"walk check vx={vx:g}")
            results.append(run_walk(policy, env, vx, cfg, progress=bar.update))
            bar.set_postfix(err=f"{results[-1].metrics['tracking_error']:.3f}",
                            fall=f"{results[-1].metrics['fall_rate']:.2f}")
            env.close()
    return results


def walk_markdown(results: Sequence[WalkResult]) -> str:
    """The results as a markdown table, one row per command; ``stayed up`` counts the robots the gait
    metrics are over, and a metric with no robot to be over reads ``-``."""
    head = ["vx cmd (m/s)", "stayed up"] + [f"{k} ({u})" if u else k for k, u in WALK_METRICS.items()]
    lines = ["| " + " | ".join(head) + " |", "|" + "---:|" * len(head)]
    for r in results:
        cells = [f"{r.command_vx:.2f}", f"{r.standing}/{r.robots}"]
        cells += ["-" if math.isnan(r.metrics[k]) else f"{r.metrics[k]:.3f}" for k in WALK_METRICS]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_walk_results(results: Sequence[WalkResult], out_dir: str | Path, meta: dict) -> Path:
    """``walk.json`` (``meta`` + per-command results, each with its ``standing`` count; strict JSON, a
    metric without robots is ``null``) and ``walk.md`` under ``out_dir``; returns the JSON."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "walk.md").write_text(walk_markdown(results))
    path = out / "walk.json"
    records = [{**asdict(r), "standing": r.standing} for r in results]
    path.write_text(strict_json({"meta": meta, "results": records}))
    return path
