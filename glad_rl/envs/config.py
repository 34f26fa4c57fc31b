"""Typed configuration of the G1 locomotion env (every number here is a default, overridable by name).

Paper numbers ("Observation Space", "Action Space", "Training Details" of glad_paper.tex): policy 50 Hz,
map 1.6 m x 1.0 m at 0.05 m (33 x 21 x 3), vx ~ U(0, 1.5) m/s, vy = 0, resampled every 10 s, yaw rate
from a heading controller clipped to [-1, 1] rad/s, ten curriculum levels, stage 2 adds observation
noise, map drift, pushes, torso-mass and friction randomisation. Numbers the paper does not give are
marked with their source (legged_gym / mjlab conventions) or as our choice.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

__all__ = ["SimConfig", "MapConfig", "CommandConfig", "RewardConfig", "TerminationConfig",
           "RandomizationConfig", "EnvConfig", "ENV_PRESETS", "REWARD_PARAMS", "POSTURE_STD_WALKING",
           "COURSE_LENGTH", "COURSE_NAMES", "COURSE_VX", "make_config"]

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
    run 0.005 s x 4 (same 50 Hz): 20 % fewer substeps; MuJoCo then softens the feet's 8 ms contact time
    constant to 2 x timestep = 10 ms (docs/BENCHMARKS.md, "Physics cost of the training scene").

    ``terrain_colliders``: the ``glad_rl.envs.robots.g1.COLLIDER_GROUPS`` that collide with the terrain
    (None: all 23 pairs). A dropped group passes through the terrain and no longer counts as an undesired
    (or, for pelvis / torso / head, fatal) contact.
    """

    timestep: float = 0.004
    decimation: int = 5
    iterations: int = 10
    ls_iterations: int = 20
    pd_natural_freq_hz: float = 10.0  # mjlab's G1 gains; see glad_rl.envs.robots.g1
    nthread: int | None = None  # rollout threads of the CPU backend (None: all cores)
    terrain_colliders: tuple[str, ...] | None = None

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
    """Velocity commands (paper): vx ~ U(0, 1.5) m/s, vy = 0, heading-controlled yaw rate in [-1, 1]."""

    vx_range: tuple[float, float] = (0.0, 1.5)
    resample_s: float = 10.0
    heading_range: tuple[float, float] = (-3.141592653589793, 3.141592653589793)
    heading_stiffness: float = 0.5  # yaw rate = stiffness * heading error (legged_gym)
    yaw_rate_limit: float = 1.0
    fixed_command: tuple[float, float, float] | None = None  # eval mode: (vx, vy, yaw rate), no heading ctrl
    standing_fraction: float = 0.0  # share of resamples that command (0, 0, 0) (mjlab: 0.1)


#: Per-joint posture std (rad) while walking, matched by substring of the joint name (first match wins):
#: mjlab's G1 ``std_walking`` (``mjlab/tasks/velocity/config/g1/env_cfgs.py``): loose knees / hip pitch
#: for the stride, tight hip roll / yaw, ankle roll and waist for balance, moderate arms.
POSTURE_STD_WALKING: tuple[tuple[str, float], ...] = (
    ("hip_pitch", 0.3), ("hip_roll", 0.15), ("hip_yaw", 0.15), ("knee", 0.35), ("ankle_pitch", 0.25),
    ("ankle_roll", 0.1), ("waist_yaw", 0.2), ("waist_roll", 0.08), ("waist_pitch", 0.1),
    ("shoulder_pitch", 0.15), ("shoulder_roll", 0.15), ("shoulder_yaw", 0.1), ("elbow", 0.15),
    ("wrist", 0.3))


