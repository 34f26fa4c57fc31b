"""Standard locomotion reward terms, each (N,) per env, pure batched torch (no terrain-specific shaping).

Forms follow legged_gym (``_reward_*`` of ``legged_robot.py``); weights live in ``RewardConfig``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from glad_rl.envs.config import RewardConfig

__all__ = ["RewardInputs", "compute_reward_terms"]


@dataclass
class RewardInputs:
    """What the reward terms read (N = num_envs).

    lin_vel_b, ang_vel_b: (N, 3) base velocities in the base frame (m/s, rad/s).
    gravity_b: (N, 3) unit gravity in the base frame. command: (N, 3) (vx, vy, yaw rate).
    joint_pos, joint_limits_low/high: (N, 29) / (29,) rad. torques: (N, 29) N m.
    action, prev_action: (N, 29). feet_contact, touchdown: (N, 2) bool. air_time: (N, 2) s at touchdown.
    feet_vel_w: (N, 2, 3) m/s. undesired_count: (N,) contacts. terminated: (N,) bool (not time-outs).
    """

    lin_vel_b: torch.Tensor
    ang_vel_b: torch.Tensor
    gravity_b: torch.Tensor
    command: torch.Tensor
    joint_pos: torch.Tensor
    joint_limits_low: torch.Tensor
    joint_limits_high: torch.Tensor
    torques: torch.Tensor
    action: torch.Tensor
    prev_action: torch.Tensor
    feet_contact: torch.Tensor
    touchdown: torch.Tensor
    air_time: torch.Tensor
    feet_vel_w: torch.Tensor
    undesired_count: torch.Tensor
    terminated: torch.Tensor


def compute_reward_terms(x: RewardInputs, cfg: RewardConfig) -> dict[str, torch.Tensor]:
    """Unweighted terms (N,) by name (the keys of ``cfg.weights()``)."""
    lin_err = (x.command[:, :2] - x.lin_vel_b[:, :2]).square().sum(-1)
    yaw_err = (x.command[:, 2] - x.ang_vel_b[:, 2]).square()
    below = (x.joint_limits_low - x.joint_pos).clamp(min=0.0)
    above = (x.joint_pos - x.joint_limits_high).clamp(min=0.0)
    moving = (x.command[:, :2].norm(dim=-1) > 0.1).float()
    air = ((x.air_time - cfg.air_time_target_s) * x.touchdown.float()).sum(-1) * moving
    slip = (x.feet_vel_w[..., :2].square().sum(-1) * x.feet_contact.float()).sum(-1)
    return {
        "track_lin_vel_xy": torch.exp(-lin_err / cfg.tracking_sigma),
        "track_ang_vel_z": torch.exp(-yaw_err / cfg.tracking_sigma),
        "lin_vel_z": x.lin_vel_b[:, 2].square(),
        "ang_vel_xy": x.ang_vel_b[:, :2].square().sum(-1),
        "orientation": x.gravity_b[:, :2].square().sum(-1),
        "joint_limits": (below + above).sum(-1),
        "torques": x.torques.square().sum(-1),
        "action_rate": (x.action - x.prev_action).square().sum(-1),
        "feet_air_time": air,
        "feet_slip": slip,
        "undesired_contacts": x.undesired_count,
        "termination": x.terminated.float(),
        "alive": 1.0 - x.terminated.float(),
    }
