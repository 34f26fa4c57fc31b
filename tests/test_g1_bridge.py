"""The G1 bridge against the simulated G1 over a real DDS loopback (two processes, Cyclone DDS 0.10.2 on
``lo``, multicast off, unicast peers 127.0.0.1 only, domain 37): the shipped stand policy stands 10 s, each
fault ends in damping within one control period, CRCs are checked on both sides, the motor order holds."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import struct
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="the g1 extra (Cyclone DDS 0.10.2) is not installed")

from glad_rl.deploy import (
    PolicyRunner,  # noqa: E402
    cdr,  # noqa: E402
)
from glad_rl.deploy import unitree_hg as hg  # noqa: E402
from glad_rl.deploy.dds import LOWCMD_TOPIC, DdsNode, loopback_config  # noqa: E402
from glad_rl.deploy.g1_bridge import BUTTONS, DdsMapSource, G1Bridge  # noqa: E402
from glad_rl.deploy.g1_motors import G1_MOTORS  # noqa: E402
from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig  # noqa: E402
from glad_rl.deploy.g1_sim import SimConfig, SimProcess  # noqa: E402
from glad_rl.envs.robots import g1  # noqa: E402

DOMAIN = 37
DT = 0.02
MODE_MACHINE = 5


@pytest.fixture(scope="module")
def runner(shipped_stand_export):
    return PolicyRunner(shipped_stand_export.onnx_path)


@pytest.fixture(scope="module")
def sim(runner):
    with SimProcess(
        SimConfig(
            DOMAIN,
            loopback_config(),
            tuple(map(tuple, runner.map_grid_xy.tolist())),
            mode_machine=MODE_MACHINE,
        )
    ) as process:
        yield process


@pytest.fixture(scope="module")
def node(sim):
    return DdsNode(DOMAIN, loopback_config())


def _spawn_qpos() -> np.ndarray:
    qpos = g1.STAND_QPOS.copy()
    qpos[2] += g1.SPAWN_CLEARANCE
    return qpos


@pytest.fixture
def bridge_factory(sim, node, runner):
    """bridge(runner=..., **safety) -> a started bridge on a robot hung again at the spawn pose."""
    made = []

    def make(policy=runner, auto_advance=True, motors=G1_MOTORS, **safety):
        sim.pose(_spawn_qpos())
        controller = G1Controller(policy, SafetyConfig(**safety), auto_advance=auto_advance, motors=motors)
        bridge = G1Bridge(node, controller, DdsMapSource(node)).start()
        made.append(bridge)
        return bridge

    yield make
    for b in made:
        b.stop()


def _first_step_after(bridge, t: float):
    return next(r for r in bridge.records if r.start_s > t)


def _assert_damped(bridge, sim, since_s: float):
    """The first period after ``since_s`` is damping, it is latched, and the sim applies kp 0, kd 8."""
    assert bridge.wait_for_phase("damping", 1.0), bridge.controller.reason
    time.sleep(0.15)
    first = _first_step_after(bridge, since_s)
    assert first.phase == "damping" and first.sent_s is not None
    assert all(r.phase != "damping" for r in bridge.records if r.start_s < since_s)
    stats = sim.stats()
    assert stats["last_targets"]["kp"] == [0.0] * 29 and stats["last_targets"]["kd"] == [8.0] * 29
    assert stats["max_torque_ratio"] <= 1.0
    assert bridge._thread.is_alive() and bridge.phase == "damping"


def test_shipped_stand_policy_stands_ten_seconds_through_the_bridge(sim, bridge_factory):
    before = sim.stats()
    bridge = bridge_factory()  # default 2 s ramp from the measured pose, in the gantry
    assert bridge.wait_for_phase("policy", 10.0), bridge.controller.reason
    sim.release()
    sim.reset_torque_max()
    time.sleep(10.0)
    stats = sim.stats()
    assert bridge.phase == "policy", bridge.controller.reason
    assert stats["base_z"] > 0.6 and not stats["hung"]
    assert stats["max_torque_ratio"] <= 1.0
    assert stats["rejected_crc"] == before["rejected_crc"]
    assert stats["rejected_mode_machine"] == before["rejected_mode_machine"]  # mode_machine 5 echoed
    assert stats["applied"] - before["applied"] > 0.8 * 12.0 / DT
    assert bridge.bad_crc_states == 0
    timing = bridge.timing_summary()  # logged every 5 s; numbers in docs/BENCHMARKS.md, not asserted
    assert timing["steps"] > 500 and {"period_ms", "jitter_median_ms", "jitter_p99_ms"} <= set(timing)


def _in_policy(bridge_factory, sim, **kw):
    bridge = bridge_factory(ramp_s=0.1, **kw)
    assert bridge.wait_for_phase("policy", 5.0), bridge.controller.reason
    time.sleep(0.1)
    sim.reset_torque_max()
    return bridge


def test_dropped_state_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    sim.drop_state(0.2)
    assert bridge.wait_for_phase("damping", 1.0)
    stale = next(
        r
        for r in bridge.records
        if r.state_received_s is not None
        and r.start_s - r.state_received_s > bridge.controller.cfg.state_timeout_s
    )
    _assert_damped(bridge, sim, stale.start_s - 1e-6)
    assert "lowstate is" in bridge.controller.reason


def test_nan_joint_reading_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    sim.nan_joint(9)  # one state only: the next good one must not hide it
    assert bridge.wait_for_phase("damping", 1.0)
    _assert_damped(bridge, sim, bridge.fault_s)
    assert bridge.controller.reason == "reading q is not finite at index [9]"


def test_stale_map_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    sim.freeze_map(True)
    try:
        assert bridge.wait_for_phase("damping", 2.0)
        stale = next(
            r
            for r in bridge.records
            if r.map_stamp_s is not None and r.start_s - r.map_stamp_s > bridge.controller.cfg.map_timeout_s
        )
        _assert_damped(bridge, sim, stale.start_s - 1e-6)
    finally:
        sim.freeze_map(False)
    assert "map is" in bridge.controller.reason


def test_estop_signal_and_remote_end_in_damping_and_stay(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    with bridge.signals_estop():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
    _assert_damped(bridge, sim, bridge.estop_s)
    assert bridge.controller.reason == "signal SIGTERM"
    bridge.stop()
    bridge = _in_policy(bridge_factory, sim)
    sim.remote(BUTTONS["select"])
    try:
        assert bridge.wait_for_phase("damping", 1.0)
        assert bridge.estop_s is not None, bridge.controller.reason
        _assert_damped(bridge, sim, bridge.estop_s)
        assert bridge.controller.reason == "select on the remote"
    finally:
        sim.remote(0)


def test_crc_is_checked_on_both_sides(sim, node, bridge_factory):
    bridge = bridge_factory(auto_advance=False)  # zero torque: sends, never moves
    assert bridge.wait_for_phase("zero_torque", 5.0)
    sim.bad_state_crc()
    time.sleep(0.1)
    assert bridge.bad_crc_states == 1 and bridge.phase == "zero_torque"
    bridge.stop()
    writer = node.writer(LOWCMD_TOPIC, hg.LowCmd_)
    good = {"mode_machine": MODE_MACHINE, "motor_cmd.mode": np.ones(35), "motor_cmd.kd": np.full(35, 0.5)}
    good["crc"] = hg.lowcmd_crc(good)
    before = sim.stats()
    time.sleep(0.3)
    wrong_machine = {**good, "mode_machine": 4}
    wrong_machine["crc"] = hg.lowcmd_crc(wrong_machine)
    for values in (good, {**good, "motor_cmd.kd": np.full(35, 0.6)}, wrong_machine):
        cdr.write_raw(writer, cdr.LOWCMD.encode(values))
        time.sleep(0.1)
    after = sim.stats()
    assert after["applied"] - before["applied"] == 1 and after["last_targets"]["kd"] == [0.5] * 29
    assert after["rejected_crc"] - before["rejected_crc"] == 1
    assert after["rejected_mode_machine"] - before["rejected_mode_machine"] == 1


def _distinct_stand(export, tmp_path):
    """A copy of the policy whose stand pose is distinct per joint (stand + 0.01 (i + 1) rad, in range)."""
    meta = json.loads(export.sidecar_path.read_text())
    meta["default_joint_pos"] = [v + 0.01 * (i + 1) for i, v in enumerate(meta["default_joint_pos"])]
    onnx = shutil.copy(export.onnx_path, tmp_path / "distinct.onnx")
    (tmp_path / "distinct.json").write_text(json.dumps(meta))
    return PolicyRunner(onnx), dict(zip(meta["joint_names"], meta["default_joint_pos"], strict=True))


def _order_mismatches(sim, bridge, want_by_joint) -> list[str]:
    """Joints whose applied target (sim, by its actuator's joint) or reading as the policy sees it differs."""
    assert bridge.wait_for_phase("stand", 5.0)
    time.sleep(0.3)
    stats = sim.stats()
    applied = dict(zip(stats["actuator_joints"], stats["last_targets"]["q"], strict=True))
    measured = dict(zip(stats["actuator_joints"], stats["joint_q"], strict=True))
    seen = bridge.reading.q[bridge.controller.joint_to_motor]
    bad = [j for j in want_by_joint if abs(applied[j] - want_by_joint[j]) > 1e-5]
    names = bridge.controller.runner.meta["joint_names"]
    bad += [j for j, q in zip(names, seen, strict=True) if abs(q - measured[j]) > 2e-3]
    return sorted(set(bad))


def test_motor_order_round_trip_and_a_swapped_pair_is_caught(
    sim, shipped_stand_export, bridge_factory, tmp_path
):
    distinct, want = _distinct_stand(shipped_stand_export, tmp_path)
    right = bridge_factory(distinct, auto_advance=False, ramp_s=0.1)
    assert _order_mismatches(sim, right, want) == []
    right.stop()
    rows = list(G1_MOTORS)
    rows[3], rows[9] = (
        dataclasses.replace(rows[3], joint=rows[9].joint),
        dataclasses.replace(rows[9], joint=rows[3].joint),
    )
    swapped = bridge_factory(distinct, auto_advance=False, ramp_s=0.1, motors=rows)
    assert _order_mismatches(sim, swapped, want) == ["left_knee_joint", "right_knee_joint"]


def test_imu_is_the_pelvis_not_the_torso(sim, bridge_factory):
    """Hung with the pelvis rolled 0.3 rad and the waist turned 0.5 rad: the reading is the pelvis's."""
    bridge = bridge_factory(auto_advance=False)
    qpos = _spawn_qpos()
    qpos[3:7] = [np.cos(0.15), np.sin(0.15), 0.0, 0.0]
    qpos[7 + 12] = 0.5
    sim.pose(qpos)
    time.sleep(0.2)
    stats = sim.stats()
    np.testing.assert_allclose(bridge.reading.quat, stats["pelvis_quat"], atol=1e-6)
    assert np.abs(np.asarray(stats["torso_quat"]) - stats["pelvis_quat"]).max() > 0.1
    np.testing.assert_allclose(bridge.reading.gyro, stats["pelvis_gyro"], atol=1e-3)


def test_crc_is_unitrees_crc32_core():
    """Against a direct port of Unitree's bit loop, the CRC-32/MPEG-2 check value, and the robot's C struct
    packed with the formats of unitree_sdk2py/utils/crc.py."""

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
    assert hg.crc32_core(words) == unitree_bit_loop(words.tolist())
    assert hg.crc32_core(np.frombuffer(b"1234", ">u4")) == unitree_bit_loop([0x31323334])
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
    assert hg.lowcmd_crc(cmd) == unitree_bit_loop(struct.unpack(f"<{len(raw) // 4}I", raw)[:-1])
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
    assert hg.lowstate_crc(state) == unitree_bit_loop(struct.unpack(f"<{len(raw) // 4}I", raw)[:-1])


def test_fast_codec_writes_the_bytes_cyclonedds_writes():
    rng = np.random.default_rng(2)
    msg = hg.LowState_(
        [7, 9],
        1,
        5,
        123456,
        hg.IMUState_([0.5] * 4, [1.0] * 3, [2.0] * 3, [3.0] * 3, -3),
        [
            hg.MotorState_(
                i, float(np.float32(rng.normal())), 0.25, 0.0, 1.5, [i, -i], 24.0, [i, 2 * i], i, [1, 2, 3, i]
            )
            for i in range(35)
        ],
        list(range(40)),
        [0, 1, 2, 3],
        99,
    )
    data = msg.serialize()
    fields = cdr.LOWSTATE.decode(data)
    assert cdr.LOWSTATE.encode(fields) == data
    assert fields["motor_state.temperature"][4].tolist() == [4, -4] and int(fields["tick"]) == 123456
    cmd = hg.LowCmd_(0, 5, [hg.MotorCmd_(1, 0.1 * i, 0.0, 0.0, 40.0, 2.0, i) for i in range(35)], [0] * 4, 77)
    assert cdr.LOWCMD.encode(cdr.LOWCMD.decode(cmd.serialize())) == cmd.serialize()