@dataclass
class RewardConfig:
    """Weights of the standard locomotion terms; total reward = sum(weight * term) * policy_dt.

    The defaults (preset ``"paper"``) follow legged_gym / unitree_rl_gym's G1 where they exist (our choice
    otherwise). Preset ``"walk"`` (:data:`REWARD_PRESETS`) is mjlab's G1 velocity task. Terms with weight 0
    are not computed or reported. Fields in :data:`REWARD_PARAMS` are parameters of the terms, not weights.
    """

    track_lin_vel_xy: float = 1.0
    track_ang_vel_z: float = 0.5
    tracking_sigma: float = 0.25  # (m/s)^2, exp(-err^2 / sigma)
    tracking_sigma_yaw: float = 0.25  # (rad/s)^2, the yaw-rate kernel's (mjlab: 0.5)
    lin_vel_z: float = -2.0
    ang_vel_xy: float = -0.05
    orientation: float = -1.0
    upright: float = 0.0  # exp(-|gravity_xy|^2 / upright_sigma) (mjlab: 1.0)
    upright_sigma: float = 0.2
    posture: float = 0.0  # exp(-mean_j ((q_j - q_stand_j) / std_j)^2) (mjlab "variable_posture": 1.0)
    posture_std_standing: float = 0.05  # rad, every joint, while the command is below posture_walk_threshold
    posture_std_walking: tuple[tuple[str, float], ...] = POSTURE_STD_WALKING
    posture_walk_threshold: float = 0.05  # m/s of |command xy| and rad/s of |yaw rate|
    joint_limits: float = -5.0
    torques: float = -1e-5
    action_rate: float = -0.01
    feet_air_time: float = 1.0
    air_time_target_s: float = 0.4
    feet_slip: float = -0.2
    foot_clearance: float = 0.0  # sum_feet (h - target)^2 * |v_xy| while commanded to move (mjlab: -2.0)
    foot_swing_height: float = 0.0  # sum_feet at touchdown (peak h - target)^2, moving (mjlab: -0.25)
    foot_height_target: float = 0.1  # m of sole-site height above the terrain under it (mjlab: 0.1)
    undesired_contacts: float = -1.0
    termination: float = -200.0
    alive: float = 0.15  # unitree_rl_gym G1: a per-step bonus so surviving beats the per-step penalties

    def weights(self) -> dict[str, float]:
        """Term name -> weight of every term with a nonzero weight (the parameters are left out)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if f.name not in REWARD_PARAMS and getattr(self, f.name) != 0.0}


#: RewardConfig fields that parameterise terms rather than weigh them.
REWARD_PARAMS = frozenset({"tracking_sigma", "tracking_sigma_yaw", "upright_sigma", "posture_std_standing",
                           "posture_std_walking", "posture_walk_threshold", "air_time_target_s",
                           "foot_height_target"})


@dataclass
class TerminationConfig:
    """Episode ends (paper does not list numbers; ours, legged_gym-like)."""

    episode_length_s: float = 20.0
    max_tilt_rad: float = 1.0  # fall: angle between base z and world z
    min_base_height: float = 0.35  # fall: pelvis height above the terrain under it (m); standing 0.755
    terrain_margin: float = 1.0  # leaving the terrain: base closer than this to the grid edge (m)
    max_joint_vel: float = 200.0  # exploding state: |qvel| above this (rad/s, m/s) -> nan_reset


@dataclass
class RandomizationConfig:
    """Stage-2 randomisation (paper: observation noise, map drift, pushes, torso mass, friction).

    ``None`` switches of :func:`make_config` pick stage 1 = all off (perfect perception), stage 2 = all on.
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

    stage: int = 1
    preset: str = "paper"  # the named set of reward / command / layout choices applied (ENV_PRESETS)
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


#: Named complete sets of reward, command and layout choices (overrides by field name, as
#: :func:`make_config` takes them). ``"paper"``: the defaults above (legged_gym / unitree_rl_gym terms with a
#: termination penalty and an alive bonus). ``"walk"``: mjlab's G1 velocity task
#: (``mjlab/tasks/velocity/velocity_env_cfg.py``, ``config/g1/env_cfgs.py``): exp-kernel tracking 2.0 / 2.0
#: (sigma^2 0.25 / 0.5), upright and a per-joint posture prior, foot clearance and swing height, slip, no
#: termination penalty or alive bonus, no air-time term, 10 % standing commands and flat tiles in the
#: curriculum layout (2 of 9 terrain columns), with one change: action rate -0.01 (legged_gym's), not
#: mjlab's -0.1. At the initial action noise (std 1 on 29 joints, E|a_t - a_t-1|^2 = 58) -0.1 costs 5.8 per
#: second against about 1.6 of positive terms for a falling robot, and since our terminations (pelvis
#: height, pelvis / torso / head contact; mjlab ends only on a 70 deg tilt) let a robot end its episode,
#: dying early paid: in a 16-env CPU run the mean episode length fell from 58 to 8 steps within 80
#: iterations (docs/RESULTS.md). Both presets stay inside the paper's "standard locomotion rewards without
#: handcrafted foothold rewards or terrain-specific shaping"; the actor's observations are the paper's in
#: both (no base linear velocity).
ENV_PRESETS: dict[str, dict] = {
    "paper": {},
    "walk": {
        "track_lin_vel_xy": 2.0, "track_ang_vel_z": 2.0, "tracking_sigma": 0.25, "tracking_sigma_yaw": 0.5,
        "orientation": 0.0, "upright": 1.0, "posture": 1.0, "joint_limits": -1.0, "torques": 0.0,
        "action_rate": -0.01, "feet_air_time": 0.0, "feet_slip": -0.1, "foot_clearance": -2.0,
        "foot_swing_height": -0.25, "termination": 0.0, "alive": 0.0, "standing_fraction": 0.1,
        "layout_types": ("flat", "flat", "stairs_up", "stairs_down", "random_grid", "random_rough", "slopes",
                         "stepping_stones", "gaps"),
    },
}


def make_config(stage: int = 1, preset: str = "paper", **overrides) -> EnvConfig:
    """Stage defaults, then the ``preset`` (:data:`ENV_PRESETS`), then overrides by field name, searched in
    EnvConfig and then in its sections.

    ``make_config(2, pushes=False, episode_length_s=10.0, fixed_command=(1.0, 0.0, 0.0))``.
    Raises ValueError on an unknown stage, preset or field name.
    """
    if stage not in (1, 2):
        raise ValueError(f"unknown stage {stage!r}; choose 1 or 2")
    if preset not in ENV_PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {sorted(ENV_PRESETS)}")
    cfg = EnvConfig(stage=stage, preset=preset)
    if stage == 2:
        r = cfg.randomization
        r.obs_noise = r.map_drift = r.pushes = r.friction = r.torso_mass = True
    sections = [getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                if dataclasses.is_dataclass(getattr(cfg, f.name))]
    for name, value in {**ENV_PRESETS[preset], **overrides}.items():
        for target in (cfg, *sections):
            fields = {f.name for f in dataclasses.fields(target)}
            if name in fields and not dataclasses.is_dataclass(getattr(target, name)):
                setattr(target, name, value)
                break
        else:
            raise ValueError(f"unknown env config field {name!r}")
    return cfg
