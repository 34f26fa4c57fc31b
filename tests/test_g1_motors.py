"""The G1 motor table against Unitree's published 29-DoF description, and our MuJoCo model against the table:
motor order, joint directions (axes in the pelvis frame), limits; a swapped pair is caught."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from glad_rl.deploy.g1_motors import G1_MOTORS, motor_indices
from glad_rl.envs.robots import g1

# unitree_mujoco unitree_robots/g1/g1_joint_index_dds.md, "29DOF" table (mode == 0 column), index order.
UNITREE_29DOF_ORDER = (
    "L_LEG_HIP_PITCH",
    "L_LEG_HIP_ROLL",
    "L_LEG_HIP_YAW",
    "L_LEG_KNEE",
    "L_LEG_ANKLE_PITCH",
    "L_LEG_ANKLE_ROLL",
    "R_LEG_HIP_PITCH",
    "R_LEG_HIP_ROLL",
    "R_LEG_HIP_YAW",
    "R_LEG_KNEE",
    "R_LEG_ANKLE_PITCH",
    "R_LEG_ANKLE_ROLL",
    "WAIST_YAW",
    "WAIST_ROLL",
    "WAIST_PITCH",
    "L_SHOULDER_PITCH",
    "L_SHOULDER_ROLL",
    "L_SHOULDER_YAW",
    "L_ELBOW",
    "L_WRIST_ROLL",
    "L_WRIST_PITCH",
    "L_WRIST_YAW",
    "R_SHOULDER_PITCH",
    "R_SHOULDER_ROLL",
    "R_SHOULDER_YAW",
    "R_ELBOW",
    "R_WRIST_ROLL",
    "R_WRIST_PITCH",
    "R_WRIST_YAW",
)
# unitree_rl_gym g1_29dof_rev_1_0.urdf <limit> effort (N m) and velocity (rad/s), the same for both sides.
UNITREE_EFFORT_VELOCITY = {
    "hip_pitch": (88, 32), "hip_roll": (139, 20), "hip_yaw": (88, 32), "knee": (139, 20),
    "ankle_pitch": (50, 37), "ankle_roll": (50, 37), "waist_yaw": (88, 32), "waist_roll": (50, 37),
    "waist_pitch": (50, 37), "shoulder_pitch": (25, 37), "shoulder_roll": (25, 37), "shoulder_yaw": (25, 37),
    "elbow": (25, 37), "wrist_roll": (25, 37), "wrist_pitch": (5, 22), "wrist_yaw": (5, 22),
}
# unitree_rl_gym g1_29dof_rev_1_0.urdf <limit>s of the joints whose ranges are not symmetric (left/right
# mirror).
UNITREE_ASYMMETRIC_LIMITS = {
    "left_hip_roll_joint": (-0.5236, 2.9671),
    "right_hip_roll_joint": (-2.9671, 0.5236),
    "left_shoulder_roll_joint": (-1.5882, 2.2515),
    "right_shoulder_roll_joint": (-2.2515, 1.5882),
    "left_knee_joint": (-0.087267, 2.8798),
    "left_ankle_pitch_joint": (-0.87267, 0.5236),
}


def _unitree_name(joint: str) -> str:
    """Unitree's doc name from the URDF joint name: left_hip_pitch_joint -> L_LEG_HIP_PITCH."""
    side, _, rest = joint.removesuffix("_joint").partition("_")
    if side == "waist":
        return f"WAIST_{rest.upper()}"
    leg = rest.split("_")[0] in ("hip", "knee", "ankle")
    return f"{side[0].upper()}_{'LEG_' if leg else ''}{rest.upper()}"


def test_table_is_unitree_29dof_order():
    assert [m.index for m in G1_MOTORS] == list(range(29))
    assert tuple(m.unitree_name for m in G1_MOTORS) == UNITREE_29DOF_ORDER
    assert tuple(_unitree_name(m.joint) for m in G1_MOTORS) == UNITREE_29DOF_ORDER
    for joint, (lo, hi) in UNITREE_ASYMMETRIC_LIMITS.items():
        m = next(m for m in G1_MOTORS if m.joint == joint)
        assert (m.lower, m.upper) == (lo, hi), joint
    for m in G1_MOTORS:
        kind = m.joint.removeprefix("left_").removeprefix("right_").removesuffix("_joint")
        assert (m.effort, m.velocity) == UNITREE_EFFORT_VELOCITY[kind], m.joint


def _axes_in_pelvis_frame(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)  # qpos0: zero joint angles
    rot = data.xmat[model.body("pelvis").id].reshape(3, 3)
    return {m.joint: rot.T @ data.xaxis[model.joint(m.joint).id] for m in G1_MOTORS}


def test_model_matches_the_table_in_order_direction_and_limits():
    """Our (Menagerie) G1: actuator i drives motor i's joint, about the same axis, with the same limits and
    peak torque."""
    model = g1.build_model()
    assert [model.joint(model.actuator_trnid[i, 0]).name for i in range(model.nu)] == [
        m.joint for m in G1_MOTORS
    ]
    assert list(g1.JOINT_NAMES) == [m.joint for m in G1_MOTORS]
    axes = _axes_in_pelvis_frame(model)
    for m in G1_MOTORS:
        np.testing.assert_allclose(axes[m.joint], m.axis_pelvis, atol=1e-5, err_msg=m.joint)
        # Menagerie rounds the wrist roll range to 5 decimals (1.97222 for the URDF's 1.972222054)
        np.testing.assert_allclose(model.jnt_range[model.joint(m.joint).id], (m.lower, m.upper), atol=1e-5)
        np.testing.assert_array_equal(model.jnt_actfrcrange[model.joint(m.joint).id], (-m.effort, m.effort))


def test_motor_indices_map_names_and_refuse_bad_tables():
    names = [m.joint for m in G1_MOTORS]
    np.testing.assert_array_equal(motor_indices(names), np.arange(29))
    reordered = names[6:12] + names[:6] + names[12:]  # a policy that lists the right leg first
    np.testing.assert_array_equal(motor_indices(reordered)[:6], np.arange(6, 12))
    with pytest.raises(ValueError, match=r"\['left_toe_joint'\] are not G1 29-DoF motors"):
        motor_indices(["left_toe_joint", *names[1:]])
    with pytest.raises(ValueError, match="appear more than once"):
        motor_indices([names[0], *names[:-1]])
    with pytest.raises(ValueError, match="lacks"):
        motor_indices(names[:-1])
    doubled = (*G1_MOTORS[:-1], dataclasses.replace(G1_MOTORS[-1], index=0))
    with pytest.raises(ValueError, match="exactly one slot"):
        motor_indices(names, doubled)


def test_a_swapped_pair_fails_the_direction_and_order_checks():
    """The checks above bite: a table with the left hip pitch and roll rows swapped is caught by both."""
    rows = list(G1_MOTORS)
    rows[0], rows[1] = (
        dataclasses.replace(rows[0], joint=rows[1].joint),
        dataclasses.replace(rows[1], joint=rows[0].joint),
    )
    assert tuple(_unitree_name(m.joint) for m in rows) != UNITREE_29DOF_ORDER
    axes = _axes_in_pelvis_frame(g1.build_model())
    assert not np.allclose(axes[rows[0].joint], rows[0].axis_pelvis, atol=1e-5)
