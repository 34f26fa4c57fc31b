"""The actor's proprioceptive vector, built from robot readings: one definition for the env and a robot.

``G1LocomotionEnv`` builds its observations with these functions from MuJoCo state, and
``glad_rl.deploy.PolicyRunner`` builds them from joint encoders and the IMU, so the two cannot drift.
"""

from __future__ import annotations

import torch

from glad_rl.envs.robots.g1 import NUM_JOINTS

__all__ = ["PROPRIO_LAYOUT", "PROPRIO_DIM", "CRITIC_PROPRIO_DIM", "gravity_in_base", "actor_proprio",
           "critic_base_velocities", "critic_joint_velocities"]

#: The actor's proprio vector, in order: (name, size, unit). Joints in ``g1.JOINT_NAMES`` order.
PROPRIO_LAYOUT: tuple[tuple[str, int, str], ...] = (
    ("base_ang_vel_b", 3, "rad/s, base (pelvis) frame"),
    ("gravity_b", 3, "unit vector of gravity in the base frame"),
    ("command", 3, "vx m/s, vy m/s, yaw rate rad/s"),
    ("joint_pos_rel", NUM_JOINTS, "rad, joint position minus the default (stand) pose"),
    ("joint_vel", NUM_JOINTS, "rad/s"),
    ("prev_action", NUM_JOINTS, "previous action, policy units, clipped as executed"),
)
PROPRIO_DIM = sum(size for _, size, _ in PROPRIO_LAYOUT)  # 96
#: The critic's: the base linear velocity (m/s, base frame) 3, then the actor's vector without noise.
CRITIC_PROPRIO_DIM = 3 + PROPRIO_DIM  # 99


def critic_base_velocities(critic_proprio: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(base linear velocity (..., 3) m/s, base angular velocity (..., 3) rad/s), both noiseless and in the
    base frame, out of a critic proprio vector (..., 99)."""
    return critic_proprio[..., 0:3], critic_proprio[..., 3:6]


def critic_joint_velocities(critic_proprio: torch.Tensor) -> torch.Tensor:
    """(..., 29) noiseless joint velocities (rad/s, ``g1.JOINT_NAMES`` order) of a critic proprio
    (..., 99)."""
    start = 3
    for name, size, _ in PROPRIO_LAYOUT:
        if name == "joint_vel":
            return critic_proprio[..., start:start + size]
        start += size
    raise AssertionError("PROPRIO_LAYOUT has no joint_vel")


def gravity_in_base(quat_wxyz: torch.Tensor) -> torch.Tensor:
    """(..., 3) unit gravity in the base frame of unit orientations ``quat_wxyz`` (..., 4), world z up.

    The closed form of ``quat_rotate_inverse(q, (0, 0, -1))``, minus the world z axis in the base frame (the
    rotation matrix's last row): no constant to build, which on a GPU would be a host-to-device copy and a
    sync every call.
    """
    w, x, y, z = quat_wxyz.unbind(-1)
    return torch.stack((2.0 * (w * y - x * z), -2.0 * (y * z + w * x), 2.0 * (x * x + y * y) - 1.0), dim=-1)


def actor_proprio(ang_vel_b: torch.Tensor, gravity_b: torch.Tensor, command: torch.Tensor,
                  joint_pos: torch.Tensor, joint_vel: torch.Tensor, prev_action: torch.Tensor,
                  default_joint_pos: torch.Tensor) -> torch.Tensor:
    """(..., 96) noiseless actor proprio in :data:`PROPRIO_LAYOUT` order (joints (..., 29), rad)."""
    return torch.cat((ang_vel_b, gravity_b, command, joint_pos - default_joint_pos, joint_vel, prev_action),
                     dim=-1)
