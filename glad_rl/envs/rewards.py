"""Standard locomotion reward terms, each (N,) per env, pure batched torch (no terrain-specific shaping).

Forms follow legged_gym (``_reward_*`` of ``legged_robot.py``) and mjlab's velocity task
(``mjlab/tasks/velocity/mdp/rewards.py``: upright, posture, foot clearance, swing height); weights live
in ``RewardConfig`` and only the terms with a nonzero weight are computed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch

from glad_rl.envs.config import RewardConfig

__all__ = ["RewardInputs", "TERMS", "compute_reward_terms", "posture_std_walking"]


@dataclass
class RewardInputs:
    """What the reward terms read (N = num_envs).

    lin_vel_b, ang_vel_b: (N, 3) base velocities in the base frame (m/s, rad/s).
    gravity_b: (N, 3) unit gravity in the base frame. command: (N, 3) (vx, vy, yaw rate).
    joint_pos, joint_limits_low/high: (N, 29) / (29,) rad. joint_pos_stand, posture_std_walking: (29,) rad.
    torques: (N, 29) N m. action, prev_action: (N, 29). feet_contact, touchdown: (N, 2) bool.
    air_time: (N, 2) s at touchdown. feet_vel_w: (N, 2, 3) m/s. foot_height: (N, 2) m of the sole sites
    above the terrain under them. swing_peak: (N, 2) m, the highest ``foot_height`` of the swing that ends
    at this step's touchdown (0 elsewhere). undesired_count: (N,) contacts. terminated: (N,) bool (not
    time-outs).
    """

    lin_vel_b: torch.Tensor
    ang_vel_b: torch.Tensor
    gravity_b: torch.Tensor
    command: torch.Tensor
    joint_pos: torch.Tensor
    joint_limits_low: torch.Tensor
    joint_limits_high: torch.Tensor
    joint_pos_stand: torch.Tensor
    posture_std_walking: torch.Tensor
    torques: torch.Tensor
    action: torch.Tensor
    prev_action: torch.Tensor
    feet_contact: torch.Tensor
    touchdown: torch.Tensor
    air_time: torch.Tensor
    feet_vel_w: torch.Tensor
    foot_height: torch.Tensor
    swing_peak: torch.Tensor
    undesired_count: torch.Tensor
    terminated: torch.Tensor


def posture_std_walking(joint_names: tuple[str, ...], table: tuple[tuple[str, float], ...]) -> list[float]:
    """Per-joint std (rad) from ``table`` ((substring, std), ...): the first entry whose substring is in the
    joint's name. Raises ValueError naming a joint that no entry matches."""
    out = []
    for name in joint_names:
        std = next((s for key, s in table if key in name), None)
        if std is None:
            raise ValueError(f"posture_std_walking has no entry for joint {name!r}")
        if not std > 0:
            raise ValueError(f"posture std of joint {name!r} must be > 0, got {std}")
        out.append(float(std))
    return out


def _moving(x: RewardInputs, cfg: RewardConfig) -> torch.Tensor:
    """(N,) bool: the command asks the robot to move (linear or yaw) rather than stand."""
    thr = cfg.posture_walk_threshold
    return (x.command[:, :2].norm(dim=-1) > thr) | (x.command[:, 2].abs() > thr)


def _posture(x: RewardInputs, cfg: RewardConfig) -> torch.Tensor:
    std = torch.where(_moving(x, cfg)[:, None], x.posture_std_walking, cfg.posture_std_standing)
    return torch.exp(-((x.joint_pos - x.joint_pos_stand) / std).square().mean(-1))


def _feet_air_time(x: RewardInputs, cfg: RewardConfig) -> torch.Tensor:
    moving = (x.command[:, :2].norm(dim=-1) > 0.1).float()
    return ((x.air_time - cfg.air_time_target_s) * x.touchdown.float()).sum(-1) * moving


def _foot_clearance(x: RewardInputs, cfg: RewardConfig) -> torch.Tensor:
    speed = x.feet_vel_w[..., :2].norm(dim=-1)
    cost = ((x.foot_height - cfg.foot_height_target).square() * speed).sum(-1)
    return cost * _moving(x, cfg).float()


def _foot_swing_height(x: RewardInputs, cfg: RewardConfig) -> torch.Tensor:
    cost = ((x.swing_peak - cfg.foot_height_target).square() * x.touchdown.float()).sum(-1)
    return cost * _moving(x, cfg).float()


#: Term name -> unweighted term (N,) of (inputs, config); the names are RewardConfig's weight fields.
TERMS: dict[str, Callable[[RewardInputs, RewardConfig], torch.Tensor]] = {
    "track_lin_vel_xy": lambda x, c: torch.exp(
        -(x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1) / c.tracking_sigma),
    "track_ang_vel_z": lambda x, c: torch.exp(
        -(x.command[:, 2] - x.ang_vel_b[:, 2]).square() / c.tracking_sigma_yaw),
    "lin_vel_z": lambda x, c: x.lin_vel_b[:, 2].square(),
    "ang_vel_xy": lambda x, c: x.ang_vel_b[:, :2].square().sum(-1),
    "orientation": lambda x, c: x.gravity_b[:, :2].square().sum(-1),
    "upright": lambda x, c: torch.exp(-x.gravity_b[:, :2].square().sum(-1) / c.upright_sigma),
    "posture": _posture,
    "joint_limits": lambda x, c: ((x.joint_limits_low - x.joint_pos).clamp(min=0.0)
                                  + (x.joint_pos - x.joint_limits_high).clamp(min=0.0)).sum(-1),
    "torques": lambda x, c: x.torques.square().sum(-1),
    "action_rate": lambda x, c: (x.action - x.prev_action).square().sum(-1),
    "feet_air_time": _feet_air_time,
    "feet_slip": lambda x, c: (x.feet_vel_w[..., :2].square().sum(-1) * x.feet_contact.float()).sum(-1),
    "foot_clearance": _foot_clearance,
    "foot_swing_height": _foot_swing_height,
    "undesired_contacts": lambda x, c: x.undesired_count,
    "termination": lambda x, c: x.terminated.float(),
    "alive": lambda x, c: 1.0 - x.terminated.float(),
}


def compute_reward_terms(x: RewardInputs, cfg: RewardConfig) -> dict[str, torch.Tensor]:
    """Unweighted terms (N,) by name, for the terms with a nonzero weight (the keys of ``cfg.weights()``)."""
    return {name: TERMS[name](x, cfg) for name in cfg.weights()}
