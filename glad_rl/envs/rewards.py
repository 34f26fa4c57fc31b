"""Locomotion reward terms, each declared once: ``@reward_term(weight, **params)`` over a function
``(RewardInputs, params) -> (N,)``. The declarations make :class:`RewardConfig` (one weight field per term,
defaulting to the ``paper`` preset's weight, and one field per parameter), so adding a term is one function
here; the env only supplies :class:`RewardInputs`.

Forms follow legged_gym (``_reward_*`` of ``legged_robot.py``) and mjlab 1.6.0's velocity task
(``mjlab/tasks/velocity/mdp/rewards.py``, ``mjlab/envs/mdp/rewards.py``); docs/ARCHITECTURE.md "Reward terms"
sets each beside mjlab's. Only the terms with a nonzero weight are computed; the total reward is
``sum(weight * term) * policy_dt`` (mjlab's ``scale_by_dt``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import torch

__all__ = ["RewardInputs", "RewardTerm", "TERMS", "REWARD_PARAMS", "RewardConfig", "RewardFunction",
           "compute_reward_terms", "posture_std_walking", "swing_peak_update", "POSTURE_STD_WALKING",
           "POSTURE_STD_RUNNING"]


@dataclass
class RewardInputs:
    """What the reward terms read (N = num_envs, J = 29 joints).

    lin_vel_b, ang_vel_b: (N, 3) base (pelvis) velocities in the base frame (m/s, rad/s). gravity_b: (N, 3)
    unit gravity in the base frame; torso_gravity_b: the same in the ``torso_link`` frame. torso_ang_vel_w:
    (N, 3) rad/s, torso angular velocity in the world frame. angular_momentum: (N, 3) kg m^2/s, whole robot
    about its centre of mass. command: (N, 3) (vx, vy, yaw rate). joint_pos: (N, J) rad; joint_range: (J, 2)
    rad, the model's [low, high]; joint_pos_stand: (J,) rad. torques: (N, J) N m. action, prev_action:
    (N, J). feet_contact, touchdown: (N, 2) bool. air_time: (N, 2) s at touchdown. feet_vel_w: (N, 2, 3) m/s.
    feet_force: (N, 2, 3) N, net terrain contact force per foot. foot_height: (N, 2) m of the sole sites above
    the terrain under them. swing_peak: (N, 2) m, the highest ``foot_height`` of the swing that ends at
    this step's touchdown (0 elsewhere). self_contact_force: (N,) N, the strongest robot-robot contact (0:
    none). undesired_count: (N,) contacts. terminated: (N,) bool (not time-outs).
    """

    lin_vel_b: torch.Tensor
    ang_vel_b: torch.Tensor
    gravity_b: torch.Tensor
    torso_gravity_b: torch.Tensor
    torso_ang_vel_w: torch.Tensor
    angular_momentum: torch.Tensor
    command: torch.Tensor
    joint_pos: torch.Tensor
    joint_range: torch.Tensor
    joint_pos_stand: torch.Tensor
    torques: torch.Tensor
    action: torch.Tensor
    prev_action: torch.Tensor
    feet_contact: torch.Tensor
    touchdown: torch.Tensor
    air_time: torch.Tensor
    feet_vel_w: torch.Tensor
    feet_force: torch.Tensor
    foot_height: torch.Tensor
    swing_peak: torch.Tensor
    self_contact_force: torch.Tensor
    undesired_count: torch.Tensor
    terminated: torch.Tensor


@dataclass(frozen=True)
class RewardTerm:
    """A declared term: ``fn(inputs, params) -> (N,)``, its ``paper``-preset ``weight`` and the names of the
    parameters it reads (fields of :class:`RewardConfig`)."""

    fn: Callable[[RewardInputs, Any], torch.Tensor]
    weight: float
    params: tuple[str, ...]


#: Term name -> :class:`RewardTerm`, in declaration order.
TERMS: dict[str, RewardTerm] = {}
_PARAM_DEFAULTS: dict[str, Any] = {}


def reward_term(weight: float, **params: Any) -> Callable:
    """Declare the decorated function as the term of its name, with ``weight`` and its parameters'
    defaults (``name=value``; a parameter two terms share is declared with the same default in both)."""

    def register(fn: Callable) -> Callable:
        for name, value in params.items():
            if _PARAM_DEFAULTS.get(name, value) != value:
                raise TypeError(f"reward parameter {name!r} declared with two defaults")
            _PARAM_DEFAULTS[name] = value
        TERMS[fn.__name__] = RewardTerm(fn, weight, tuple(params))
        return fn

    return register


def swing_peak_update(peak: torch.Tensor, height: torch.Tensor, contact: torch.Tensor,
                      touchdown: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """mjlab's swing-peak bookkeeping (``feet_swing_height``), all (N, 2): the running ``peak`` foot height
    grows with ``height`` while a foot is in the air (not ``contact``), is read at ``touchdown`` and then
    cleared. Returns (the new running peak, the peak read this step: 0 where no touchdown)."""
    peak = torch.where(contact, peak, torch.maximum(peak, height))
    return torch.where(touchdown, 0.0, peak), torch.where(touchdown, peak, 0.0)


def _command_speed(x: RewardInputs) -> torch.Tensor:
    """(N,) mjlab's "total command": |command xy| + |yaw rate|."""
    return x.command[:, :2].norm(dim=-1) + x.command[:, 2].abs()


