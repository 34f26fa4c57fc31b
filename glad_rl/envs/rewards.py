"""Locomotion reward terms: each a small typed class, one declaration holding its default weight (the
``paper`` preset's), its parameters and its formula. :class:`RewardConfig` has one field per term, so an
override addresses a term's weight as ``<term>`` or ``<term>.weight`` and a parameter as ``<term>.<param>``.

Forms follow legged_gym (``_reward_*`` of ``legged_robot.py``) and mjlab 1.6.0's velocity task
(``mjlab/tasks/velocity/mdp/rewards.py``, ``mjlab/envs/mdp/rewards.py``); docs/ARCHITECTURE.md "Reward terms"
sets each beside mjlab's. Only the terms with a nonzero weight are computed; the total reward is
``sum(weight * term) * policy_dt`` (mjlab's ``scale_by_dt``).

The formulas use tensor methods only, so this module (the owner of the reward config, read by
:mod:`glad_rl.envs.config`) imports without torch: a recipe's ``--help`` stays fast.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from torch import Tensor, device

__all__ = ["RewardInputs", "RewardTerm", "RewardConfig", "RewardFunction", "JointTable",
           "compute_reward_terms", "per_joint_std", "swing_peak_update", "POSTURE_STD_WALKING",
           "POSTURE_STD_RUNNING"]

#: Per-joint values by substring of the joint name, first match wins: ((substring, value), ...).
JointTable = tuple[tuple[str, float], ...]


@dataclass
class RewardInputs:
    """What the reward terms read (N = num_envs, J = 29 joints).

    lin_vel_b, ang_vel_b: (N, 3) base (pelvis) velocities in the base frame (m/s, rad/s). gravity_b: (N, 3)
    unit gravity in the base frame; torso_gravity_b: the same in the ``torso_link`` frame. torso_ang_vel_w:
    (N, 3) rad/s, torso angular velocity in the world frame. angular_momentum: (N, 3) kg m^2/s, whole robot
    about its centre of mass. command: (N, 3) (vx, vy, yaw rate). joint_pos: (N, J) rad; joint_vel: (N, J)
    rad/s; joint_range: (J, 2) rad, the model's [low, high]; joint_pos_stand: (J,) rad. torques: (N, J) N m.
    action, prev_action: (N, J). feet_contact, touchdown: (N, 2) bool. air_time: (N, 2) s at touchdown.
    feet_vel_w: (N, 2, 3) m/s. feet_force: (N, 2, 3) N, net terrain contact force per foot.
    foot_height: (N, 2) m of the sole sites above the terrain under them. swing_peak: (N, 2) m, the highest
    ``foot_height`` of the swing that ends at this step's touchdown (0 elsewhere). self_contact_force: (N,)
    N, the strongest robot-robot contact (0: none). undesired_count: (N,) contacts. terminated: (N,) bool
    (not time-outs).
    """

    lin_vel_b: Tensor
    ang_vel_b: Tensor
    gravity_b: Tensor
    torso_gravity_b: Tensor
    torso_ang_vel_w: Tensor
    angular_momentum: Tensor
    command: Tensor
    joint_pos: Tensor
    joint_vel: Tensor
    joint_range: Tensor
    joint_pos_stand: Tensor
    torques: Tensor
    action: Tensor
    prev_action: Tensor
    feet_contact: Tensor
    touchdown: Tensor
    air_time: Tensor
    feet_vel_w: Tensor
    feet_force: Tensor
    foot_height: Tensor
    swing_peak: Tensor
    self_contact_force: Tensor
    undesired_count: Tensor
    terminated: Tensor


def swing_peak_update(peak: Tensor, height: Tensor, contact: Tensor,
                      touchdown: Tensor) -> tuple[Tensor, Tensor]:
    """mjlab's swing-peak bookkeeping (``feet_swing_height``), all (N, 2): the running ``peak`` foot height
    grows with ``height`` while a foot is in the air (not ``contact``), is read at ``touchdown`` and then
    cleared. Returns (the new running peak, the peak read this step: 0 where no touchdown)."""
    peak = peak.where(contact, peak.maximum(height))
    return peak.masked_fill(touchdown, 0.0), peak.where(touchdown, 0.0)


def _command_speed(x: RewardInputs) -> Tensor:
    """(N,) mjlab's "total command": |command xy| + |yaw rate|."""
    return x.command[:, :2].norm(dim=-1) + x.command[:, 2].abs()


