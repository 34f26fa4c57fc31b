"""The Unitree G1 (29 DoF) motor table: which ``LowCmd_.motor_cmd`` / ``LowState_.motor_state`` slot drives
which joint, in which direction, within which limits.

Sources (Unitree's own published description; values transcribed, cited per column):

- motor index -> joint: ``unitree_mujoco/unitree_robots/g1/g1_joint_index_dds.md`` (29DOF table; the
  ``G1JointIndex`` enum of ``unitree_sdk2/example/g1/low_level/g1_ankle_swing_example.cpp`` and of
  ``unitree_sdk2_python/example/g1/low_level/g1_low_level_example.py`` say the same). Slots 4/5, 10/11 are
  ankle pitch/roll and 13/14 waist roll/pitch only in PR mode (``mode_pr = 0``), which the bridge sends.
- axis: each joint's axis in the pelvis frame at the zero pose, from the body frames and ``axis`` of
  ``unitree_mujoco/unitree_robots/g1/g1_29dof.xml`` composed with MuJoCo (rounded to 5 decimals); a positive
  ``q`` turns the child link about it by the right-hand rule. It pins the joint directions.
- lower / upper (rad), effort (N m), velocity (rad/s): the ``<limit>`` of each joint in
  ``unitree_rl_gym/resources/robots/g1_description/g1_29dof_rev_1_0.urdf`` (the G1 29-DoF URDF there; its
  limits are those of Menagerie's ``unitree_g1`` that the env is built from).

IMU: ``LowState_.imu_state`` is the **pelvis** IMU on the G1 (``unitree_rl_gym`` ``deploy_real/configs/
g1.yaml``: ``imu_type: "pelvis"``; the SDK's ankle-swing example prints it as ``IMU.pelvis.rpy`` and reads the
torso IMU from ``rt/secondary_imu``), so no frame transform is needed: its quaternion (w, x, y, z) and gyro
(pelvis axes) are the policy's base orientation and ``base_ang_vel_b``. (H1 / H1-2 report the torso IMU
and ``deploy_real.py`` rotates it by the waist yaw; the G1 does not need that.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["MotorSpec", "G1_MOTORS", "NUM_IDL_MOTORS", "MODE_PR", "MOTOR_ENABLE", "motor_indices"]

#: ``LowCmd_`` / ``LowState_`` carry 35 motor slots; the G1 29-DoF uses the first 29.
NUM_IDL_MOTORS = 35
#: ``LowCmd_.mode_pr``: 0 = PR (series pitch/roll ankle and waist joints), 1 = AB (the parallel motors).
MODE_PR = 0
#: ``MotorCmd_.mode``: 1 = enable (``init_cmd_hg``, unitree_rl_gym ``deploy_real/common/command_helper.py``).
MOTOR_ENABLE = 1


@dataclass(frozen=True)
class MotorSpec:
    """One motor slot: Unitree's index and name, the joint (URDF / MJCF name), its axis in the pelvis frame at
    the zero pose, its position limits (rad), peak torque (N m) and speed limit (rad/s)."""

    index: int
    unitree_name: str
    joint: str
    axis_pelvis: tuple[float, float, float]
    lower: float
    upper: float
    effort: float
    velocity: float


_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
_HIP_ROLL, _HIP_YAW = (0.98474, 0.0, 0.17401), (-0.17401, 0.0, 0.98474)  # the hip roll link is pitched 10 deg

G1_MOTORS: tuple[MotorSpec, ...] = (
    MotorSpec(0, "L_LEG_HIP_PITCH", "left_hip_pitch_joint", _Y, -2.5307, 2.8798, 88, 32),
    MotorSpec(1, "L_LEG_HIP_ROLL", "left_hip_roll_joint", _HIP_ROLL, -0.5236, 2.9671, 139, 20),
    MotorSpec(2, "L_LEG_HIP_YAW", "left_hip_yaw_joint", _HIP_YAW, -2.7576, 2.7576, 88, 32),
    MotorSpec(3, "L_LEG_KNEE", "left_knee_joint", _Y, -0.087267, 2.8798, 139, 20),
    MotorSpec(4, "L_LEG_ANKLE_PITCH", "left_ankle_pitch_joint", _Y, -0.87267, 0.5236, 50, 37),
    MotorSpec(5, "L_LEG_ANKLE_ROLL", "left_ankle_roll_joint", _X, -0.2618, 0.2618, 50, 37),
    MotorSpec(6, "R_LEG_HIP_PITCH", "right_hip_pitch_joint", _Y, -2.5307, 2.8798, 88, 32),
    MotorSpec(7, "R_LEG_HIP_ROLL", "right_hip_roll_joint", _HIP_ROLL, -2.9671, 0.5236, 139, 20),
    MotorSpec(8, "R_LEG_HIP_YAW", "right_hip_yaw_joint", _HIP_YAW, -2.7576, 2.7576, 88, 32),
    MotorSpec(9, "R_LEG_KNEE", "right_knee_joint", _Y, -0.087267, 2.8798, 139, 20),
    MotorSpec(10, "R_LEG_ANKLE_PITCH", "right_ankle_pitch_joint", _Y, -0.87267, 0.5236, 50, 37),
    MotorSpec(11, "R_LEG_ANKLE_ROLL", "right_ankle_roll_joint", _X, -0.2618, 0.2618, 50, 37),
    MotorSpec(12, "WAIST_YAW", "waist_yaw_joint", _Z, -2.618, 2.618, 88, 32),
    MotorSpec(13, "WAIST_ROLL", "waist_roll_joint", _X, -0.52, 0.52, 50, 37),
    MotorSpec(14, "WAIST_PITCH", "waist_pitch_joint", _Y, -0.52, 0.52, 50, 37),
    MotorSpec(
        15,
        "L_SHOULDER_PITCH",
        "left_shoulder_pitch_joint",
        (0.0002, 0.96125, 0.27569),
        -3.0892,
        2.6704,
        25,
        37,
    ),
    MotorSpec(
        16, "L_SHOULDER_ROLL", "left_shoulder_roll_joint", (1.0, -0.00019, -0.00005), -1.5882, 2.2515, 25, 37
    ),
    MotorSpec(
        17, "L_SHOULDER_YAW", "left_shoulder_yaw_joint", (0.00005, -0.00006, 1.0), -2.618, 2.618, 25, 37
    ),
    MotorSpec(18, "L_ELBOW", "left_elbow_joint", (0.00019, 1.0, 0.00006), -1.0472, 2.0944, 25, 37),
    MotorSpec(
        19,
        "L_WRIST_ROLL",
        "left_wrist_roll_joint",
        (1.0, -0.00019, -0.00005),
        -1.972222054,
        1.972222054,
        25,
        37,
    ),
    MotorSpec(
        20,
        "L_WRIST_PITCH",
        "left_wrist_pitch_joint",
        (0.00019, 1.0, 0.00006),
        -1.614429558,
        1.614429558,
        5,
        22,
    ),
    MotorSpec(
        21, "L_WRIST_YAW", "left_wrist_yaw_joint", (0.00005, -0.00006, 1.0), -1.614429558, 1.614429558, 5, 22
    ),
    MotorSpec(
        22,
        "R_SHOULDER_PITCH",
        "right_shoulder_pitch_joint",
        (-0.0002, 0.96125, -0.27569),
        -3.0892,
        2.6704,
        25,
        37,
    ),
    MotorSpec(
        23, "R_SHOULDER_ROLL", "right_shoulder_roll_joint", (1.0, 0.00019, -0.00005), -2.2515, 1.5882, 25, 37
    ),
    MotorSpec(
        24, "R_SHOULDER_YAW", "right_shoulder_yaw_joint", (0.00005, 0.00006, 1.0), -2.618, 2.618, 25, 37
    ),
    MotorSpec(25, "R_ELBOW", "right_elbow_joint", (-0.00019, 1.0, -0.00006), -1.0472, 2.0944, 25, 37),
    MotorSpec(
        26,
        "R_WRIST_ROLL",
        "right_wrist_roll_joint",
        (1.0, 0.00019, -0.00005),
        -1.972222054,
        1.972222054,
        25,
        37,
    ),
    MotorSpec(
        27,
        "R_WRIST_PITCH",
        "right_wrist_pitch_joint",
        (-0.00019, 1.0, -0.00006),
        -1.614429558,
        1.614429558,
        5,
        22,
    ),
    MotorSpec(
        28, "R_WRIST_YAW", "right_wrist_yaw_joint", (0.00005, 0.00006, 1.0), -1.614429558, 1.614429558, 5, 22
    ),
)


def motor_indices(joint_names: Sequence[str], motors: Sequence[MotorSpec] = G1_MOTORS) -> np.ndarray:
    """(len(joint_names),) int: the motor slot of each joint, for a policy's ``joint_names`` (the sidecar's).

    ``targets_by_motor[idx] = targets_by_joint`` and ``readings_by_joint = readings_by_motor[idx]``. Raises
    ValueError naming an unknown or repeated joint, or a table that is not one slot per joint.
    """
    slots = {m.joint: m.index for m in motors}
    if len(slots) != len(motors) or sorted(m.index for m in motors) != list(range(len(motors))):
        raise ValueError("motor table must map each joint to exactly one slot 0..N-1")
    unknown = [j for j in joint_names if j not in slots]
    if unknown:
        raise ValueError(f"joint(s) {unknown} are not G1 29-DoF motors; the bridge knows {sorted(slots)}")
    repeated = sorted({j for j in joint_names if list(joint_names).count(j) > 1})
    if repeated:
        raise ValueError(f"joint(s) {repeated} appear more than once in the policy's joint_names")
    if len(joint_names) != len(motors):
        missing = sorted(set(slots) - set(joint_names))
        raise ValueError(f"the policy must drive every motor; joint_names lacks {missing}")
    return np.array([slots[j] for j in joint_names], dtype=np.int64)
