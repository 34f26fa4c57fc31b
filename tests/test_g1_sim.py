"""The simulated G1 and the low-level messages without DDS or a clock: Unitree's CRC, the motors' PD law, the
pelvis IMU, a corrupted command refused, and the bridge's control law driving it in lock step: the shipped
stand policy stands 10 s, sees the observation the rehearsal builds, and the motor order holds."""

from __future__ import annotations

import dataclasses
import json
import shutil
import struct

import mujoco
import numpy as np
import pytest

from glad_rl.deploy import PolicyRunner, RobotState, cdr
from glad_rl.deploy.g1_messages import (
    crc32_core,
    decode_lowstate,
    encode_lowcmd,
    lowcmd_crc,
    lowcmd_values,
    lowstate_crc,
    reading_from_lowstate,
)
from glad_rl.deploy.g1_motors import G1_MOTORS
from glad_rl.deploy.g1_safety import G1Controller, MotorCommand, SafetyConfig
from glad_rl.deploy.g1_sim import SimulatedG1, lockstep


@pytest.fixture(scope="module")
def runner(shipped_stand_export):
    return PolicyRunner(shipped_stand_export.onnx_path)


def test_shipped_stand_policy_stands_ten_seconds_in_lock_step(runner):
    """The bridge's control law, messages and the sim's motor law, without DDS or a wall clock: a fall here is
    a control or mapping fault, not timing."""
    controller = G1Controller(runner, SafetyConfig(), auto_advance=True)
    steps = lockstep(controller, SimulatedG1(), seconds=12.0)
    policy = [s for s in steps if s.phase == "policy"]
    assert controller.phase == "policy", controller.reason
    assert len(policy) >= 10.0 / controller.dt  # 2 s ramp, then the policy
    assert all(s.command is not None for s in steps)
    assert min(s.base_z for s in policy) > 0.7  # it stands at 0.75 m
    assert max(s.max_joint_speed for s in policy) < controller.cfg.max_joint_vel
    assert max(s.max_torque_ratio for s in steps) <= 1.0


class RecordingRunner(PolicyRunner):
    """Remembers, at each policy step, the observation built from the reading and the sim's true state."""

    def __init__(self, onnx_path, sim: SimulatedG1):
        super().__init__(onnx_path)
        self.sim, self.calls = sim, []

    def step(self, state, command, height_map, valid=None):
        d = self.sim.data
        truth = RobotState(d.qpos[3:7].copy(), d.qvel[3:6].copy(), d.qpos[7:].copy(), d.qvel[6:].copy())
        expected = self.observe(truth, command)  # what rehearse() builds from the same physical state
        out = super().step(state, command, height_map, valid)
        self.calls.append((self.sim.steps, expected, out))
        return out


def test_the_policy_sees_what_the_rehearsal_feeds_it_at_50_hz_with_the_last_action(shipped_stand_export):
    """Joint order, pelvis gyro and orientation, the previous action and the 50 Hz period are those of
    ``glad_rl.deploy.rehearse`` (which keeps the shipped policy up): each observation matches the one built
    from the sim's true state (float32 through the message), its last-action slice is the previous output,
    and policy steps are 10 physics steps (20 ms) apart."""
    sim = SimulatedG1()
    recorder = RecordingRunner(shipped_stand_export.onnx_path, sim)
    controller = G1Controller(recorder, SafetyConfig(ramp_s=0.1), auto_advance=True)
    lockstep(controller, sim, seconds=1.2)
    calls = recorder.calls
    assert len(calls) >= 50
    np.testing.assert_allclose(calls[0][2].proprio, calls[0][1], atol=2e-5)
    for (steps_before, _, out_before), (steps, expected, out) in zip(calls, calls[1:], strict=False):
        assert steps - steps_before == 10
        np.testing.assert_allclose(out.proprio, expected, atol=2e-5)
        np.testing.assert_array_equal(out.proprio[-29:], out_before.action)
    np.testing.assert_array_equal(calls[0][2].proprio[-29:], np.zeros(29))  # reset at hand-over