def _gate(x: RewardInputs, threshold: float | None) -> Tensor:
    """(N,) 1.0 where the command's total speed exceeds ``threshold`` (None: everywhere)."""
    if threshold is None:
        return x.command.new_ones(x.command.shape[:1])
    return (_command_speed(x) > threshold).float()


#: Per-joint posture std (rad) while walking: mjlab's G1 ``std_walking``
#: (``mjlab/tasks/velocity/config/g1/env_cfgs.py``): loose knees / hip pitch for the stride, tight hip
#: roll / yaw, ankle roll and waist for balance, moderate arms.
POSTURE_STD_WALKING: JointTable = (
    ("hip_pitch", 0.3), ("hip_roll", 0.15), ("hip_yaw", 0.15), ("knee", 0.35), ("ankle_pitch", 0.25),
    ("ankle_roll", 0.1), ("waist_yaw", 0.2), ("waist_roll", 0.08), ("waist_pitch", 0.1),
    ("shoulder_pitch", 0.15), ("shoulder_roll", 0.15), ("shoulder_yaw", 0.1), ("elbow", 0.15),
    ("wrist", 0.3))
#: mjlab's G1 ``std_running``: about 1.5-2x the walking stds.
POSTURE_STD_RUNNING: JointTable = (
    ("hip_pitch", 0.5), ("hip_roll", 0.2), ("hip_yaw", 0.2), ("knee", 0.6), ("ankle_pitch", 0.35),
    ("ankle_roll", 0.15), ("waist_yaw", 0.3), ("waist_roll", 0.08), ("waist_pitch", 0.2),
    ("shoulder_pitch", 0.5), ("shoulder_roll", 0.2), ("shoulder_yaw", 0.15), ("elbow", 0.35),
    ("wrist", 0.3))


def per_joint_std(joint_names: tuple[str, ...], table: JointTable) -> list[float]:
    """Per-joint std (rad) from ``table``: the first entry whose substring is in the joint's name. Raises
    ValueError naming a joint that no entry matches, or a std that is not > 0."""
    out = []
    for name in joint_names:
        std = next((s for key, s in table if key in name), None)
        if std is None:
            raise ValueError(f"posture std table has no entry for joint {name!r}")
        if not std > 0:
            raise ValueError(f"posture std of joint {name!r} must be > 0, got {std}")
        out.append(float(std))
    return out


@dataclass
class RewardTerm:
    """A reward term: ``weight`` (0: off, not computed) and the parameters as fields, the formula as
    ``__call__(x: RewardInputs) -> (N,)`` unweighted."""

    weight: float = 0.0

    def __call__(self, x: RewardInputs) -> Tensor:
        raise NotImplementedError(f"{type(self).__name__} must define its formula (__call__)")

    def bind(self, joint_names: tuple[str, ...], device: device | str) -> Callable[[RewardInputs], Tensor]:
        """The formula ready for a robot with ``joint_names`` on ``device`` (the term itself, unless it has
        per-joint tables to resolve)."""
        return self


# -- legged_gym's terms (the paper preset) ------------------------------------------------------------
@dataclass
class TrackLinVelXY(RewardTerm):
    """legged_gym: exp(-|cmd_xy - v_xy|^2 / sigma), sigma in (m/s)^2."""

    weight: float = 1.0
    sigma: float = 0.25

    def __call__(self, x):
        return (-(x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1) / self.sigma).exp()


@dataclass
class TrackAngVelZ(RewardTerm):
    """legged_gym: exp(-(cmd_yaw - w_z)^2 / sigma), sigma in (rad/s)^2."""

    weight: float = 0.5
    sigma: float = 0.25

    def __call__(self, x):
        return (-(x.command[:, 2] - x.ang_vel_b[:, 2]).square() / self.sigma).exp()


@dataclass
class LinVelZ(RewardTerm):
    """legged_gym: v_z^2 of the base."""

    weight: float = -2.0

    def __call__(self, x):
        return x.lin_vel_b[:, 2].square()


