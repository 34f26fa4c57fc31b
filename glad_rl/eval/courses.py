"""Run policies on the four test courses with the paper's protocol ("Unseen Terrain Performance").

Protocol: every robot starts facing +x and gets a fixed forward command, vx = 1.0 m/s on courses a
and b and 0.8 m/s on c and d, vy = 0, yaw rate 0, no heading controller (the env's eval mode for a
course name). A robot *succeeds* when its base crosses its course instance's finish line
(``base_pos_w.x >= finish_x``, 10 m past the start line) during its first episode, before any fall,
non-foot contact, termination or NaN reset, and within the time limit. The limit is ours (the paper
does not state one): twice the time the course takes at the commanded speed, 20 s on a/b and 25 s on
c/d. Success is judged from the finish line, never from episode length. Each robot's *progress* is the
farthest its base got past the start line (``finish_x - 10`` m) in that first attempt, clipped to the 10 m:
how far a policy that does not finish gets.

At every touchdown (``"touchdown"``, per foot) of a robot still on its first attempt the runner
records the attention–foothold metrics of :func:`glad_rl.eval.attention_metrics` from the local MHA
weights of that step (heads averaged, as the encoder returns them) and the base-frame xy of the
features, against the foothold moved into the same base frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from glad_rl.envs.config import COURSE_LENGTH, COURSE_NAMES, COURSE_VX
from glad_rl.eval.attention_metrics import METRIC_NAMES, attention_metrics
from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.eval.tables import CourseRun
from glad_rl.modules.map_holes import fill_map_holes, inject_map_holes

#: Time limit = this factor x the time the course takes at the commanded speed (our choice).
TIME_LIMIT_FACTOR = 2.0
#: Failure causes, in the order a robot's first failure is attributed.
FAILURE_CAUSES = ("nan_reset", "fell", "undesired_contact", "terminated", "truncated", "time_limit")


def default_time_limit(course: str) -> float:
    """Seconds allowed on ``course``: 2 x 10 m / commanded vx (20 s on a/b, 25 s on c/d)."""
    if course not in COURSE_VX:
        raise ValueError(f"unknown test course {course!r}; choose from {COURSE_NAMES}")
    return TIME_LIMIT_FACTOR * COURSE_LENGTH / COURSE_VX[course]


@dataclass
class EvalPolicy:
    """A policy under evaluation.

    Attributes:
        label: row name in the tables, e.g. ``"glad (K=32)"``.
        module: tensordict module reading the env's observations and writing ``"action"``; run under
            deterministic exploration (the Gaussian's mean) and in eval mode.
        probe: reads the attention of ``module``'s terrain encoder, or None to skip the metrics.
    """

    label: str
    module: TensorDictModuleBase
    probe: AttentionProbe | None = None


@dataclass
class EvalConfig:
    """What to run: courses, seeds and the per-run settings."""

    courses: tuple[str, ...] = COURSE_NAMES
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)  # paper: five evaluation seeds
    time_limit_s: float | None = None  # None: default_time_limit(course)
    hole_fraction: float = 0.0  # fraction of map cells knocked out, then filled (robustness)
    map_key: str = "height_map"
    attention_metrics: bool = True

    def validate(self) -> None:
        bad = [c for c in self.courses if c not in COURSE_VX]
        if bad or not self.courses:
            raise ValueError(f"unknown test course(s) {bad or self.courses!r}; choose from {COURSE_NAMES}")
        if not self.seeds:
            raise ValueError("need at least one evaluation seed")
        if self.time_limit_s is not None and not self.time_limit_s > 0:
            raise ValueError(f"time_limit_s must be > 0, got {self.time_limit_s}")
        if not 0.0 <= self.hole_fraction < 1.0:
            raise ValueError(f"hole fraction must be in [0, 1), got {self.hole_fraction}")


def foothold_base_xy(foot_pos_w: torch.Tensor, base_pos_w: torch.Tensor, yaw: torch.Tensor) -> torch.Tensor:
    """Feet (B, F, 3) world m -> (B, F, 2) xy in the yaw-aligned base frame the env's map uses.

    The env's map (``glad_rl.envs.elevation_map``) is laid out in the heading frame (origin at the base,
    x along the heading ``yaw`` (B,) rad, z up), so the foothold goes through the same 2-D rotation.
    """
    rel = foot_pos_w[..., :2] - base_pos_w[:, None, :2]
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    return torch.stack((c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1]), dim=-1)


def touchdown_metrics(attention: dict[str, torch.Tensor], cell_xy: torch.Tensor, touchdown: torch.Tensor,
                      foothold_b: torch.Tensor, active: torch.Tensor) -> dict[str, torch.Tensor]:
    """Metrics of every touchdown event of one step.

    Args:
        attention: the encoder's attention dict; ``"local_weights"`` (B, K) over ``"local_indices"``
            (B, K), or over all N features when there are no indices (AME, AME-GC).
        cell_xy: (B, N, 2) base-frame xy (m) of each feature.
        touchdown: (B, 2) bool, per foot (left, right).
        foothold_b: (B, 2, 2) base-frame xy (m) of each foot.
        active: (B,) bool, robots whose events count.

    Returns:
        metric name -> (E,) values for the E events (left feet first, then right).
    """
    weights = attention["local_weights"]
    if "local_indices" in attention:
        idx = attention["local_indices"]
        xy = cell_xy.gather(1, idx.unsqueeze(-1).expand(-1, -1, 2))
    else:
        xy = cell_xy
    # Renormalise: heads-averaged probabilities from a reduced-precision (bf16) forward can miss a row sum
    # of 1 by more than attention_metrics' tolerance; in float32 this changes nothing measurable.
    weights = weights.float() / weights.float().sum(-1, keepdim=True)
    rows = [(touchdown[:, f] & active).nonzero().flatten() for f in range(touchdown.shape[1])]
    parts = [attention_metrics(weights[r], xy[r].float(), foothold_b[r, f].float())
             for f, r in enumerate(rows)]
    return {m: torch.cat([p[m] for p in parts]) for m in METRIC_NAMES}


def _finish_x(env: EnvBase) -> torch.Tensor:
    """(num_envs,) world x (m) of each robot's finish line, from the env's scene: robot ``i`` runs on
    course instance ``env.types[i]``. ValueError off a test course."""
    return env.scene.finish_line_x(env.types).to(env.device)


def run_course(policy: EvalPolicy, env: EnvBase, course: str, seed: int, time_limit_s: float,
               hole_fraction: float = 0.0, map_key: str = "height_map", with_attention: bool = True,
               progress: Callable[[int], None] | None = None) -> CourseRun:
    """Run every robot of ``env`` (a test-course env) once; see the module docstring for success.

    The env is reseeded with ``seed`` first, so every policy run with the same seed meets the same
    initial states and simulator randomisation.

    Args:
        policy: the policy; ``policy.probe`` None skips the attention metrics.
        env: an env on ``course`` (its per-robot ``finish_x`` and control period ``dt`` s are read).
        time_limit_s: robots not across the line after this many seconds fail (``"time_limit"``).
        hole_fraction: knock out this fraction of the actor's map cells each step, then fill them with
            :func:`glad_rl.modules.fill_map_holes` before the policy sees the map.
        progress: called with the number of steps done after each step (a progress bar's ``update``).
    """
    n = env.batch_size[0]
    steps = math.ceil(time_limit_s / env.dt - 1e-9)
    finish_x = _finish_x(env)
    start_x = finish_x - COURSE_LENGTH
    device = env.device
    holes_gen = torch.Generator(device=device).manual_seed(seed)
    active = torch.ones(n, dtype=torch.bool, device=device)
    success = torch.zeros_like(active)
    reach = torch.zeros(n, device=device)
    cause = torch.full((n,), -1, dtype=torch.long, device=device)
    recorded: dict[str, list[torch.Tensor]] = {m: [] for m in METRIC_NAMES}
    probe = policy.probe if with_attention else None
    policy.module.eval()

    env.set_seed(seed)  # same initial states and randomisation for every policy run with this seed
    td = env.reset()
    for done_steps in range(1, steps + 1):
        if hole_fraction > 0:
            holed, valid = inject_map_holes(td.get(map_key), hole_fraction, holes_gen)
            td.set(map_key, fill_map_holes(holed, valid))
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            td = policy.module(td)
        if probe is not None and (td.get("touchdown").any(-1) & active).any():
            _record(recorded, probe, td, active)
        td_step, td = env.step_and_maybe_reset(td)
        _advance(td_step.get("next"), start_x, active, reach)
        _judge(td_step.get("next"), finish_x, active, success, cause)
        if progress is not None:
            progress(1)
        if not active.any():
            if progress is not None:
                progress(steps - done_steps)  # every robot decided: skip the rest of the limit
            break
    cause[active] = FAILURE_CAUSES.index("time_limit")
    counts = {c: int((cause == i).sum()) for i, c in enumerate(FAILURE_CAUSES)}
    metrics = {m: torch.cat(v).cpu().numpy() if v else np.zeros(0) for m, v in recorded.items()}
    return CourseRun(policy.label, course, seed, success.cpu().numpy(), counts,
                     metrics if probe is not None else {}, progress_m=reach.cpu().numpy())


def _record(recorded: dict[str, list[torch.Tensor]], probe: AttentionProbe, td: TensorDictBase,
            active: torch.Tensor) -> None:
    """Append the metrics of this step's touchdowns (robots on their first attempt) to ``recorded``."""
    attention, height_map = probe(td)
    if "local_weights" not in attention:  # no local branch (GLAD w/o local attention)
        return
    foot_b = foothold_base_xy(td.get("foot_pos_w"), td.get("base_pos_w"), td.get("base_yaw"))
    cell_xy = probe.encoder.cnn.cell_points(height_map)[..., :2]
    for m, v in touchdown_metrics(attention, cell_xy, td.get("touchdown"), foot_b, active).items():
        recorded[m].append(v)


def _advance(nxt: TensorDictBase, start_x: torch.Tensor, active: torch.Tensor, reach: torch.Tensor) -> None:
    """Raise ``reach`` (N,) m, the farthest point past ``start_x`` (N,) world m (clipped to the course), of
    every robot still on its first attempt, to its base's x in one step's ``next`` data (before
    :func:`_judge` decides that step)."""
    past = (nxt.get("base_pos_w")[:, 0] - start_x).clamp(0.0, COURSE_LENGTH)
    reach.copy_(torch.where(active, torch.maximum(reach, past), reach))


def _judge(nxt: TensorDictBase, finish_x: torch.Tensor, active: torch.Tensor, success: torch.Tensor,
           cause: torch.Tensor) -> None:
    """Update the first-attempt outcome of every still-active robot from one step's ``next`` data."""
    failed = torch.zeros_like(active)
    for i, key in enumerate(FAILURE_CAUSES[:-1]):
        if key in nxt.keys():
            flag = nxt.get(key).reshape(-1).bool() & active & ~failed
            cause[flag] = i
            failed |= flag
    crossed = (nxt.get("base_pos_w")[:, 0] >= finish_x) & active
    won = crossed & ~failed  # across the line in a step that did not end in a fall or contact
    success |= won
    active &= ~(won | failed)


def evaluate(policies: Iterable[EvalPolicy], make_env: Callable[[str, int], EnvBase],
             cfg: EvalConfig, on_done: Callable[[list[CourseRun]], object] | None = None) -> list[CourseRun]:
    """Every policy x course x seed; ``make_env(course, seed)`` builds (or reuses) the course env.

    One env per (course, seed) is built and shared by all policies, so every method sees identical
    instances and simulator randomisation (the paper's matched protocol). ``on_done(runs)`` is called with
    the runs so far after each (course, seed), e.g. to write them.
    """
    cfg.validate()
    policies = list(policies)
    runs: list[CourseRun] = []
    limits = {c: cfg.time_limit_s or default_time_limit(c) for c in cfg.courses}
    bar = tqdm(total=None, desc="eval", unit="step", dynamic_ncols=True)
    try:
        for course in cfg.courses:
            for seed in cfg.seeds:
                env = make_env(course, seed)
                if bar.total is None:  # steps per run need the env's control period
                    bar.total = len(policies) * len(cfg.seeds) * sum(
                        math.ceil(limits[c] / env.dt - 1e-9) for c in cfg.courses)
                    bar.refresh()
                for policy in policies:
                    bar.set_description(f"{policy.label} course {course} seed {seed}")
                    run = run_course(policy, env, course, seed, limits[course], cfg.hole_fraction,
                                     cfg.map_key, cfg.attention_metrics, progress=bar.update)
                    runs.append(run)
                    bar.set_postfix(success=f"{100 * run.success_rate:.1f}%")
                env.close()
                if on_done is not None:
                    on_done(runs)
    finally:
        bar.close()
    return runs
