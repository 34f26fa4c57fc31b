"""The G1 bridge against the simulated G1 over a real DDS loopback (two processes, Cyclone DDS 0.10.2 on
``lo``, multicast off, unicast peers 127.0.0.1 only, domain 37): the shipped stand policy stands 10 s, the
remote's sticks set its command, each injected fault (a NaN stick among them) ends in damping within one
control period with no exception escaping and the torques within their limits, CRCs are checked on both
sides. One simulated G1 serves the module; each test starts a bridge."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytest.importorskip("cyclonedds", reason="the g1 extra (Cyclone DDS 0.10.2) is not installed")

from glad_rl.deploy import PolicyRunner, cdr  # noqa: E402
from glad_rl.deploy import unitree_hg as hg  # noqa: E402
from glad_rl.deploy.dds import LOWCMD_TOPIC, LOWSTATE_TOPIC, DdsNode, loopback_config, write_raw  # noqa: E402
from glad_rl.deploy.g1_bridge import BUTTONS, DdsMapSource, G1Bridge  # noqa: E402
from glad_rl.deploy.g1_messages import decode_lowstate, lowcmd_crc  # noqa: E402
from glad_rl.deploy.g1_remote import StickCommand  # noqa: E402
from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig  # noqa: E402
from glad_rl.deploy.g1_sim import SimConfig, SimProcess  # noqa: E402
from glad_rl.envs.robots import g1  # noqa: E402

# An exception in the bridge's thread or a DDS callback fails the test.
pytestmark = pytest.mark.filterwarnings("error::pytest.PytestUnhandledThreadExceptionWarning")

DOMAIN = 37
MODE_MACHINE = 5


@pytest.fixture(scope="module")
def runner(shipped_stand_export):
    return PolicyRunner(shipped_stand_export.onnx_path)


@pytest.fixture(scope="module")
def sim(runner):
    grid = tuple(map(tuple, runner.map_grid_xy.tolist()))
    with SimProcess(SimConfig(DOMAIN, loopback_config(), grid, mode_machine=MODE_MACHINE)) as process:
        yield process


@pytest.fixture(scope="module")
def node(sim):
    with DdsNode(DOMAIN, loopback_config()) as participant:  # deleted before the sim stops
        yield participant


def _spawn_qpos() -> np.ndarray:
    qpos = g1.STAND_QPOS.copy()
    qpos[2] += g1.SPAWN_CLEARANCE
    return qpos


@pytest.fixture
def bridge_factory(sim, node, runner):
    """make(auto_advance=..., sticks=..., **safety) -> a started bridge on the robot hung again at the spawn
    pose."""
    made = []

    def make(auto_advance=True, sticks=None, **safety):
        sim.pose(_spawn_qpos())
        _wait_for_a_state_after(node, sim.stats()["sim_time_s"])  # none of the previous pose reaches it
        controller = G1Controller(runner, SafetyConfig(**safety), auto_advance=auto_advance)
        source = DdsMapSource(node)
        bridge = G1Bridge(node, controller, source, sticks=sticks).start()
        made.append((bridge, source))
        return bridge

    yield make
    for bridge, source in made:
        bridge.stop()
        source.close()


def _wait_for_a_state_after(node, sim_time_s: float, timeout_s: float = 5.0) -> None:
    """Until a ``LowState_`` stamped after ``sim_time_s`` (its tick, ms of simulated time) has arrived."""
    arrived = threading.Event()

    def on_state(data, _received_s):
        msg = decode_lowstate(data)
        if msg is not None and int(msg["tick"]) > round(sim_time_s * 1000):
            arrived.set()

    handle = node.subscribe(LOWSTATE_TOPIC, hg.LowState_, on_state, raw=True)
    try:
        assert arrived.wait(timeout_s), f"no lowstate after t = {sim_time_s} s of the simulated G1"
    finally:
        node.unsubscribe(LOWSTATE_TOPIC, handle)


def _real_time(sim, before: dict, after: dict) -> str:
    rt = sim.real_time(before, after)
    return (
        f"simulated G1: physics {rt['physics_hz']:.0f} Hz of {rt['nominal_hz']:.0f} Hz, states "
        f"{rt['state_hz']:.0f} Hz, worst lag behind the wall clock {rt['max_lag_ms']:.0f} ms, longest gap "
        f"between states {rt['max_state_gap_ms']:.0f} ms, {rt['slipped_s']:.2f} s given up; load average "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    )


def test_shipped_stand_policy_stands_ten_seconds_through_the_bridge(sim, bridge_factory):
    before_start = sim.stats()
    bridge = bridge_factory()  # default 2 s ramp from the measured pose, in the gantry
    assert bridge.wait_for_phase("policy", 10.0), bridge.controller.reason
    sim.release()
    sim.reset_extremes()
    before = sim.stats()
    end = time.monotonic() + 10.0
    while time.monotonic() < end and bridge.phase == "policy":
        time.sleep(0.05)
    after = sim.stats()
    timing = _real_time(sim, before_start, after)  # rates over ramp and stand; extremes over the stand
    rt = sim.real_time(before_start, after)
    loop = bridge.timing_summary()  # logged every 5 s; numbers in docs/BENCHMARKS.md
    timing += f"; bridge loop {loop}; the bridge ended in {bridge.phase} ({bridge.controller.reason})"
    # Whether this machine kept the simulated robot's physics on the wall clock: if not, nothing is judged.
    assert rt["physics_hz"] >= 0.98 * rt["nominal_hz"] and rt["slipped_s"] == 0, (
        f"this machine could not run the simulated G1 in real time: {timing}"
    )
    # Late states or control periods (a loaded machine) make the stand harder, not void; a failure says so.
    bound_ms = bridge.controller.cfg.state_timeout_s * 1e3
    if rt["max_state_gap_ms"] > bound_ms or loop["jitter_max_ms"] > bound_ms:
        timing = f"states or control periods came later than the {bound_ms:.0f} ms bound here: {timing}"
    assert bridge.phase == "policy", timing
    assert after["base_z"] > 0.6 and not after["hung"], f"fell: pelvis at {after['base_z']:.2f} m; {timing}"
    assert after["max_torque_ratio"] <= 1.0
    assert after["rejected_crc"] == before_start["rejected_crc"]
    assert after["rejected_mode_machine"] == before_start["rejected_mode_machine"]  # mode_machine echoed
    assert after["applied"] - before["applied"] > 0.8 * 10.0 / bridge.dt
    assert bridge.bad_crc_states == 0
    assert loop["steps"] > 500 and {"period_ms", "jitter_median_ms", "jitter_p99_ms"} <= set(loop)


def _in_policy(bridge_factory, sim, state_timeout_s=0.15, sticks=None):
    """A bridge in the policy phase, hung in the gantry. The fault tests use a 150 ms state-age bound: below
    the 200 ms drop they inject, above the late states of a loaded test machine, so that only the injected
    fault trips."""
    bridge = bridge_factory(ramp_s=0.1, state_timeout_s=state_timeout_s, sticks=sticks)
    assert bridge.wait_for_phase("policy", 5.0), bridge.controller.reason
    time.sleep(0.1)
    sim.reset_extremes()
    return bridge


def _assert_damped(bridge, sim, since_s: float):
    """The first period that started after ``since_s`` sent damping, none before did; damping is latched,
    the sim applies kp 0, kd 8, no torque went past its limit and the bridge's loop still runs."""
    assert bridge.wait_for_phase("damping", 1.0), bridge.controller.reason
    time.sleep(0.15)
    records = list(bridge.records)
    first = next(r for r in records if r.start_s > since_s)
    assert first.phase == "damping" and first.sent_s is not None, first
    assert all(r.phase != "damping" for r in records if r.start_s <= since_s)
    assert all(r.phase == "damping" for r in records if r.start_s >= first.start_s)
    stats = sim.stats()
    assert stats["last_targets"]["kp"] == [0.0] * 29 and stats["last_targets"]["kd"] == [8.0] * 29
    assert stats["max_torque_ratio"] <= 1.0
    assert bridge._thread.is_alive() and bridge.phase == "damping"