@dataclass
class AngVelXY(RewardTerm):
    """legged_gym: |w_xy|^2 of the base, base frame."""

    weight: float = -0.05

    def __call__(self, x):
        return x.ang_vel_b[:, :2].square().sum(-1)


@dataclass
class Orientation(RewardTerm):
    """legged_gym: |gravity_xy|^2 in the base frame."""

    weight: float = -1.0

    def __call__(self, x):
        return x.gravity_b[:, :2].square().sum(-1)


@dataclass
class Torques(RewardTerm):
    """legged_gym: sum_j tau_j^2 (N m)^2."""

    weight: float = -1e-5

    def __call__(self, x):
        return x.torques.square().sum(-1)


@dataclass
class FeetAirTime(RewardTerm):
    """legged_gym: sum_feet (air time - target_s) at touchdown, while |cmd_xy| > 0.1 m/s."""

    weight: float = 1.0
    target_s: float = 0.4

    def __call__(self, x):
        moving = (x.command[:, :2].norm(dim=-1) > 0.1).float()
        return ((x.air_time - self.target_s) * x.touchdown.float()).sum(-1) * moving


@dataclass
class UndesiredContacts(RewardTerm):
    """legged_gym ``collision``: terrain contacts of knees, thighs, hips, arms and hands."""

    weight: float = -1.0

    def __call__(self, x):
        return x.undesired_count


@dataclass
class Termination(RewardTerm):
    """legged_gym: 1 on a fall (not on a time-out)."""

    weight: float = -200.0

    def __call__(self, x):
        return x.terminated.float()


@dataclass
class Alive(RewardTerm):
    """unitree_rl_gym G1: a per-step bonus (1) so surviving beats the per-step penalties; 0 on a step that
    ends in a fall (unitree_rl_gym pays it on that step too)."""

    weight: float = 0.15

    def __call__(self, x):
        return 1.0 - x.terminated.float()


# -- mjlab's terms (the walk preset) and the ones both use --------------------------------------------
@dataclass
class TrackLinVel(RewardTerm):
    """mjlab ``track_linear_velocity``: exp(-(|cmd_xy - v_xy|^2 + v_z^2) / sigma)."""

    sigma: float = 0.25

    def __call__(self, x):
        err = (x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1) + x.lin_vel_b[:, 2].square()
        return (-err / self.sigma).exp()


@dataclass
class TrackAngVel(RewardTerm):
    """mjlab ``track_angular_velocity``: exp(-((cmd_yaw - w_z)^2 + |w_xy|^2) / sigma)."""

    sigma: float = 0.25

    def __call__(self, x):
        err = (x.command[:, 2] - x.ang_vel_b[:, 2]).square() + x.ang_vel_b[:, :2].square().sum(-1)
        return (-err / self.sigma).exp()


@dataclass
class Upright(RewardTerm):
    """mjlab ``upright`` on ``torso_link``: exp(-|gravity_xy in the torso frame|^2 / sigma)."""

    sigma: float = 0.2

    def __call__(self, x):
        return (-x.torso_gravity_b[:, :2].square().sum(-1) / self.sigma).exp()


@dataclass
class Posture(RewardTerm):
    """mjlab ``variable_posture``: exp(-mean_j ((q_j - q_stand_j) / std_j)^2), std by the command's total
    speed s = |cmd_xy| + |yaw rate|: ``std_standing`` (rad, every joint) below ``walk_threshold``, the
    ``std_walking`` table below ``run_threshold``, the ``std_running`` table above."""

    std_standing: float = 0.05
    std_walking: JointTable = POSTURE_STD_WALKING
    std_running: JointTable = POSTURE_STD_RUNNING
    walk_threshold: float = 0.05
    run_threshold: float = 1.5

    def __call__(self, x, std_walking: Tensor, std_running: Tensor):
        """``std_walking`` / ``std_running``: the tables as (J,) tensors (:meth:`bind` passes them)."""
        s = _command_speed(x)[:, None]
        std = std_walking.where(s < self.run_threshold, std_running).masked_fill(s < self.walk_threshold,
                                                                                  self.std_standing)
        return (-((x.joint_pos - x.joint_pos_stand) / std).square().mean(-1)).exp()

    def bind(self, joint_names, device):
        import torch  # only here, where the tables become tensors: the module imports without torch

        walking, running = (torch.tensor(per_joint_std(joint_names, table), dtype=torch.float32,
                                         device=device) for table in (self.std_walking, self.std_running))
        return functools.partial(self.__call__, std_walking=walking, std_running=running)


