"""The G1 bridge's control law without DDS or a clock: the start-up ramp at hand-computed times, every damping
trigger and its latch, the clamp to the joint limits, and the motor mapping (a swapped pair is caught)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from glad_rl.deploy.g1_motors import G1_MOTORS
from glad_rl.deploy.g1_safety import G1Controller, G1Reading, SafetyConfig, slew_toward
from glad_rl.deploy.runner import RunnerStep

MOTOR_JOINTS = [m.joint for m in G1_MOTORS]
LOWER = np.array([m.lower for m in G1_MOTORS])
UPPER = np.array([m.upper for m in G1_MOTORS])
# A stand pose distinct per motor and well inside every range: the middle of the range plus 0.001 i rad.
STAND = (LOWER + UPPER) / 2 + 0.001 * np.arange(29)
DT = 0.02


class FakeRunner:
    """A policy stand-in with the sidecar fields the controller reads; ``joint_names`` may be any order.
    ``step`` returns ``targets(state)`` (by joint) and remembers the states it saw."""

    def __init__(self, joint_names=MOTOR_JOINTS, targets=None):
        order = [MOTOR_JOINTS.index(j) for j in joint_names]
        self.stand_by_joint = STAND[order]
        self.meta = {
            "joint_names": list(joint_names),
            "default_joint_pos": self.stand_by_joint.tolist(),
            "pd_gains": {
                "kp": (100.0 + np.arange(29.0))[order].tolist(),
                "kd": (2.0 + np.arange(29.0))[order].tolist(),
            },
            "control": {"dt_s": DT},
        }
        self.targets = targets or (lambda state: self.stand_by_joint + 0.01)
        self.seen, self.commands, self.resets = [], [], 0

    def reset(self):
        self.resets += 1

    def step(self, state, command, height_map):
        self.seen.append(state)
        self.commands.append(np.array(command))
        t = np.asarray(self.targets(state), dtype=np.float32)
        return RunnerStep(
            joint_targets=t, action=np.zeros(29, np.float32), proprio=None, height_map=height_map
        )


def reading(t: float, **changes) -> G1Reading:
    """A healthy reading (motor order) that arrived at ``t``: stand pose - 0.1 rad, at rest, upright."""
    fields = dict(
        q=STAND - 0.1,
        dq=np.zeros(29),
        quat=np.array([1.0, 0.0, 0.0, 0.0]),
        gyro=np.zeros(3),
        temperature=np.full((29, 2), 40.0),
        mode_pr=0,
        mode_machine=5,
        tick=int(t * 1000),
        wireless_remote=bytes(40),
        received_s=t,
    )
    return G1Reading(**{**fields, **changes})


HMAP = np.zeros((33, 21, 3), np.float32)


def step(ctrl, k: int, **changes):
    """Period ``k`` at t = 0.02 k with a fresh reading and a fresh map."""
    t = k * DT
    return ctrl.step(t, reading(t, **changes), HMAP, t)


def to_policy(ctrl, ramp_steps: int = 5) -> int:
    """Through zero torque and the ramp (auto advance) to the policy; returns the next period's index."""
    for k in range(ramp_steps + 2):
        step(ctrl, k)
    assert ctrl.phase == "policy"
    return ramp_steps + 2


def assert_damping(command, reason_part: str):
    assert command.phase == "damping" and reason_part in command.reason, command.reason
    np.testing.assert_array_equal(command.kp, np.zeros(29))
    np.testing.assert_array_equal(command.kd, np.full(29, 8.0))
    for name in ("q", "dq", "tau"):
        np.testing.assert_array_equal(getattr(command, name), np.zeros(29))