def test_state_dropped_for_200_ms_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    dropped_at = time.monotonic()
    sim.drop_state(0.2)
    assert bridge.wait_for_phase("damping", 1.0)
    assert bridge.controller.reason.startswith("lowstate is "), bridge.controller.reason
    bound = bridge.controller.cfg.state_timeout_s
    records = [r for r in list(bridge.records) if r.state_received_s is not None]
    stale = next(r for r in records if r.start_s - r.state_received_s > bound)
    assert stale.start_s > dropped_at
    _assert_damped(bridge, sim, stale.start_s - 1e-6)


def test_nan_joint_reading_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    sim.nan_joint(9)  # one state only: the next good one must not hide it
    assert bridge.wait_for_phase("damping", 1.0)
    assert bridge.controller.reason == "reading q is not finite at index [9]"
    _assert_damped(bridge, sim, bridge.fault_s)


def test_stale_map_ends_in_damping(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    frozen_at = time.monotonic()
    sim.freeze_map(True)
    try:
        assert bridge.wait_for_phase("damping", 2.0)
        assert bridge.controller.reason.startswith("map is "), bridge.controller.reason
        bound = bridge.controller.cfg.map_timeout_s
        stale = next(
            r for r in list(bridge.records) if r.map_stamp_s is not None and r.start_s - r.map_stamp_s > bound
        )
        assert stale.start_s > frozen_at
        _assert_damped(bridge, sim, stale.start_s - 1e-6)
    finally:
        sim.freeze_map(False)


def test_estop_by_signal_ends_in_damping_and_stays(sim, bridge_factory):
    bridge = _in_policy(bridge_factory, sim)
    with bridge.signals_estop():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)  # the handler runs in this (main) thread
    assert bridge.estop_s is not None
    assert bridge.wait_for_phase("damping", 1.0)
    assert bridge.controller.reason == "signal SIGTERM"
    _assert_damped(bridge, sim, bridge.estop_s)