@dataclass
class BodyAngVel(RewardTerm):
    """mjlab ``body_angular_velocity_penalty`` on ``torso_link``: |w_xy|^2, world frame."""

    def __call__(self, x):
        return x.torso_ang_vel_w[:, :2].square().sum(-1)


@dataclass
class AngularMomentum(RewardTerm):
    """mjlab ``angular_momentum_penalty``: |L|^2 of the whole robot about its centre of mass."""

    def __call__(self, x):
        return x.angular_momentum.square().sum(-1)


@dataclass
class JointLimits(RewardTerm):
    """mjlab ``joint_pos_limits`` (legged_gym ``dof_pos_limits``): sum_j of how far q_j lies outside its
    soft range, the model's range scaled by ``soft_limit_factor`` about its middle (rad)."""

    weight: float = -5.0
    soft_limit_factor: float = 1.0

    def __call__(self, x):
        mid = x.joint_range.mean(-1)
        half = 0.5 * (x.joint_range[:, 1] - x.joint_range[:, 0]) * self.soft_limit_factor
        return ((mid - half - x.joint_pos).clamp(min=0.0) + (x.joint_pos - mid - half).clamp(min=0.0)).sum(-1)


@dataclass
class JointVelLimits(RewardTerm):
    """legged_gym ``dof_vel_limits``: sum_j clip(|dq_j| - limit * soft_limit_factor, 0, 1) (rad/s; the clip
    at 1 rad/s per joint is legged_gym's). ``limit`` is the G1 bridge's damping bound (``SafetyConfig``
    ``max_joint_vel``, Unitree's ``joint_vel_out_of_limit`` default), not the motors' speed. Off in every
    preset; ``--env joint_vel_limits=-1`` turns it on."""

    weight: float = 0.0
    limit: float = 10.0
    soft_limit_factor: float = 1.0

    def __call__(self, x):
        return (x.joint_vel.abs() - self.limit * self.soft_limit_factor).clamp(0.0, 1.0).sum(-1)


@dataclass
class ActionRate(RewardTerm):
    """legged_gym / mjlab ``action_rate_l2``: |a_t - a_t-1|^2."""

    weight: float = -0.01

    def __call__(self, x):
        return (x.action - x.prev_action).square().sum(-1)


@dataclass
class FeetSlip(RewardTerm):
    """mjlab ``feet_slip``: sum_feet |v_xy|^2 of feet in contact; only while the command's total speed
    exceeds ``command_threshold`` (None: always, legged_gym's)."""

    weight: float = -0.2
    command_threshold: float | None = None

    def __call__(self, x):
        slip = (x.feet_vel_w[..., :2].square().sum(-1) * x.feet_contact.float()).sum(-1)
        return slip * _gate(x, self.command_threshold)


@dataclass
class FootClearance(RewardTerm):
    """mjlab ``feet_clearance``: sum_feet |h - target_height| * |v_xy| (m * m/s), while the command's
    total speed exceeds ``command_threshold``."""

    target_height: float = 0.1
    command_threshold: float = 0.05

    def __call__(self, x):
        speed = x.feet_vel_w[..., :2].norm(dim=-1)
        cost = ((x.foot_height - self.target_height).abs() * speed).sum(-1)
        return cost * _gate(x, self.command_threshold)


@dataclass
class FootSwingHeight(RewardTerm):
    """mjlab ``feet_swing_height``: sum_feet at touchdown (peak height / target_height - 1)^2, while the
    command's total speed exceeds ``command_threshold``."""

    target_height: float = 0.1
    command_threshold: float = 0.05

    def __call__(self, x):
        cost = ((x.swing_peak / self.target_height - 1.0).square() * x.touchdown.float()).sum(-1)
        return cost * _gate(x, self.command_threshold)


