"""Typed configuration of the G1 locomotion env: the sections, the presets that fill them, and the one path
every override takes (:func:`make_config`, :func:`with_overrides`).

Paper numbers ("Observation Space", "Action Space", "Training Details" of glad_paper.tex): policy 50 Hz,
map 1.6 m x 1.0 m at 0.05 m (33 x 21 x 3), vx ~ U(0, 1.5) m/s, vy = 0, resampled every 10 s, yaw rate
from a heading controller clipped to [-1, 1] rad/s, ten curriculum levels, stage 2 adds observation
noise, map drift, pushes, torso-mass and friction randomisation. Numbers the paper does not give are
marked with their source (legged_gym / mjlab conventions) or as our choice.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from glad_rl.envs.rewards import RewardConfig
from glad_rl.envs.typed_tree import Path, from_dict, leaf_paths, set_path

__all__ = ["SimConfig", "MapConfig", "CommandConfig", "RewardConfig", "TerminationConfig",
           "RandomizationConfig", "EnvConfig", "ENV_PRESETS", "paper_config", "walk_config", "stand_config",
           "COURSE_LENGTH", "COURSE_NAMES", "COURSE_VX", "make_config", "with_overrides", "with_stage",
           "override_names", "env_config_from_dict"]

#: The four test courses (paper, "Unseen Terrain Performance") by name, with the forward speed (m/s) the
#: env commands on each in eval mode: 1.0 on a and b, 0.8 on c and d.
COURSE_VX = {"a": 1.0, "b": 1.0, "c": 0.8, "d": 0.8}
COURSE_NAMES = tuple(COURSE_VX)
#: m between a course's start and finish line (paper: "each forming a 10 m course").
COURSE_LENGTH = 10.0


@dataclass
class SimConfig:
    """Physics timing. 0.004 s x 5 substeps = 0.02 s policy step (50 Hz, paper).

    ``timestep`` is Menagerie's G1 value; ``iterations``/``ls_iterations`` are raised from Menagerie's
    5/8 (MJX-tuned, flat ground), which hit their cap on rough terrain, to 10/20. mjlab and unitree_rl_gym
    run 0.005 s x 4 (same 50 Hz): fewer substeps, but MuJoCo then softens the feet's 8 ms contact time
    constant to 2 x timestep = 10 ms (docs/BENCHMARKS.md, "Physics cost of the training scene").

    ``terrain_colliders``: the ``glad_rl.envs.robots.g1.COLLIDER_GROUPS`` that collide with the terrain
    (None: all 23 pairs). A dropped group passes through the terrain and no longer counts as an undesired
    (or, for pelvis / torso / head, fatal) contact.

    ``action_delay_substeps``: the first this many substeps of a policy step keep the previous step's
    joint targets, an actuation latency of that many ``timestep`` s (ours, 0 in every preset; the paper
    has none). On the real G1 the policy acts on a state 5-11 ms old (the DDS bridge's median and p99,
    docs/BENCHMARKS.md), and a walker trained without latency tolerates under about 10 ms; 2 substeps
    model 8 ms.
    """

    timestep: float = 0.004
    decimation: int = 5
    iterations: int = 10
    ls_iterations: int = 20
    pd_natural_freq_hz: float = 10.0  # mjlab's G1 gains; see glad_rl.envs.robots.g1
    nthread: int | None = None  # rollout threads of the CPU backend (None: all cores)
    terrain_colliders: tuple[str, ...] | None = None
    action_delay_substeps: int = 0

    @property
    def policy_dt(self) -> float:
        return self.timestep * self.decimation


@dataclass
class MapConfig:
    """Elevation map: (length_points, width_points) = (33, 21) at 0.05 m (paper), yaw-aligned.

    The grid spans x in [x_offset - 0.8, x_offset + 0.8] and y in [-0.5, 0.5] (m) of the yaw-aligned
    base frame; ``x_offset`` = 0.2 m centres it slightly ahead of the base (our choice: a walking robot
    needs more terrain ahead than behind).
    """

    length_points: int = 33
    width_points: int = 21
    resolution: float = 0.05
    x_offset: float = 0.2


@dataclass
class CommandConfig:
    """Velocity commands. Paper: vx ~ U(0, 1.5) m/s, vy = 0, resampled every 10 s, yaw rate from a heading
    controller clipped to [-1, 1] rad/s (every command heading-controlled).

    The command mix follows mjlab's ``UniformVelocityCommand`` (``mdp/velocity_command.py``), each share an
    independent draw per resample: ``heading_fraction`` of the commands are heading-controlled (the rest get a
    yaw rate ~ U(-yaw_rate_limit, yaw_rate_limit)); ``forward_fraction`` are forward-only (vx = max(vx, 0.3),
    yaw rate 0 unless heading-controlled); ``standing_fraction`` are (0, 0, 0). Robots on lane tiles
    (stepping-stone rows) are always heading-controlled along their lane.

    ``vx_start_max`` (None: off) is a command-range curriculum: the top of ``vx_range`` starts there and
    widens by ``vx_widen_step`` each time the mean xy tracking error of the robots commanded within
    ``vx_widen_step`` of the current top, over the last ``vx_widen_window_s`` s of steps, is under
    ``vx_widen_error`` (m/s; 0.2, the walking check's target), up to ``vx_range[1]``.
    """

    vx_range: tuple[float, float] = (0.0, 1.5)
    resample_s: float | tuple[float, float] = 10.0  # s, or a (lo, hi) range drawn per resample (mjlab (3, 8))
    heading_range: tuple[float, float] = (-math.pi, math.pi)
    heading_stiffness: float = 0.5  # yaw rate = stiffness * heading error (legged_gym, mjlab)
    yaw_rate_limit: float = 1.0  # rad/s: the heading controller's clip and the free yaw rates' range
    fixed_command: tuple[float, float, float] | None = None  # eval mode: (vx, vy, yaw rate), no heading ctrl
    heading_fraction: float = 1.0  # share of heading-controlled commands (mjlab: 0.3)
    forward_fraction: float = 0.0  # share of forward-only commands (mjlab: 0.2)
    standing_fraction: float = 0.0  # share of resamples that command (0, 0, 0) (mjlab: 0.1)
    vx_start_max: float | None = None  # m/s, initial top of vx_range (None: no command-range curriculum)
    vx_widen_step: float = 0.1  # m/s
    vx_widen_error: float = 0.2  # m/s
    vx_widen_window_s: float = 20.0  # s of policy steps (one episode) per decision


@dataclass
class TerminationConfig:
    """Episode ends (the paper gives no numbers; ours, legged_gym-like).

    Falls (``terminated``, ``fell``): a tilt over ``max_tilt_rad``, the pelvis under ``min_base_height``, or a
    pelvis / torso / head terrain contact. Time-outs (``truncated``, bootstrapped by GAE): the episode's
    length, and the base coming within ``terrain_margin`` of the layout's edge (mjlab's
    ``out_of_terrain_bounds``, a time-out too). A diverged physics world (``nan_reset``) is terminated
    with zero reward: its next state is a placeholder, nothing to bootstrap from.
    """

    episode_length_s: float = 20.0
    max_tilt_rad: float = 1.0  # fall: angle between base z and world z (mjlab: 70 deg)
    min_base_height: float = 0.35  # fall: pelvis lower above the terrain (m; standing 0.755; 0: off)
    fatal_contacts: bool = True  # fall: a pelvis / torso / head terrain contact
    terrain_margin: float = 1.0  # m; the map reaches 1.0 m ahead of the base, so it stays on the grid
    max_joint_vel: float = 200.0  # exploding state: |qvel| above this (rad/s, m/s) -> nan_reset


@dataclass
class RandomizationConfig:
    """Stage-2 randomisation (paper: observation noise, map drift, pushes, torso mass, friction).

    The five switches are the stage's (:func:`paper_config`): stage 1 all off (perfect perception), stage 2
    all on.
    Magnitudes: uniform noise as in legged_gym (ang vel 0.2, gravity 0.05, joint pos 0.01, joint vel 1.5),
    the rest our choice.
    """

    obs_noise: bool = False
    noise_ang_vel: float = 0.2
    noise_gravity: float = 0.05
    noise_joint_pos: float = 0.01
    noise_joint_vel: float = 1.5
    noise_map_z: float = 0.02  # per-step, per-cell height noise (m)
    map_drift: bool = False
    drift_xy: float = 0.05  # per-episode xy offset of the scan, U(-a, a) m
    drift_z: float = 0.03  # per-episode z offset of the scan, U(-a, a) m
    pushes: bool = False
    push_interval_s: float = 8.0
    push_vel_xy: float = 0.5  # added base velocity U(-a, a) m/s
    friction: bool = False
    friction_range: tuple[float, float] = (0.4, 1.2)
    torso_mass: bool = False
    torso_mass_added_kg: tuple[float, float] = (-1.0, 3.0)
    init_joint_noise: float = 0.05  # reset joint offsets U(-a, a) rad (always on)


@dataclass
class EnvConfig:
    """Everything :class:`~glad_rl.envs.locomotion.G1LocomotionEnv` needs besides backend and terrain."""

    stage: int = 1  # set by the preset function (make_config), not by an override
    preset: str = "paper"  # the preset it was made from (ENV_PRESETS); set by it, not by an override
    sim: SimConfig = field(default_factory=SimConfig)
    map: MapConfig = field(default_factory=MapConfig)
    commands: CommandConfig = field(default_factory=CommandConfig)
    rewards: RewardConfig = field(default_factory=RewardConfig)
    terminations: TerminationConfig = field(default_factory=TerminationConfig)
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    action_clip: float = 3.0  # actions clipped to [-clip, clip] policy units before scaling
    num_levels: int = 10  # curriculum levels (paper)
    init_level_max: int = 4  # initial level ~ U{0..init_level_max} (legged_gym uses 5 of 10)
    layout_types: tuple[str, ...] | None = None  # training layout: subset of the stage's terrain types
    layout_tile_size: float = 8.0  # training layout tile side (m)
    layout_border: float = 4.0  # m of flat ground around the training layout's tiles
    layout_resolution: float = 0.025  # training layout grid spacing (m)
    # Grid spacing (m) of the layout tiles whose type allows it (stage 1: all but stepping stones; stage 2:
    # stairs, gaps, obstacles), e.g. 0.1; None: every tile at layout_resolution. See TerrainLayout.
    layout_coarse_resolution: float | None = None
    layout_split: str = "none"  # training layout as hfields: "none" or "tiles" (one per tile; TerrainLayout)
    course_instances: int = 64  # eval: course instances side by side
    course_seed: int = 0  # eval: course seed
    check_action: bool = True  # raise on a non-finite action (one host sync per step)
    # torch.compile the tensor math of a step, a reset and a respawn, one graph each: fuses a few
    # hundred small ops; the first reset and step pay the compile (docs/BENCHMARKS.md has its cost).
    compile_math: bool = False
    # Observation keys (contract names).
    proprio_key: str = "proprio"
    height_map_key: str = "height_map"
    critic_proprio_key: str = "critic_proprio"
    critic_height_map_key: str = "critic_height_map"


#: The walk preset's layout border (m): a robot walking straight at the top command speed (1.5 m/s) for a
#: whole episode (20 s) from a spawn slot of an outer tile (4 m from the tile's edge) stays over 1 m (the
#: terrain margin) inside the grid: 30 - 4 + 1 = 27 m, rounded up (slots sit on grid points).
_WALK_BORDER = 28.0


def paper_config(stage: int = 1) -> EnvConfig:
    """The paper's env: the defaults above (legged_gym / unitree_rl_gym reward terms with a termination
    penalty and an alive bonus); stage 2 switches on observation noise, map drift, pushes, friction and
    torso-mass randomisation."""
    cfg = EnvConfig(stage=stage, preset="paper")
    if stage == 2:
        r = cfg.randomization
        r.obs_noise = r.map_drift = r.pushes = r.friction = r.torso_mass = True
    return cfg


def walk_config(stage: int = 1) -> EnvConfig:
    """The paper's env with mjlab 1.6.0's G1 velocity task (``mjlab/tasks/velocity/velocity_env_cfg.py``,
    ``config/g1/env_cfgs.py``), term by term in docs/ARCHITECTURE.md "Reward terms": its rewards, weights
    and parameters, its command mix, its 70 deg fall, flat tiles in the curriculum layout (2 of 9 terrain
    columns) and a border no robot walks off in an episode.

    Kept different: action rate -0.01 (legged_gym's), not mjlab's -0.1, which taught our robots to end
    their episodes early (docs/RESULTS.md); the paper's commands (vx >= 0, vy = 0, vx up to 1.5 m/s reached
    by a command-range curriculum from 1.0) and observations (no base linear velocity for the actor); no
    randomisation in stage 1 (the paper's stage 1 has perfect perception).
    """
    cfg = paper_config(stage)
    cfg.preset = "walk"
    r = cfg.rewards
    for legged_gym_only in (r.track_lin_vel_xy, r.track_ang_vel_z, r.lin_vel_z, r.ang_vel_xy, r.orientation,
                            r.torques, r.feet_air_time, r.undesired_contacts, r.termination, r.alive):
        legged_gym_only.weight = 0.0
    r.track_lin_vel.weight, r.track_lin_vel.sigma = 2.0, 0.25
    r.track_ang_vel.weight, r.track_ang_vel.sigma = 2.0, 0.5
    r.upright.weight = 1.0
    r.posture.weight = 1.0
    r.body_ang_vel.weight = -0.05
    r.angular_momentum.weight = -0.02
    r.joint_limits.weight, r.joint_limits.soft_limit_factor = -1.0, 0.9
    r.action_rate.weight = -0.01
    r.feet_slip.weight, r.feet_slip.command_threshold = -0.1, 0.05
    r.foot_clearance.weight = -2.0
    r.foot_swing_height.weight = -0.25
    r.soft_landing.weight = -1e-5
    r.self_collisions.weight = -4.0
    c = cfg.commands
    c.heading_fraction, c.forward_fraction, c.standing_fraction = 0.3, 0.2, 0.1
    c.resample_s, c.yaw_rate_limit, c.vx_start_max = (3.0, 8.0), 0.5, 1.0
    cfg.terminations.max_tilt_rad = math.radians(70.0)
    cfg.layout_types = ("flat", "flat", "stairs_up", "stairs_down", "random_grid", "random_rough", "slopes",
                        "stepping_stones", "gaps")
    cfg.layout_border = _WALK_BORDER
    return cfg


def stand_config(stage: int = 1) -> EnvConfig:
    """The walk preset with every command (0, 0, 0) (mjlab's standing share at 1), nothing else changed:
    the first skill a policy trained on a CPU can show (the G1 falls in 1.4 s under zero actions)."""
    cfg = walk_config(stage)
    cfg.preset = "stand"
    cfg.commands.standing_fraction = 1.0
    return cfg


#: The presets by name, for ``--preset`` and :func:`make_config`: each a function of the stage that returns
#: the whole config (a variant derives from its base's function).
ENV_PRESETS: dict[str, Callable[[int], EnvConfig]] = {
    "paper": paper_config, "walk": walk_config, "stand": stand_config}

#: Fields a preset function sets and no override may change.
_NOT_OVERRIDABLE = {("stage",), ("preset",)}


@functools.cache
def _names() -> tuple[dict[str, Path], dict[str, list[str]]]:
    """(name -> path, ambiguous short name -> the full names it could mean); see :func:`override_names`."""
    paths = [p for p in leaf_paths(EnvConfig) if p not in _NOT_OVERRIDABLE]
    full = {".".join(p): p for p in paths}
    short: dict[str, list[Path]] = {}
    for p in paths:
        if len(p) > 1:
            short.setdefault(".".join(p[1:]), []).append(p)
        if p[0] == "rewards" and p[-1] == "weight":
            short.setdefault(p[1], []).append(p)
    names, ambiguous = dict(full), {}
    for name, found in short.items():
        if len(found) > 1:
            ambiguous[name] = sorted(".".join(p) for p in found)
        elif name not in full:  # a full path always means itself
            names[name] = found[0]
    return names, ambiguous


def override_names() -> dict[str, Path]:
    """Every name an override may use -> the path of the field it sets: the full dotted path
    (``terminations.max_tilt_rad``, ``rewards.posture.std_standing``), the same without its section
    (``max_tilt_rad``, ``posture.std_standing``) where no other field shares it, and a reward term's name
    for its weight (``alive`` = ``rewards.alive.weight``)."""
    return _names()[0]


def _path_of(name: str) -> Path:
    names, ambiguous = _names()
    if name in names:
        return names[name]
    if name in ambiguous:
        raise ValueError(f"env config name {name!r} is ambiguous; write one of {ambiguous[name]}")
    if name in ("stage", "preset"):
        raise ValueError(f"{name!r} is not an override: pick it with make_config(stage, preset)")
    raise ValueError(f"unknown env config field {name!r}")


def with_overrides(cfg: EnvConfig, **overrides) -> EnvConfig:
    """A copy of ``cfg`` with each override set by name (:func:`override_names`), its value checked
    against the field's type. ValueError naming an unknown or ambiguous name or a value of the wrong type.
    Names with dots go in as a dict: ``with_overrides(cfg, **{"posture.std_standing": 0.1})``."""
    out = copy.deepcopy(cfg)
    for name, value in overrides.items():
        set_path(out, _path_of(name), value)
    return out


def make_config(stage: int = 1, preset: str = "paper", **overrides) -> EnvConfig:
    """The env config of a run, resolved once: the ``preset``'s function (:data:`ENV_PRESETS`) for
    ``stage``, then ``overrides`` (:func:`with_overrides`).

    ``make_config(2, pushes=False, episode_length_s=10.0, fixed_command=(1.0, 0.0, 0.0))``.
    Raises ValueError on an unknown stage, preset or field name.
    """
    if stage not in (1, 2):
        raise ValueError(f"unknown stage {stage!r}; choose 1 or 2")
    if preset not in ENV_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(ENV_PRESETS)}")
    return with_overrides(ENV_PRESETS[preset](stage), **overrides)


def with_stage(cfg: EnvConfig, stage: int) -> EnvConfig:
    """``cfg`` as an env of ``stage`` (an evaluation of a stage-1 policy under stage-2 noise, say): a copy
    with the stage (which also picks the curriculum layout) and the stage's five randomisation switches
    (:func:`paper_config`); ``cfg`` itself, copied, where the stage is already its own."""
    if stage not in (1, 2):
        raise ValueError(f"unknown stage {stage!r}; choose 1 or 2")
    out = copy.deepcopy(cfg)
    if stage != cfg.stage:
        out.stage = stage
        r = out.randomization
        r.obs_noise = r.map_drift = r.pushes = r.friction = r.torso_mass = stage == 2
    return out


def env_config_from_dict(data: dict) -> EnvConfig:
    """The :class:`EnvConfig` that ``dataclasses.asdict`` wrote as ``data`` (a checkpoint's, a sidecar's),
    rebuilt field by field; ValueError naming a field this code does not have or a value of the wrong
    type."""
    return from_dict(EnvConfig, data)