def test_waits_then_zero_torque_then_ramps_linearly_in_ramp_s_then_holds_then_policy():
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1))  # 0.1 s / 0.02 s = 5 ramp periods
    assert ctrl.step(0.0, None) is None and ctrl.phase == "wait"  # nothing sent before the first state
    zero = step(ctrl, 1)
    assert zero.phase == "zero_torque" and not zero.kp.any() and not zero.kd.any()
    assert step(ctrl, 2).phase == "zero_torque"  # until the operator's go
    ctrl.advance()
    kp, kd = 100.0 + np.arange(29.0), 2.0 + np.arange(29.0)  # FakeRunner's gains, motor order
    for k, alpha in zip(range(3, 8), (0.2, 0.4, 0.6, 0.8, 1.0), strict=True):  # t = 0.06 ... 0.14 s
        c = step(ctrl, k)
        assert c.phase == "ramp"
        np.testing.assert_allclose(c.q, STAND - 0.1 + 0.1 * alpha, atol=1e-12)  # from the pose measured at go
        np.testing.assert_array_equal(c.kp, kp)
        np.testing.assert_array_equal(c.kd, kd)
    assert ctrl.phase == "stand"
    for k in (8, 9):
        c = step(ctrl, k, q=STAND + 0.05)  # holds the stand pose whatever is measured
        assert c.phase == "stand"
        np.testing.assert_allclose(c.q, STAND)
    ctrl.advance()
    c = step(ctrl, 10)
    assert c.phase == "policy" and ctrl.runner.resets == 1
    np.testing.assert_allclose(c.q, STAND + 0.01, atol=1e-6)
    np.testing.assert_array_equal(c.kp, kp)


def test_the_ramp_starts_from_the_pose_measured_when_it_starts():
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.04), auto_advance=True)  # 2 ramp periods
    first = step(ctrl, 0, q=STAND - 0.3)
    np.testing.assert_allclose(first.q, STAND - 0.15)
    np.testing.assert_allclose(step(ctrl, 1, q=STAND).q, STAND)
    assert ctrl.phase == "stand"


# (name, the reading fields changed at period k, reason substring)
READING_FAULTS = [
    (
        "nan joint",
        dict(q=np.where(np.arange(29) == 9, np.nan, STAND)),
        "reading q is not finite at index [9]",
    ),
    (
        "inf joint speed",
        dict(dq=np.where(np.arange(29) == 4, np.inf, 0.0)),
        "reading dq is not finite at index [4]",
    ),
    ("nan gyro", dict(gyro=np.array([0.0, np.nan, 0.0])), "reading gyro is not finite at index [1]"),
    (
        "joint past its limit",
        dict(q=np.where(np.arange(29) == 3, UPPER[3] + 0.11, STAND)),
        "motor 3 (left_knee_joint) at 2.990 rad is outside [-0.187, 2.980]",
    ),
    (
        "joint speed",
        dict(dq=np.where(np.arange(29) == 10, -10.5, 0.0)),
        "joint speed 10.50 at index 10 exceeds 10.0",
    ),
    ("gyro", dict(gyro=np.array([0.0, 0.0, 6.5])), "gyro 6.50 at index 2 exceeds 6.0"),
    (
        "tilt",
        dict(quat=np.array([math.cos(0.55), math.sin(0.55), 0.0, 0.0])),
        "pelvis tilt 1.10 rad exceeds 1.0",
    ),
    (
        "casing temperature",
        dict(temperature=np.where(np.arange(58).reshape(29, 2) == 6, 86.0, 40.0)),
        "casing temperature 86.00 at index 3 exceeds 85.0",
    ),
    (
        "winding temperature",
        dict(temperature=np.where(np.arange(58).reshape(29, 2) == 7, 121.0, 40.0)),
        "winding temperature 121.00 at index 3 exceeds 120.0",
    ),
    (
        "not a unit quaternion",
        dict(quat=np.array([0.9, 0.0, 0.0, 0.0])),
        "IMU quaternion norm 0.900 is not 1",
    ),
    ("AB ankle mode", dict(mode_pr=1), "mode_pr is 1, not PR (0)"),
]


@pytest.mark.parametrize(
    "changes,reason", [f[1:] for f in READING_FAULTS], ids=[f[0] for f in READING_FAULTS]
)
def test_a_bad_reading_damps_in_the_same_period_and_latches(changes, reason):
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1), auto_advance=True)
    k = to_policy(ctrl)
    assert_damping(step(ctrl, k, **changes), reason)
    for later in range(k + 1, k + 4):  # good readings, fresh maps, an operator's go: still damping
        ctrl.advance()
        assert_damping(step(ctrl, later), reason)


def test_stale_state_damps_only_past_the_bound():
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1), auto_advance=True)  # the default 40 ms
    k = to_policy(ctrl)
    t = k * DT
    assert ctrl.step(t + 0.039, reading(t), HMAP, t + 0.039).phase == "policy"  # within the bound
    assert_damping(ctrl.step(t + 0.045, reading(t), HMAP, t + 0.045), "lowstate is 45 ms old (bound 40 ms)")
    assert_damping(step(ctrl, k + 7), "lowstate is 45 ms old")