@dataclass
class SoftLanding(RewardTerm):
    """mjlab ``soft_landing``: sum_feet |contact force| (N) at touchdown, while the command's total speed
    exceeds ``command_threshold``."""

    command_threshold: float = 0.05

    def __call__(self, x):
        cost = (x.feet_force.norm(dim=-1) * x.touchdown.float()).sum(-1)
        return cost * _gate(x, self.command_threshold)


@dataclass
class SelfCollisions(RewardTerm):
    """mjlab ``self_collision_cost``, per policy step: 1 if a robot-robot contact pushes harder than
    ``force_threshold`` (N) at the step's last substep (mjlab counts the substeps of the step)."""

    force_threshold: float = 10.0

    def __call__(self, x):
        return (x.self_contact_force > self.force_threshold).float()


@dataclass
class RewardConfig:
    """The reward terms by name, each with its weight and parameters (defaults: the ``paper`` preset);
    total reward = sum(weight * term) * policy_dt. Terms with weight 0 are not computed or reported."""

    track_lin_vel_xy: TrackLinVelXY = field(default_factory=TrackLinVelXY)
    track_lin_vel: TrackLinVel = field(default_factory=TrackLinVel)
    track_ang_vel_z: TrackAngVelZ = field(default_factory=TrackAngVelZ)
    track_ang_vel: TrackAngVel = field(default_factory=TrackAngVel)
    lin_vel_z: LinVelZ = field(default_factory=LinVelZ)
    ang_vel_xy: AngVelXY = field(default_factory=AngVelXY)
    orientation: Orientation = field(default_factory=Orientation)
    upright: Upright = field(default_factory=Upright)
    posture: Posture = field(default_factory=Posture)
    body_ang_vel: BodyAngVel = field(default_factory=BodyAngVel)
    angular_momentum: AngularMomentum = field(default_factory=AngularMomentum)
    joint_limits: JointLimits = field(default_factory=JointLimits)
    joint_vel_limits: JointVelLimits = field(default_factory=JointVelLimits)
    torques: Torques = field(default_factory=Torques)
    action_rate: ActionRate = field(default_factory=ActionRate)
    feet_air_time: FeetAirTime = field(default_factory=FeetAirTime)
    feet_slip: FeetSlip = field(default_factory=FeetSlip)
    foot_clearance: FootClearance = field(default_factory=FootClearance)
    foot_swing_height: FootSwingHeight = field(default_factory=FootSwingHeight)
    soft_landing: SoftLanding = field(default_factory=SoftLanding)
    self_collisions: SelfCollisions = field(default_factory=SelfCollisions)
    undesired_contacts: UndesiredContacts = field(default_factory=UndesiredContacts)
    termination: Termination = field(default_factory=Termination)
    alive: Alive = field(default_factory=Alive)

    def terms(self) -> dict[str, RewardTerm]:
        """Every term by name, in declaration order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}

    def weights(self) -> dict[str, float]:
        """Term name -> weight of every term with a nonzero weight."""
        return {name: term.weight for name, term in self.terms().items() if term.weight != 0.0}


class RewardFunction:
    """The nonzero-weight terms of ``cfg`` bound once to the robot's ``joint_names`` on ``device``.

    ``RewardFunction(cfg, g1.JOINT_NAMES, device)(inputs)`` -> {term name: (N,) unweighted}.
    """

    def __init__(self, cfg: RewardConfig, joint_names: tuple[str, ...], device: device | str = "cpu"):
        self.weights = cfg.weights()
        terms = cfg.terms()
        self._formulas = {name: terms[name].bind(joint_names, device) for name in self.weights}

    def __call__(self, x: RewardInputs) -> dict[str, Tensor]:
        return {name: formula(x) for name, formula in self._formulas.items()}


def compute_reward_terms(x: RewardInputs, cfg: RewardConfig, joint_names: tuple[str, ...] | None = None
                         ) -> dict[str, Tensor]:
    """Unweighted terms (N,) by name, for the terms with a nonzero weight (the keys of ``cfg.weights()``);
    ``joint_names`` default to the G1's."""
    if joint_names is None:
        from glad_rl.envs.robots.g1 import JOINT_NAMES as joint_names
    return RewardFunction(cfg, joint_names, x.joint_pos.device)(x)
