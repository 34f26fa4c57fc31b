"""The bridge from an exported policy to a Unitree G1: ``rt/lowstate`` in, ``rt/lowcmd`` out at the policy's
50 Hz, through :class:`~glad_rl.deploy.g1_safety.G1Controller` (ramp, damping, clamps).

Every ``LowState_`` is checked as it arrives (CRC, as the SDK's examples do: a bad one is dropped and
counted; NaN / range: one bad reading latches damping, even if the next good one replaces it before the
control tick). Each period the newest reading and the newest map go to the controller, and its command is
sent with the per-motor q, dq = 0, kp, kd, tau = 0, ``mode_pr`` PR, motors enabled, ``mode_machine`` echoed
from the state, and Unitree's CRC. The robot's remote works as in unitree_rl_gym's ``deploy_real.py``: start
begins the ramp, A hands over to the policy, select is an e-stop, and with ``sticks`` the sticks give the
policy its velocity command (:class:`~glad_rl.deploy.g1_remote.StickCommand`; a non-finite stick is a
faulty reading, which latches damping); so do :meth:`G1Bridge.advance` and
:meth:`G1Bridge.estop` (SIGINT / SIGTERM under :meth:`G1Bridge.signals_estop`). The loop's period and jitter
are kept per step and logged every ``log_every_s``.

The map comes from a :class:`MapSource`: any callable returning the (33, 21, 3) base-frame map and the
``time.monotonic()`` second it was measured (or None before the first); :class:`DdsMapSource` reads
``glad/height_map`` (the simulated G1's ground truth; a perception process can publish the same topic, or
be passed in directly as a callable).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from glad_rl.deploy import unitree_hg as hg
from glad_rl.deploy.dds import LOWCMD_TOPIC, LOWSTATE_TOPIC, MAP_TOPIC, DdsNode, Latest, write_raw
from glad_rl.deploy.g1_messages import decode_lowstate, encode_lowcmd, reading_from_lowstate
from glad_rl.deploy.g1_remote import BUTTONS, StickCommand, remote_sticks
from glad_rl.deploy.g1_safety import G1Controller, G1Reading, MotorCommand, check_reading

__all__ = ["MapSource", "DdsMapSource", "G1Bridge", "StepRecord", "BUTTONS"]

log = logging.getLogger(__name__)

class MapSource(Protocol):
    """Returns ``(height_map (33, 21, 3) float32, stamp_s)`` with ``stamp_s`` on ``time.monotonic()``'s
    clock, or None while there is no map yet: :class:`DdsMapSource`, or the LiDAR perception's
    :class:`~glad_rl.deploy.lidar.perception.LidarMapping` fed in the same process."""

    def __call__(self) -> tuple[np.ndarray, float] | None: ...


class DdsMapSource:
    """The newest ``glad/height_map`` sample, stamped with its arrival time."""

    def __init__(self, node: DdsNode, shape=(33, 21, 3)):
        self.node, self.shape, self.latest = node, tuple(shape), Latest()
        self._handle = node.subscribe(MAP_TOPIC, hg.HeightMap_, self.latest.put)

    def close(self) -> None:
        """Stop reading the topic."""
        self.node.unsubscribe(MAP_TOPIC, self._handle)

    def __call__(self):
        sample, stamp = self.latest.get()
        if sample is None:
            return None
        return np.asarray(sample.data, dtype=np.float32).reshape(self.shape), stamp


@dataclass(frozen=True)
class StepRecord:
    """One control period: when it started and sent (s, monotonic; ``sent_s`` None: nothing sent), the
    phase, the state it used (tick, arrival s), the map's stamp (s) if one was read, the command's CRC."""

    start_s: float
    sent_s: float | None
    phase: str
    tick: int | None
    state_received_s: float | None
    map_stamp_s: float | None
    crc: int | None


class G1Bridge:
    """Runs ``controller`` against the robot (or the simulated G1) reachable through ``node``.

    Args:
        node: the DDS participant (``DdsNode(0, interface_config("eth0"))`` on a robot).
        controller: the control law and its safety state.
        map_source: see :class:`MapSource`.
        log_every_s: how often the loop's timing is logged (INFO).
        history: how many :class:`StepRecord` are kept.
        sticks: the remote's sticks set ``controller.command`` each period; None keeps the controller's
            fixed command.
    """

    def __init__(
        self,
        node: DdsNode,
        controller: G1Controller,
        map_source: MapSource,
        log_every_s: float = 5.0,
        history: int = 10000,
        sticks: StickCommand | None = None,
    ):
        self.controller, self.map_source, self.sticks = controller, map_source, sticks
        self.dt = controller.dt
        self.n = len(controller.motors)
        self.log_every_s = log_every_s
        self.records: deque[StepRecord] = deque(maxlen=history)
        self.bad_crc_states = 0
        self._lock = threading.Lock()
        self._reading: G1Reading | None = None
        self._fault: str | None = None
        self._estop: str | None = None
        self.fault_s: float | None = None  # arrival (s) of the first reading that failed its checks
        self.estop_s: float | None = None  # when the e-stop came
        self._advance = False
        self._buttons = 0
        self._stick_command: np.ndarray | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.node = node
        self.writer = node.writer(LOWCMD_TOPIC, hg.LowCmd_)
        self._handle = node.subscribe(LOWSTATE_TOPIC, hg.LowState_, self._on_state, raw=True)

    # -- arriving states (Cyclone's thread) --
    def _on_state(self, data: bytes, received_s: float) -> None:
        msg = decode_lowstate(data)
        if msg is None:
            self.bad_crc_states += 1
            return
        reading = reading_from_lowstate(msg, received_s, self.n)
        problem = check_reading(reading, self.controller.cfg, self.controller.motors)
        stick_command = None
        if self.sticks is not None:
            try:
                stick_command = self.sticks(remote_sticks(reading.wireless_remote))
            except ValueError as err:
                problem = problem or str(err)
        buttons = int.from_bytes(reading.wireless_remote[2:4], "little")
        with self._lock:
            self._reading = reading
            if stick_command is not None:
                self._stick_command = stick_command
            if problem is not None and self._fault is None:
                self._fault, self.fault_s = problem, received_s
            pressed = buttons & ~self._buttons
            self._buttons = buttons
        if pressed & BUTTONS["select"]:
            self.estop("select on the remote")
        if pressed & (BUTTONS["start"] | BUTTONS["A"]):
            self.advance()

    def estop(self, reason: str = "e-stop") -> None:
        """Damping from the next period on, for good (safe to call from a signal handler or any thread)."""
        if self._estop is None:
            self._estop, self.estop_s = reason, time.monotonic()

    def advance(self) -> None:
        """The operator's go (zero torque -> ramp, stand -> policy)."""
        self._advance = True

    @property
    def phase(self) -> str:
        return self.controller.phase

    @property
    def reading(self) -> G1Reading | None:
        with self._lock:
            return self._reading

    def step_once(self) -> MotorCommand | None:
        """One control period now: controller step, then publish (if there is something to send)."""
        start = time.monotonic()
        with self._lock:
            reading, fault, stick_command = self._reading, self._fault, self._stick_command
        if stick_command is not None:
            self.controller.command = stick_command
        if self._estop is not None:
            self.controller.estop(self._estop)
        elif fault is not None:
            self.controller.estop(fault)
        if self._advance:
            self._advance = False
            self.controller.advance()
        hmap = stamp = None
        if self.controller.phase == "policy" or self.controller.phase == "stand":
            got = self.map_source()
            if got is not None:
                hmap, stamp = got
        command = self.controller.step(start, reading, hmap, stamp)
        sent = crc = None
        if command is not None and reading is not None:
            crc = self._send(command, reading.mode_machine)
            sent = time.monotonic()
        self.records.append(
            StepRecord(
                start,
                sent,
                command.phase if command else self.controller.phase,
                None if reading is None else reading.tick,
                None if reading is None else reading.received_s,
                stamp,
                crc,
            )
        )
        return command

    def _send(self, command: MotorCommand, mode_machine: int) -> int:
        data, crc = encode_lowcmd(command, mode_machine)
        write_raw(self.writer, data)
        return crc

    def run(self, seconds: float | None = None) -> None:
        """The 50 Hz loop in this thread, until :meth:`stop` (or ``seconds``)."""
        t0 = next_t = time.monotonic()
        next_log = t0 + self.log_every_s
        while not self._stop.is_set() and (seconds is None or time.monotonic() - t0 < seconds):
            self.step_once()
            next_t += self.dt
            now = time.monotonic()
            if now >= next_log:
                log.info("bridge %s: %s", self.controller.phase, self.timing_summary())
                next_log = now + self.log_every_s
            if next_t > now:
                self._stop.wait(next_t - now)
            else:
                next_t = now  # overran a period: start the next one now, do not bunch up
        if self._estop is not None:
            self.step_once()  # a stop after an e-stop leaves damping as the last command
        log.info(
            "bridge stopped in %s (%s): %s",
            self.controller.phase,
            self.controller.reason,
            self.timing_summary(),
        )

    def start(self) -> G1Bridge:
        """Run the loop in a background thread."""
        self._thread = threading.Thread(target=self.run, name="g1-bridge", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """End the loop (the robot keeps the last command sent) and stop reading ``rt/lowstate``."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self.node.unsubscribe(LOWSTATE_TOPIC, self._handle)

    def wait_for_phase(self, phase: str, timeout_s: float) -> bool:
        """Whether the controller reached ``phase`` within ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while self.controller.phase != phase and time.monotonic() < end:
            time.sleep(0.002)
        return self.controller.phase == phase

    def timing_summary(self) -> dict:
        """The loop's period (mean, ms), jitter (|period - dt|: median, p99, max, ms) over the kept steps."""
        starts = np.array([r.start_s for r in list(self.records)])  # a copy: the loop appends meanwhile
        if starts.size < 2:
            return {"steps": int(starts.size)}
        period = np.diff(starts)
        jitter = np.abs(period - self.dt) * 1e3
        return {
            "steps": int(starts.size),
            "period_ms": round(float(period.mean() * 1e3), 3),
            "jitter_median_ms": round(float(np.median(jitter)), 3),
            "jitter_p99_ms": round(float(np.percentile(jitter, 99)), 3),
            "jitter_max_ms": round(float(jitter.max()), 3),
        }

    @contextlib.contextmanager
    def signals_estop(self, signals=(signal.SIGINT, signal.SIGTERM)):
        """Inside the block (main thread only), the first of ``signals`` is an e-stop, a second one stops
        the loop (the robot stays in damping: the last command sent was damping)."""

        def handler(signum, _frame):
            if self._estop is None:
                self.estop(f"signal {signal.Signals(signum).name}")
            else:
                self._stop.set()

        previous = {s: signal.signal(s, handler) for s in signals}
        try:
            yield self
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