@pytest.mark.parametrize(
    ("remote", "reason", "since"),
    [
        ({"buttons": BUTTONS["select"]}, "select on the remote", "estop_s"),  # the e-stop key
        ({"ly": float("nan")}, "remote stick ly is not finite (nan)", "fault_s"),  # a faulty stick reading
    ],
    ids=["select", "nan_stick"],
)
def test_the_remote_ends_in_damping_and_it_stays(sim, bridge_factory, remote, reason, since):
    bridge = _in_policy(bridge_factory, sim, sticks=StickCommand())
    sim.remote(**remote)
    try:
        assert bridge.wait_for_phase("damping", 1.0)
        assert bridge.controller.reason == reason
        _assert_damped(bridge, sim, getattr(bridge, since))
    finally:
        sim.remote(0)


def _wait_for(predicate, timeout_s: float = 1.0) -> bool:
    end = time.monotonic() + timeout_s
    while not predicate() and time.monotonic() < end:
        time.sleep(0.005)
    return predicate()


def test_the_remotes_sticks_give_the_policy_its_command(sim, bridge_factory):
    bridge = bridge_factory(auto_advance=False, sticks=StickCommand(max_vx=1.0, max_yaw_rate=0.5))
    assert bridge.wait_for_phase("zero_torque", 5.0)
    sim.remote(0, ly=0.6, rx=-0.4, lx=0.9)  # vx 0.6 m/s, yaw +0.2 rad/s; vy stays 0 (max_vy 0)
    try:
        assert _wait_for(lambda: np.allclose(bridge.controller.command, [0.6, 0.0, 0.2], atol=1e-6))
    finally:
        sim.remote(0)
    assert _wait_for(lambda: np.array_equal(bridge.controller.command, [0.0, 0.0, 0.0]))
    assert bridge.phase == "zero_torque"


def test_crc_is_checked_on_both_sides(sim, node, bridge_factory):
    bridge = bridge_factory(auto_advance=False)  # zero torque: sends, never moves
    assert bridge.wait_for_phase("zero_torque", 5.0)
    sim.bad_state_crc()
    time.sleep(0.1)
    assert bridge.bad_crc_states == 1 and bridge.phase == "zero_torque"
    bridge.stop()
    writer = node.writer(LOWCMD_TOPIC, hg.LowCmd_)
    good = {"mode_machine": MODE_MACHINE, "motor_cmd.mode": np.ones(35), "motor_cmd.kd": np.full(35, 0.5)}
    good["crc"] = lowcmd_crc(good)
    corrupted = {**good, "motor_cmd.kd": np.full(35, 0.6)}  # changed after the CRC was computed
    wrong_machine = {**good, "mode_machine": 4}
    wrong_machine["crc"] = lowcmd_crc(wrong_machine)
    time.sleep(0.3)
    before = sim.stats()
    for values in (good, corrupted, wrong_machine):
        write_raw(writer, cdr.LOWCMD.encode(values))
        time.sleep(0.1)
    after = sim.stats()
    assert after["applied"] - before["applied"] == 1 and after["last_targets"]["kd"] == [0.5] * 29
    assert after["rejected_crc"] - before["rejected_crc"] == 1
    assert after["rejected_mode_machine"] - before["rejected_mode_machine"] == 1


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


_CLOSED_NODES = """
import gc, sys, time
from glad_rl.deploy import unitree_hg as hg
from glad_rl.deploy.dds import LOWSTATE_TOPIC, DdsNode, loopback_config
for attempt in range(2):  # closed, the domain can be configured again in the same process
    node = DdsNode(int(sys.argv[1]), loopback_config())
    got = []
    node.subscribe(LOWSTATE_TOPIC, hg.LowState_, lambda sample, t: got.append(t), raw=True)
    end = time.monotonic() + 10.0
    while len(got) < 50 and time.monotonic() < end:
        time.sleep(0.01)
    assert len(got) >= 50, f"attempt {attempt}: {len(got)} states from the simulated G1"
    node.close()
    node.close()  # idempotent
    del node
    for _ in range(20):  # the listeners' reference cycles collected while the sim still publishes
        gc.collect()
        time.sleep(0.01)
print("closed twice")
"""


def test_a_closed_node_leaves_no_listener_for_cyclone_to_call(sim):
    """Left to the garbage collector, a reader's listener was freed before its reader and the next state
    crashed the process (a segfault, seen in the suite); closed, the node takes states, is collected while
    the sim publishes on, and the same domain opens again."""
    done = subprocess.run([sys.executable, "-c", _CLOSED_NODES, str(DOMAIN)], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "closed twice"