def test_lost_state_damps_after_the_first_reading_but_not_before():
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1), auto_advance=True)
    assert ctrl.step(0.0, None) is None and ctrl.phase == "wait"
    step(ctrl, 1)
    assert_damping(ctrl.step(0.04, None), "lowstate lost")


@pytest.mark.parametrize(
    "stamp_age,height_map,reason",
    [
        (0.21, HMAP, "map is 210 ms old (bound 200 ms)"),
        (0.0, None, "no map"),
    ],
)
def test_stale_or_missing_map_damps_in_the_policy_phase(stamp_age, height_map, reason):
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1, map_timeout_s=0.2), auto_advance=True)
    k = to_policy(ctrl)
    t = k * DT
    assert ctrl.step(t, reading(t), HMAP, t - 0.199).phase == "policy"  # within the bound
    assert_damping(ctrl.step(t + DT, reading(t + DT), height_map, t + DT - stamp_age), reason)


def test_the_ramp_and_stand_do_not_need_a_map():
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.04), auto_advance=False)
    step(ctrl, 0)
    ctrl.advance()
    for k in (1, 2, 3):
        assert ctrl.step(k * DT, reading(k * DT), None, None).phase in ("ramp", "stand")


def test_non_finite_policy_output_and_an_error_in_the_policy_damp():
    nan_policy = FakeRunner(targets=lambda s: np.where(np.arange(29) == 2, np.nan, STAND))
    ctrl = G1Controller(nan_policy, SafetyConfig(ramp_s=0.1), auto_advance=True)
    for k in range(5):  # ramp (5 periods); the policy's first period is k = 5
        step(ctrl, k)
    assert_damping(step(ctrl, 5), "policy output is not finite")

    def broken(state):
        raise RuntimeError("onnxruntime failed")

    ctrl = G1Controller(FakeRunner(targets=broken), SafetyConfig(ramp_s=0.1), auto_advance=True)
    for k in range(5):
        step(ctrl, k)
    assert_damping(step(ctrl, 5), "error in the control step: RuntimeError: onnxruntime failed")


@pytest.mark.parametrize("phase_steps", [0, 2, 8])  # zero torque / ramp / policy
def test_estop_damps_in_any_phase_and_stays(phase_steps):
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.1), auto_advance=phase_steps > 0)
    for k in range(phase_steps + 1):
        step(ctrl, k)
    ctrl.estop("select on the remote")
    assert_damping(step(ctrl, phase_steps + 1), "select on the remote")
    ctrl.advance()
    assert_damping(step(ctrl, phase_steps + 2), "select on the remote")


def test_policy_targets_are_clamped_to_the_joint_limits():
    wild = FakeRunner(targets=lambda s: np.where(np.arange(29) % 2 == 0, 10.0, -10.0))
    ctrl = G1Controller(wild, SafetyConfig(ramp_s=0.1), auto_advance=True)
    k = to_policy(ctrl)
    c = step(ctrl, k)
    assert c.phase == "policy"
    np.testing.assert_array_equal(c.q, np.where(np.arange(29) % 2 == 0, UPPER, LOWER))


def test_safety_config_refuses_non_positive_bounds():
    with pytest.raises(ValueError, match="state_timeout_s must be > 0, got 0"):
        SafetyConfig(state_timeout_s=0)
    with pytest.raises(ValueError, match="damping_kd must be >= 0, got -1"):
        SafetyConfig(damping_kd=-1)
    with pytest.raises(ValueError, match="max_joint_vel must be > 0, got -10"):
        SafetyConfig(max_joint_vel=-10)