def _gate(x: RewardInputs, threshold: float | None) -> torch.Tensor:
    """(N,) 1.0 where the command's total speed exceeds ``threshold`` (None: everywhere)."""
    if threshold is None:
        return torch.ones_like(x.command[:, 0])
    return (_command_speed(x) > threshold).float()


#: Per-joint posture std (rad) while walking, matched by substring of the joint name (first match wins):
#: mjlab's G1 ``std_walking`` (``mjlab/tasks/velocity/config/g1/env_cfgs.py``): loose knees / hip pitch
#: for the stride, tight hip roll / yaw, ankle roll and waist for balance, moderate arms.
POSTURE_STD_WALKING: tuple[tuple[str, float], ...] = (
    ("hip_pitch", 0.3), ("hip_roll", 0.15), ("hip_yaw", 0.15), ("knee", 0.35), ("ankle_pitch", 0.25),
    ("ankle_roll", 0.1), ("waist_yaw", 0.2), ("waist_roll", 0.08), ("waist_pitch", 0.1),
    ("shoulder_pitch", 0.15), ("shoulder_roll", 0.15), ("shoulder_yaw", 0.1), ("elbow", 0.15),
    ("wrist", 0.3))
#: mjlab's G1 ``std_running``: about 1.5-2x the walking stds.
POSTURE_STD_RUNNING: tuple[tuple[str, float], ...] = (
    ("hip_pitch", 0.5), ("hip_roll", 0.2), ("hip_yaw", 0.2), ("knee", 0.6), ("ankle_pitch", 0.35),
    ("ankle_roll", 0.15), ("waist_yaw", 0.3), ("waist_roll", 0.08), ("waist_pitch", 0.2),
    ("shoulder_pitch", 0.5), ("shoulder_roll", 0.2), ("shoulder_yaw", 0.15), ("elbow", 0.35),
    ("wrist", 0.3))


@reward_term(1.0, tracking_sigma=0.25)
def track_lin_vel_xy(x, p):
    """legged_gym: exp(-|cmd_xy - v_xy|^2 / sigma), sigma in (m/s)^2."""
    return torch.exp(-(x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1) / p.tracking_sigma)


@reward_term(0.0, tracking_sigma=0.25)
def track_lin_vel(x, p):
    """mjlab ``track_linear_velocity``: exp(-(|cmd_xy - v_xy|^2 + v_z^2) / sigma)."""
    err = (x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1) + x.lin_vel_b[:, 2].square()
    return torch.exp(-err / p.tracking_sigma)


@reward_term(0.5, tracking_sigma_yaw=0.25)
def track_ang_vel_z(x, p):
    """legged_gym: exp(-(cmd_yaw - w_z)^2 / sigma), sigma in (rad/s)^2."""
    return torch.exp(-(x.command[:, 2] - x.ang_vel_b[:, 2]).square() / p.tracking_sigma_yaw)


@reward_term(0.0, tracking_sigma_yaw=0.25)
def track_ang_vel(x, p):
    """mjlab ``track_angular_velocity``: exp(-((cmd_yaw - w_z)^2 + |w_xy|^2) / sigma)."""
    err = (x.command[:, 2] - x.ang_vel_b[:, 2]).square() + x.ang_vel_b[:, :2].square().sum(-1)
    return torch.exp(-err / p.tracking_sigma_yaw)


@reward_term(-2.0)
def lin_vel_z(x, p):
    """legged_gym: v_z^2 of the base."""
    return x.lin_vel_b[:, 2].square()


@reward_term(-0.05)
def ang_vel_xy(x, p):
    """legged_gym: |w_xy|^2 of the base, base frame."""
    return x.ang_vel_b[:, :2].square().sum(-1)