def test_the_motors_apply_unitrees_pd_law_clipped_to_their_torque_limits():
    sim = SimulatedG1(hung=False)  # one step of free fall: no gantry recomputing the forces after the step
    sim.step()
    np.testing.assert_array_equal(sim.data.actuator_force, np.zeros(29))  # off until a command arrives
    rng = np.random.default_rng(0)
    q_star, dq_star = rng.uniform(-0.3, 0.3, 29), rng.uniform(-1, 1, 29)
    kp, kd, tau = rng.uniform(10, 100, 29), rng.uniform(0.5, 5, 29), rng.uniform(-2, 2, 29)
    kp[3] = 5000.0  # the left knee demands far more than its 139 N m
    command = MotorCommand(q_star, dq_star, kp, kd, tau, "policy")
    assert sim.receive(encode_lowcmd(command, 5)[0]) == "applied"
    q, dq = sim.data.qpos[7:].copy(), sim.data.qvel[6:].copy()
    sim.step()
    f32 = [np.float32(v).astype(np.float64) for v in (q_star, dq_star, kp, kd, tau)]
    law = f32[2] * (f32[0] - q) + f32[3] * (f32[1] - dq) + f32[4]
    limit = np.array([m.effort for m in G1_MOTORS], dtype=np.float64)
    assert abs(law[3]) > limit[3]
    np.testing.assert_allclose(sim.data.actuator_force, law, rtol=1e-9, atol=1e-9)  # the motor law ...
    joint_torque = sim.data.qfrc_actuator[sim.vadr]  # ... clipped at the joint (MuJoCo actuatorfrcrange)
    np.testing.assert_allclose(joint_torque, np.clip(law, -limit, limit), rtol=1e-9, atol=1e-9)


def test_a_disabled_motor_applies_no_torque():
    sim = SimulatedG1()
    values = lowcmd_values(MotorCommand(*[np.full(29, 1.0)] * 5, "policy"), 5)
    values["motor_cmd.mode"] = np.r_[np.zeros(1), np.ones(34)]  # motor 0 off
    values["crc"] = lowcmd_crc(values)
    assert sim.receive(cdr.LOWCMD.encode(values)) == "applied"
    sim.step()
    assert sim.data.actuator_force[0] == 0.0 and (sim.data.actuator_force[1:] != 0).all()


def test_the_sim_refuses_a_corrupted_command_and_one_for_another_robot_type():
    sim = SimulatedG1(mode_machine=5)
    command = MotorCommand(*[np.full(29, 0.5)] * 5, "policy")
    data, _ = encode_lowcmd(command, 5)
    corrupted = bytearray(data)
    corrupted[40] ^= 0x01  # one bit of a motor's q
    assert sim.receive(bytes(corrupted)) == "rejected_crc"
    assert sim.receive(encode_lowcmd(command, 4)[0]) == "rejected_mode_machine"
    assert sim.counts == {"applied": 0, "rejected_crc": 1, "rejected_mode_machine": 1}
    sim.step()
    np.testing.assert_array_equal(sim.data.actuator_force, np.zeros(29))  # neither was applied
    assert sim.receive(data) == "applied"


def test_the_imu_is_the_pelvis_not_the_torso():
    """Hung with the pelvis rolled 0.3 rad and turning, the waist yawed 0.5 rad and turning."""
    sim = SimulatedG1()
    qpos = sim.data.qpos.copy()
    qpos[3:7] = [np.cos(0.15), np.sin(0.15), 0.0, 0.0]
    qpos[7 + 12] = 0.5
    sim.pose(qpos)
    sim.data.qvel[3:6] = [0.2, -0.1, 0.3]  # pelvis angular velocity, pelvis frame (free joint)
    sim.data.qvel[6 + 12] = 1.0  # waist yaw
    mujoco.mj_forward(sim.model, sim.data)
    reading = reading_from_lowstate(decode_lowstate(sim.lowstate()), 0.0)
    np.testing.assert_allclose(reading.quat, sim.data.xquat[sim.pelvis], atol=1e-6)
    assert np.abs(sim.data.xquat[sim.torso] - sim.data.xquat[sim.pelvis]).max() > 0.1
    np.testing.assert_allclose(reading.gyro, [0.2, -0.1, 0.3], atol=1e-6)


def _distinct_stand(export, tmp_path):
    """A copy of the policy whose stand pose is distinct per joint (stand + 0.01 (i + 1) rad, in range)."""
    meta = json.loads(export.sidecar_path.read_text())
    meta["default_joint_pos"] = [v + 0.01 * (i + 1) for i, v in enumerate(meta["default_joint_pos"])]
    onnx = shutil.copy(export.onnx_path, tmp_path / "distinct.onnx")
    (tmp_path / "distinct.json").write_text(json.dumps(meta))
    return PolicyRunner(onnx), dict(zip(meta["joint_names"], meta["default_joint_pos"], strict=True))