def test_readings_reach_the_policy_and_targets_the_motors_in_the_policys_own_joint_order():
    """A policy that lists its joints in another order than Unitree's (right leg first, arms reversed)."""
    names = MOTOR_JOINTS[6:12] + MOTOR_JOINTS[:6] + MOTOR_JOINTS[12:15] + MOTOR_JOINTS[15:][::-1]
    order = [MOTOR_JOINTS.index(j) for j in names]  # motor slot of each policy joint
    policy = FakeRunner(names, targets=lambda s: np.asarray(s.joint_pos) + 0.001 * np.arange(29))
    ctrl = G1Controller(policy, SafetyConfig(ramp_s=0.1), auto_advance=True)
    k = to_policy(ctrl)
    q = STAND + 0.0005 * np.arange(29)  # motor i at stand + 0.0005 i
    c = step(ctrl, k, q=q, dq=0.01 * np.arange(29))
    np.testing.assert_allclose(policy.seen[-1].joint_pos, q[order])
    np.testing.assert_allclose(policy.seen[-1].joint_vel, 0.01 * np.arange(29)[order])
    want = np.empty(29)
    want[order] = q[order] + 0.001 * np.arange(29)  # policy joint j's target lands in its motor's slot
    np.testing.assert_allclose(c.q, want, atol=1e-6)
    np.testing.assert_allclose(c.kp[order], policy.meta["pd_gains"]["kp"])


def _stand_mismatches(motors) -> list[str]:
    """Motors whose stand-pose command is not their joint's stand pose by Unitree's table order."""
    ctrl = G1Controller(FakeRunner(), SafetyConfig(ramp_s=0.02), motors=motors)
    step(ctrl, 0)
    ctrl.advance()
    step(ctrl, 1)  # a one-period ramp
    c = step(ctrl, 2)
    assert c.phase == "stand"
    stand_by_joint = dict(zip(MOTOR_JOINTS, STAND, strict=True))  # FakeRunner's pose, by joint name
    return [
        G1_MOTORS[i].unitree_name
        for i in range(29)
        if abs(c.q[i] - stand_by_joint[G1_MOTORS[i].joint]) > 1e-9
    ]


def test_a_swapped_pair_in_the_motor_table_is_caught():
    assert _stand_mismatches(G1_MOTORS) == []
    rows = list(G1_MOTORS)
    rows[3], rows[9] = (
        dataclasses.replace(rows[3], joint=rows[9].joint),
        dataclasses.replace(rows[9], joint=rows[3].joint),
    )
    assert _stand_mismatches(rows) == ["L_LEG_KNEE", "R_LEG_KNEE"]


def test_slew_toward_moves_each_component_at_most_its_rate_and_stops_on_the_target():
    """rates (0.5, 0.5, 1.0) per s over 0.02 s: steps of at most 0.01, 0.01, 0.02."""
    np.testing.assert_allclose(slew_toward([0, 0, 0], [1.0, 0.005, -0.5], (0.5, 0.5, 1.0), 0.02),
                               [0.01, 0.005, -0.02], atol=1e-7)
    np.testing.assert_allclose(slew_toward([0.995, 0.2, 0.0], [1.0, 0.0, 0.3], (0.5, 0.5, np.inf), 0.02),
                               [1.0, 0.19, 0.3], atol=1e-7)


def test_the_policy_command_ramps_from_zero_to_the_operators_at_the_slew_rate():
    """1.0 m/s and -0.5 rad/s asked at 0.5 m/s per s and 1 rad/s per s: 0.01 m/s and 0.02 rad/s more each
    period; vx there after 100 periods (2 s), yaw after 25; a new ask slews from where it is."""
    runner = FakeRunner()
    ctrl = G1Controller(runner, SafetyConfig(ramp_s=5 * DT), command=(1.0, 0.0, -0.5), auto_advance=True)
    k = to_policy(ctrl)
    for i in range(k, k + 120):
        step(ctrl, i)
    got = np.array(runner.commands)
    np.testing.assert_allclose(got[:3], [[0.01, 0, -0.02], [0.02, 0, -0.04], [0.03, 0, -0.06]], atol=1e-6)
    np.testing.assert_allclose(got[99], [1.0, 0.0, -0.5], atol=1e-6)
    np.testing.assert_allclose(got[24, 2], -0.5, atol=1e-6)
    ctrl.command = np.array([0.0, 0.0, 0.0], np.float32)
    step(ctrl, k + 120)
    np.testing.assert_allclose(runner.commands[-1], [0.99, 0.0, -0.48], atol=1e-6)


@pytest.mark.parametrize("slew", [(0.5, 0.0, 1.0), (0.5, 1.0), (-1.0, 1.0, 1.0)])
def test_safety_config_refuses_a_slew_that_is_not_three_positive_rates(slew):
    with pytest.raises(ValueError, match="command_slew must be three rates > 0"):
        SafetyConfig(command_slew=slew)