@reward_term(-1.0)
def orientation(x, p):
    """legged_gym: |gravity_xy|^2 in the base frame."""
    return x.gravity_b[:, :2].square().sum(-1)


@reward_term(0.0, upright_sigma=0.2)
def upright(x, p):
    """mjlab ``upright`` on ``torso_link``: exp(-|gravity_xy in the torso frame|^2 / sigma)."""
    return torch.exp(-x.torso_gravity_b[:, :2].square().sum(-1) / p.upright_sigma)


@reward_term(0.0, posture_std_standing=0.05, posture_std_walking=POSTURE_STD_WALKING,
             posture_std_running=POSTURE_STD_RUNNING, posture_walk_threshold=0.05, posture_run_threshold=1.5)
def posture(x, p):
    """mjlab ``variable_posture``: exp(-mean_j ((q_j - q_stand_j) / std_j)^2), std by the command's total
    speed s = |cmd_xy| + |yaw rate|: standing below ``posture_walk_threshold``, walking below
    ``posture_run_threshold``, running above."""
    s = _command_speed(x)[:, None]
    std = torch.where(s < p.posture_walk_threshold, p.posture_std_standing,
                      torch.where(s < p.posture_run_threshold, p.posture_std_walking, p.posture_std_running))
    return torch.exp(-((x.joint_pos - x.joint_pos_stand) / std).square().mean(-1))


@reward_term(0.0)
def body_ang_vel(x, p):
    """mjlab ``body_angular_velocity_penalty`` on ``torso_link``: |w_xy|^2, world frame."""
    return x.torso_ang_vel_w[:, :2].square().sum(-1)


@reward_term(0.0)
def angular_momentum(x, p):
    """mjlab ``angular_momentum_penalty``: |L|^2 of the whole robot about its centre of mass."""
    return x.angular_momentum.square().sum(-1)


@reward_term(-5.0, joint_soft_limit_factor=1.0)
def joint_limits(x, p):
    """mjlab ``joint_pos_limits`` (legged_gym ``dof_pos_limits``): sum_j of how far q_j lies outside its
    soft range, the model's range scaled by ``joint_soft_limit_factor`` about its middle (rad)."""
    mid = x.joint_range.mean(-1)
    half = 0.5 * (x.joint_range[:, 1] - x.joint_range[:, 0]) * p.joint_soft_limit_factor
    return ((mid - half - x.joint_pos).clamp(min=0.0) + (x.joint_pos - mid - half).clamp(min=0.0)).sum(-1)


@reward_term(-1e-5)
def torques(x, p):
    """legged_gym: sum_j tau_j^2 (N m)^2."""
    return x.torques.square().sum(-1)


@reward_term(-0.01)
def action_rate(x, p):
    """legged_gym / mjlab ``action_rate_l2``: |a_t - a_t-1|^2."""
    return (x.action - x.prev_action).square().sum(-1)


@reward_term(1.0, air_time_target_s=0.4)
def feet_air_time(x, p):
    """legged_gym: sum_feet (air time - target) at touchdown, while |cmd_xy| > 0.1 m/s."""
    moving = (x.command[:, :2].norm(dim=-1) > 0.1).float()
    return ((x.air_time - p.air_time_target_s) * x.touchdown.float()).sum(-1) * moving


@reward_term(-0.2, slip_command_threshold=None)
def feet_slip(x, p):
    """mjlab ``feet_slip``: sum_feet |v_xy|^2 of feet in contact; only while the command's total speed exceeds
    ``slip_command_threshold`` (None: always, legged_gym's)."""
    slip = (x.feet_vel_w[..., :2].square().sum(-1) * x.feet_contact.float()).sum(-1)
    return slip * _gate(x, p.slip_command_threshold)


@reward_term(0.0, foot_height_target=0.1, foot_command_threshold=0.05)
def foot_clearance(x, p):
    """mjlab ``feet_clearance``: sum_feet |h - target| * |v_xy| (m * m/s), while commanded to move."""
    speed = x.feet_vel_w[..., :2].norm(dim=-1)
    cost = ((x.foot_height - p.foot_height_target).abs() * speed).sum(-1)
    return cost * _gate(x, p.foot_command_threshold)


@reward_term(0.0, foot_height_target=0.1, foot_command_threshold=0.05)
def foot_swing_height(x, p):
    """mjlab ``feet_swing_height``: sum_feet at touchdown (peak height / target - 1)^2, while commanded to
    move."""
    cost = ((x.swing_peak / p.foot_height_target - 1.0).square() * x.touchdown.float()).sum(-1)
    return cost * _gate(x, p.foot_command_threshold)