def _order_mismatches(runner, want_by_joint, motors) -> list[str]:
    """Joints whose target applied by the sim (by its actuator's joint) or whose reading, as the controller
    gives it to the policy, is not that joint's, after the ramp to the stand pose."""
    sim = SimulatedG1()
    controller = G1Controller(runner, SafetyConfig(ramp_s=0.1), motors=motors)
    controller.advance()
    lockstep(controller, sim, seconds=0.3)
    assert controller.phase == "stand"
    applied = dict(zip(sim.joint_names, sim.last_targets["q"], strict=True))
    bad = [j for j in want_by_joint if abs(applied[j] - want_by_joint[j]) > 1e-5]
    reading = reading_from_lowstate(decode_lowstate(sim.lowstate()), sim.time)
    seen = reading.q[controller.joint_to_motor]  # what the policy would get, in its joint order
    measured = dict(zip(sim.joint_names, sim.data.qpos[sim.qadr], strict=True))
    bad += [j for j, q in zip(runner.meta["joint_names"], seen, strict=True) if abs(q - measured[j]) > 1e-6]
    return sorted(set(bad))


def test_motor_order_round_trip_through_the_sim_and_a_swapped_pair_is_caught(shipped_stand_export, tmp_path):
    distinct, want = _distinct_stand(shipped_stand_export, tmp_path)
    assert _order_mismatches(distinct, want, G1_MOTORS) == []
    rows = list(G1_MOTORS)
    rows[3], rows[9] = (
        dataclasses.replace(rows[3], joint=rows[9].joint),
        dataclasses.replace(rows[9], joint=rows[3].joint),
    )
    assert _order_mismatches(distinct, want, rows) == ["left_knee_joint", "right_knee_joint"]


def test_crc_is_unitrees_crc32_core():
    """Against a direct port of Unitree's bit loop, on words and on the robot's C structs packed with the
    formats of unitree_sdk2py/utils/crc.py."""

    def unitree_bit_loop(words):
        crc = 0xFFFFFFFF
        for word in words:
            bit = 1 << 31
            for _ in range(32):
                crc = ((crc << 1) & 0xFFFFFFFF) ^ (0x04C11DB7 if crc & 0x80000000 else 0)
                if word & bit:
                    crc ^= 0x04C11DB7
                bit >>= 1
        return crc

    words = np.random.default_rng(0).integers(0, 2**32, size=40, dtype=np.uint64).astype(np.uint32)
    assert crc32_core(words) == unitree_bit_loop(words.tolist())
    assert crc32_core(np.frombuffer(b"1234", ">u4")) == unitree_bit_loop([0x31323334])
    rng = np.random.default_rng(1)
    cmd = {
        "mode_pr": 0,
        "mode_machine": 5,
        "motor_cmd.mode": np.ones(35),
        "motor_cmd.q": rng.normal(size=35),
        "motor_cmd.kp": rng.uniform(0, 100, 35),
        "motor_cmd.kd": rng.uniform(0, 5, 35),
        "crc": 0,
    }
    packed = [0, 5]
    for i in range(35):
        packed += [
            1,
            np.float32(cmd["motor_cmd.q"][i]),
            0.0,
            0.0,
            np.float32(cmd["motor_cmd.kp"][i]),
            np.float32(cmd["motor_cmd.kd"][i]),
            0,
        ]
    raw = struct.pack("<2B2x" + "B3x5fI" * 35 + "5I", *packed, 0, 0, 0, 0, 0)
    assert lowcmd_crc(cmd) == unitree_bit_loop(struct.unpack(f"<{len(raw) // 4}I", raw)[:-1])
    state = {
        "tick": 7,
        "imu_state.quaternion": [1, 0, 0, 0],
        "motor_state.q": rng.normal(size=35),
        "motor_state.temperature": rng.integers(20, 40, (35, 2)),
        "wireless_remote": np.arange(40),
    }
    values = [0, 0, 0, 0, 7, 1.0, 0.0, 0.0, 0.0, *[0.0] * 9, 0]
    for i in range(35):
        values += [
            0,
            np.float32(state["motor_state.q"][i]),
            0.0,
            0.0,
            0.0,
            *state["motor_state.temperature"][i],
            0.0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        ]
    raw = struct.pack("<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * 35 + "40B5I", *values, *range(40), 0, 0, 0, 0, 0)
    assert lowstate_crc(state) == unitree_bit_loop(struct.unpack(f"<{len(raw) // 4}I", raw)[:-1])


def test_a_state_with_a_wrong_crc_is_dropped():
    sim = SimulatedG1()
    assert decode_lowstate(sim.lowstate()) is not None
    sim.faults["bad_crc"] = True
    assert decode_lowstate(sim.lowstate()) is None
    assert decode_lowstate(sim.lowstate()) is not None  # the next one is good again