@reward_term(0.0, foot_command_threshold=0.05)
def soft_landing(x, p):
    """mjlab ``soft_landing``: sum_feet |contact force| (N) at touchdown, while commanded to move."""
    cost = (x.feet_force.norm(dim=-1) * x.touchdown.float()).sum(-1)
    return cost * _gate(x, p.foot_command_threshold)


@reward_term(0.0, self_collision_force=10.0)
def self_collisions(x, p):
    """mjlab ``self_collision_cost``, per policy step: 1 if a robot-robot contact pushes harder than
    ``self_collision_force`` (N) at the step's last substep (mjlab counts the substeps of the step)."""
    return (x.self_contact_force > p.self_collision_force).float()


@reward_term(-1.0)
def undesired_contacts(x, p):
    """legged_gym ``collision``: terrain contacts of knees, thighs, hips, arms and hands."""
    return x.undesired_count


@reward_term(-200.0)
def termination(x, p):
    """legged_gym: 1 on a fall (not on a time-out)."""
    return x.terminated.float()


@reward_term(0.15)
def alive(x, p):
    """unitree_rl_gym G1: a per-step bonus so surviving beats the per-step penalties."""
    return 1.0 - x.terminated.float()


#: RewardConfig fields that parameterise terms rather than weigh them.
REWARD_PARAMS = frozenset(_PARAM_DEFAULTS)


def _weights(self) -> dict[str, float]:
    """Term name -> weight of every term with a nonzero weight (the parameters are left out)."""
    return {name: getattr(self, name) for name in TERMS if getattr(self, name) != 0.0}


#: The weight of each term of :data:`TERMS` (default: its ``paper``-preset weight) and each parameter.
RewardConfig = dataclasses.make_dataclass(
    "RewardConfig",
    [(name, float, dataclasses.field(default=term.weight)) for name, term in TERMS.items()]
    + [(name, Any, dataclasses.field(default=value)) for name, value in _PARAM_DEFAULTS.items()],
    namespace={"weights": _weights, "__doc__": "Weights of the reward terms (:data:`TERMS`, one field each, "
               "default the ``paper`` preset's) and their parameters; total reward = sum(weight * term) * "
               "policy_dt. Terms with weight 0 are not computed or reported.", "__module__": __name__})


def posture_std_walking(joint_names: tuple[str, ...], table: tuple[tuple[str, float], ...]) -> list[float]:
    """Per-joint std (rad) from ``table`` ((substring, std), ...): the first entry whose substring is in the
    joint's name. Raises ValueError naming a joint that no entry matches."""
    out = []
    for name in joint_names:
        std = next((s for key, s in table if key in name), None)
        if std is None:
            raise ValueError(f"posture std table has no entry for joint {name!r}")
        if not std > 0:
            raise ValueError(f"posture std of joint {name!r} must be > 0, got {std}")
        out.append(float(std))
    return out


def _is_joint_table(value: Any) -> bool:
    return isinstance(value, tuple) and bool(value) and all(
        isinstance(e, tuple) and len(e) == 2 and isinstance(e[0], str) for e in value)


class RewardFunction:
    """The nonzero-weight terms of ``cfg`` with their parameters resolved once: per-joint tables
    ((substring, value), ...) become (J,) tensors on ``device`` in ``joint_names`` order.

    ``RewardFunction(cfg, g1.JOINT_NAMES, device)(inputs)`` -> {term name: (N,) unweighted}.
    """

    def __init__(self, cfg, joint_names: tuple[str, ...], device: torch.device | str = "cpu"):
        self.weights = cfg.weights()
        params = {}
        for name in REWARD_PARAMS:
            value = getattr(cfg, name)
            if _is_joint_table(value):
                value = torch.tensor(posture_std_walking(joint_names, value), dtype=torch.float32,
                                     device=device)
            params[name] = value
        self.params = SimpleNamespace(**params)

    def __call__(self, x: RewardInputs) -> dict[str, torch.Tensor]:
        return {name: TERMS[name].fn(x, self.params) for name in self.weights}


def compute_reward_terms(x: RewardInputs, cfg, joint_names: tuple[str, ...] | None = None
                         ) -> dict[str, torch.Tensor]:
    """Unweighted terms (N,) by name, for the terms with a nonzero weight (the keys of ``cfg.weights()``);
    ``joint_names`` default to the G1's."""
    if joint_names is None:
        from glad_rl.envs.robots.g1 import JOINT_NAMES as joint_names
    return RewardFunction(cfg, joint_names, x.joint_pos.device)(x)
