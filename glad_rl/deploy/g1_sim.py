"""A simulated G1 behind Unitree's low-level messages, in the role unitree_mujoco plays: CPU MuJoCo on flat
ground that publishes ``rt/lowstate`` at 500 Hz, applies ``rt/lowcmd`` as the motors' PD at every 2 ms
physics step, and feeds the ground-truth map on ``glad/height_map`` at 50 Hz.

- :class:`SimulatedG1`: the physics and the motor law, free of DDS and of the wall clock (serialized
  ``LowState_`` out, serialized ``LowCmd_`` in).
- :func:`lockstep`: the bridge's control law against it in lock step (no DDS, no wall clock, deterministic):
  separates a control or mapping fault from a timing one.
- :class:`SimProcess`: it in its own process on a real DDS loopback (Cyclone delivers between participants of
  one process without the network), in real time: physics steps are due at absolute deadlines
  ``t0 + k dt``; when the process wakes late it catches up the physics to the wall clock with the command it
  holds, as the robot's motors keep the last command, and publishes the newest state. It reports the rate
  it achieved and how far it fell behind, so a test can tell a machine that cannot keep real time from a
  controller that fails.

The scene is :func:`glad_rl.envs.robots.g1.build_model` on a plane, started by
:func:`~glad_rl.deploy.rehearsal.standing_g1`. Motors are the model's actuators in their order, as
unitree_mujoco maps motor ``i`` to actuator ``i`` (``simulate_python/unitree_sdk2py_bridge.py``);
Menagerie's actuator order is Unitree's. Each actuator becomes the motor law
``tau = kp (q* - q) + kd (dq* - dq) + tau_ff`` (MuJoCo ``gain = 1``, ``bias = -kp q - kd dq``,
``ctrl = kp q* + kd dq* + tau_ff``), clipped by the joints' torque limits; until a command arrives the
motors are off. A command is applied only with the right CRC and the ``mode_machine`` this robot reports.
The IMU is the pelvis's (Menagerie's ``imu_in_pelvis`` sensors), as on the G1. The robot can hang in a
gantry: its pelvis held still at the spawn pose until :meth:`SimulatedG1.release`.
"""

from __future__ import annotations

import math
import multiprocessing
import threading
import time
from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from glad_rl.deploy import cdr
from glad_rl.deploy.g1_messages import (
    decode_lowstate,
    encode_lowcmd,
    lowcmd_crc,
    lowstate_crc,
    reading_from_lowstate,
)
from glad_rl.deploy.g1_motors import NUM_IDL_MOTORS
from glad_rl.deploy.g1_remote import encode_remote
from glad_rl.deploy.rehearsal import flat_ground_map, standing_g1
from glad_rl.envs.robots import g1

__all__ = ["SimulatedG1", "LockstepStep", "lockstep", "SimConfig", "SimProcess"]


class SimulatedG1:
    """The G1's physics and motors (see the module docstring); ``timestep`` s per physics step and per
    ``LowState_``; ``mode_machine`` the G1 type code it reports (any nonzero value; a command must echo it);
    ``hung`` starts it in the gantry. Thread-safe between :meth:`receive` and the rest."""

    def __init__(self, timestep: float = 0.002, mode_machine: int = 5, hung: bool = True):
        m = self.model = g1.build_model(None, timestep=timestep)
        self.timestep, self.mode_machine, self.hung = timestep, mode_machine, hung
        self.data = standing_g1(m)
        self.spawn_qpos = self.data.qpos.copy()
        joints = m.actuator_trnid[:, 0]
        self.joint_names = [m.joint(j).name for j in joints]
        self.qadr, self.vadr = m.jnt_qposadr[joints], m.jnt_dofadr[joints]
        self.tau_limit = m.jnt_actfrcrange[joints, 1].copy()
        m.actuator_ctrllimited[:] = 0
        m.actuator_gainprm[:, 0] = 1.0
        self.n = m.nu
        self._set_gains(np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
        self.pelvis, self.torso = m.body("pelvis").id, m.body(g1.TORSO_BODY).id

        def span(name):
            s = m.sensor(name)
            return slice(int(s.adr[0]), int(s.adr[0] + s.dim[0]))

        self.imu = {k: span(f"{k}_pelvis") for k in ("orientation", "gyro", "accelerometer")}
        self.steps, self.mode_pr = 0, 0
        self._lock = threading.Lock()
        self._pending = None  # the newest valid LowCmd_ fields, applied at the next physics step
        self.counts = {"applied": 0, "rejected_crc": 0, "rejected_mode_machine": 0}
        self.last_targets: dict | None = None
        self.faults = {"nan_motor": None, "remote": encode_remote(), "bad_crc": False}
        self.reset_extremes()

    @property
    def time(self) -> float:
        """Simulated seconds since the start."""
        return self.steps * self.timestep

    def _set_gains(self, kp, kd, ctrl):
        self.model.actuator_biasprm[:, 1] = -kp
        self.model.actuator_biasprm[:, 2] = -kd
        self.data.ctrl[:] = ctrl
        self.kp, self.kd = kp, kd

    def reset_extremes(self) -> None:
        """Restart the largest demanded torque (fraction of the limit) and joint speeds (rad/s) kept."""
        self.max_torque_ratio = 0.0
        self.max_joint_speed = np.zeros(self.n)

    def receive(self, data: bytes) -> str:
        """A serialized ``LowCmd_``: kept for the next physics step if its CRC and ``mode_machine`` are
        right. Returns ``"applied"``, ``"rejected_crc"`` or ``"rejected_mode_machine"`` (also counted)."""
        msg = cdr.LOWCMD.decode(data)
        if int(msg["crc"]) != lowcmd_crc(msg):
            verdict = "rejected_crc"
        elif int(msg["mode_machine"]) != self.mode_machine:
            verdict = "rejected_mode_machine"
        else:
            verdict = "applied"
        with self._lock:
            self.counts[verdict] += 1
            if verdict == "applied":
                self._pending = msg
        return verdict

    def _apply_pending(self):
        with self._lock:
            msg, self._pending = self._pending, None
        if msg is None:
            return
        field = {
            k: msg[f"motor_cmd.{k}"][: self.n].astype(np.float64) for k in ("q", "dq", "tau", "kp", "kd")
        }
        on = msg["motor_cmd.mode"][: self.n] == 1
        kp, kd = np.where(on, field["kp"], 0.0), np.where(on, field["kd"], 0.0)
        self._set_gains(kp, kd, np.where(on, kp * field["q"] + kd * field["dq"] + field["tau"], 0.0))
        self.mode_pr = int(msg["mode_pr"])
        self.last_targets = {k: v.tolist() for k, v in field.items()}

    def step(self) -> None:
        """One physics step with the newest command. Split as MuJoCo's ``mj_step2`` (forces, integration)
        then ``mj_step1`` of the new state (kinematics, position and velocity sensors), so the IMU of
        :meth:`lowstate` is of the same instant as the joints (after a plain ``mj_step`` it is a step old)."""
        self._apply_pending()
        d = self.data
        q, dq = d.qpos[self.qadr], d.qvel[self.vadr]
        demanded = d.ctrl - self.kp * q - self.kd * dq
        self.max_torque_ratio = max(self.max_torque_ratio, float(np.max(np.abs(demanded) / self.tau_limit)))
        mujoco.mj_step2(self.model, d)
        if self.hung:
            d.qpos[:7] = self.spawn_qpos[:7]
            d.qvel[:6] = 0.0
        mujoco.mj_step1(self.model, d)
        np.maximum(self.max_joint_speed, np.abs(d.qvel[self.vadr]), out=self.max_joint_speed)
        self.steps += 1

    def lowstate(self) -> bytes:
        """The serialized ``LowState_`` of now (``tick`` in ms of simulated time), with its CRC; the content
        faults (one NaN joint, a wrong CRC: next state only; the remote's keys and sticks) applied."""
        d = self.data
        w, x, y, z = quat = d.sensordata[self.imu["orientation"]]
        pad = np.zeros(NUM_IDL_MOTORS - self.n)
        q = np.concatenate([d.qpos[self.qadr], pad])
        if self.faults["nan_motor"] is not None:
            q[self.faults["nan_motor"]] = np.nan
            self.faults["nan_motor"] = None
        rpy = [
            math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
        ]
        values = {
            "mode_pr": self.mode_pr,
            "mode_machine": self.mode_machine,
            "tick": self.tick,
            "imu_state.quaternion": quat,
            "imu_state.gyroscope": d.sensordata[self.imu["gyro"]],
            "imu_state.accelerometer": d.sensordata[self.imu["accelerometer"]],
            "imu_state.rpy": rpy,
            "motor_state.mode": np.r_[np.ones(self.n), pad],
            "motor_state.q": q,
            "motor_state.dq": np.concatenate([d.qvel[self.vadr], pad]),
            "motor_state.tau_est": np.concatenate([d.actuator_force, pad]),
            "wireless_remote": self.faults["remote"],
        }
        values["crc"] = lowstate_crc(values) ^ int(self.faults["bad_crc"])
        self.faults["bad_crc"] = False
        return cdr.LOWSTATE.encode(values)

    @property
    def tick(self) -> int:
        """``LowState_.tick`` of now: ms of simulated time (uint32)."""
        return int(round(self.time * 1000)) & 0xFFFFFFFF

    def height_map(self, grid_xy: np.ndarray) -> np.ndarray:
        """(33, 21, 3) the base-frame map of the flat ground at the (33, 21, 2) cell xy ``grid_xy``."""
        return flat_ground_map(grid_xy, float(self.data.qpos[2]))

    def release(self) -> None:
        """Out of the gantry."""
        self.hung = False

    def pose(self, qpos) -> None:
        """Hang the robot at ``qpos`` (pelvis pose + joints), at rest, motors off until the next command."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        self.spawn_qpos = self.data.qpos.copy()
        self.hung = True
        with self._lock:
            self._pending = None
        self._set_gains(np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
        mujoco.mj_forward(self.model, self.data)

    def report(self) -> dict:
        """Counts, extremes, the last applied targets and the true pose (lists, for a pipe)."""
        d = self.data
        worst = int(np.argmax(self.max_joint_speed))
        with self._lock:
            counts = dict(self.counts)
        return {
            **counts,
            "max_torque_ratio": self.max_torque_ratio,
            "max_joint_speed": float(self.max_joint_speed[worst]),
            "fastest_joint": self.joint_names[worst],
            "last_targets": self.last_targets,
            "pelvis_quat": d.xquat[self.pelvis].tolist(),
            "torso_quat": d.xquat[self.torso].tolist(),
            "pelvis_gyro": d.sensordata[self.imu["gyro"]].tolist(),
            "base_z": float(d.qpos[2]),
            "base_xy": d.qpos[:2].tolist(),
            "joint_q": d.qpos[self.qadr].tolist(),
            "hung": self.hung,
            "actuator_joints": list(self.joint_names),
            "sim_time_s": self.time,
        }


@dataclass(frozen=True)
class LockstepStep:
    """One control period of :func:`lockstep`: its start in simulated time (s), the phase, the command sent
    (None: nothing); over the period, the pelvis height at its end (m), the largest joint speed (rad/s) and
    the largest demanded torque as a fraction of its limit."""

    time_s: float
    phase: str
    command: object
    base_z: float
    max_joint_speed: float
    max_torque_ratio: float


def lockstep(
    controller, sim: SimulatedG1, seconds: float, release_at_policy: bool = True, state_delay_s: float = 0.0
) -> list[LockstepStep]:
    """Run ``controller`` (a :class:`~glad_rl.deploy.g1_safety.G1Controller`) against ``sim`` for
    ``seconds`` of simulated time in lock step: each control period the newest ``LowState_`` (serialized,
    CRC-checked, decoded as the bridge does) and the ground-truth map, both fresh, go to the controller; its
    command (serialized with CRC) drives the next ``dt / timestep`` physics steps. With
    ``release_at_policy`` the robot leaves the gantry when the policy takes over (as the loopback test does).
    ``state_delay_s`` > 0 hands the controller the state of that long ago instead (a link that delivers late;
    ``benchmarks/g1_delay_tolerance.py``).
    """
    decimation = int(round(controller.dt / sim.timestep))
    if abs(decimation * sim.timestep - controller.dt) > 1e-9:
        raise ValueError(f"control period {controller.dt} s is not a multiple of the sim's {sim.timestep} s")
    grid = controller.runner.map_grid_xy
    delay_steps = int(round(state_delay_s / sim.timestep))
    states = deque([sim.lowstate()], maxlen=delay_steps + 1)  # the serialized states of the last delay
    out = []
    for _ in range(int(round(seconds / controller.dt))):
        now = sim.time
        if not delay_steps:
            states.append(sim.lowstate())
        msg = decode_lowstate(states[0])
        reading = None if msg is None else reading_from_lowstate(msg, now, len(controller.motors))
        command = controller.step(now, reading, sim.height_map(grid), now)
        if command is not None and reading is not None:
            sim.receive(encode_lowcmd(command, reading.mode_machine)[0])
        if release_at_policy and controller.phase == "policy":
            sim.release()
        sim.reset_extremes()
        for _ in range(decimation):
            sim.step()
            if delay_steps:
                states.append(sim.lowstate())
        speed, torque = float(sim.max_joint_speed.max()), sim.max_torque_ratio
        out.append(LockstepStep(now, controller.phase, command, float(sim.data.qpos[2]), speed, torque))
    return out


@dataclass(frozen=True)
class SimConfig:
    """The simulated G1 on DDS: ``domain_id`` and Cyclone ``dds_config`` XML; ``map_grid_xy`` (33, 21, 2)
    base-frame cell xy of the map it publishes (the policy's sidecar ``grid_xy``); ``timestep`` s (one
    ``LowState_`` per step); ``mode_machine``; ``map_every`` physics steps per map; ``hung`` starts it in the
    gantry; ``max_catch_up_s``: further behind than this the sim stops catching up (the lost time is counted
    as ``slipped_s``); ``log_len`` commands and states kept for :meth:`SimProcess.log`."""

    domain_id: int
    dds_config: str
    map_grid_xy: tuple
    timestep: float = 0.002
    mode_machine: int = 5
    map_every: int = 10
    hung: bool = True
    max_catch_up_s: float = 0.25
    log_len: int = 20000


class _SimNode:
    """:class:`SimulatedG1` on DDS in real time (inside the sim process)."""

    def __init__(self, cfg: SimConfig, conn):
        from glad_rl.deploy import unitree_hg as hg
        from glad_rl.deploy.dds import LOWCMD_TOPIC, LOWSTATE_TOPIC, MAP_TOPIC, DdsNode, write_raw

        self.cfg, self.conn, self.hg, self.write_raw = cfg, conn, hg, write_raw
        self.sim = SimulatedG1(cfg.timestep, cfg.mode_machine, cfg.hung)
        self.grid = np.asarray(cfg.map_grid_xy, dtype=np.float32)
        self.received = deque(maxlen=cfg.log_len)  # (crc, arrival s) of every applied command
        self.published = deque(maxlen=cfg.log_len)  # (tick, publish s) of every state
        self.drop_state_until, self.map_frozen = 0.0, False
        self.states = self.maps = 0
        self.max_lag_s = self.max_state_gap_s = self.slipped_s = 0.0
        self.last_publish_s: float | None = None
        self.node = DdsNode(cfg.domain_id, cfg.dds_config)
        self.state_writer = self.node.writer(LOWSTATE_TOPIC, hg.LowState_)
        self.map_writer = self.node.writer(MAP_TOPIC, hg.HeightMap_)
        self.node.subscribe(LOWCMD_TOPIC, hg.LowCmd_, self._on_command, raw=True)

    def _on_command(self, data: bytes, arrival_s: float):
        if self.sim.receive(data) == "applied":
            self.received.append((int(cdr.LOWCMD.decode(data, ["crc"])["crc"]), arrival_s))

    def _publish_state(self, now: float):
        if now < self.drop_state_until:
            return
        self.write_raw(self.state_writer, self.sim.lowstate())
        sent = time.monotonic()
        if self.last_publish_s is not None:
            self.max_state_gap_s = max(self.max_state_gap_s, sent - self.last_publish_s)
        self.last_publish_s = sent
        self.published.append((self.sim.tick, sent))
        self.states += 1

    def _publish_map(self):
        if not self.map_frozen:
            hmap = self.sim.height_map(self.grid)
            self.map_writer.write(self.hg.HeightMap_(self.maps, hmap.ravel().tolist()))
            self.maps += 1

    def _report(self) -> dict:
        return {
            **self.sim.report(),
            "states": self.states,
            "maps": self.maps,
            "steps": self.sim.steps,
            "wall_s": time.monotonic(),
            "max_lag_ms": self.max_lag_s * 1e3,
            "max_state_gap_ms": self.max_state_gap_s * 1e3,
            "slipped_s": self.slipped_s,
        }

    def _handle(self, request):
        op, *args = request
        sim = self.sim
        if op == "stats":
            return self._report()
        if op == "log":
            return {"received": list(self.received), "published": list(self.published)}
        if op == "reset_extremes":  # also the timing extremes: a new measurement window
            sim.reset_extremes()
            self.max_lag_s = self.max_state_gap_s = 0.0
        elif op == "drop_state":
            self.drop_state_until = time.monotonic() + args[0]
        elif op == "nan_joint":
            sim.faults["nan_motor"] = int(args[0])
        elif op == "bad_state_crc":
            sim.faults["bad_crc"] = True
        elif op == "freeze_map":
            self.map_frozen = bool(args[0])
        elif op == "remote":
            sim.faults["remote"] = encode_remote(int(args[0]), **args[1])
        elif op == "release":
            sim.release()
        elif op == "pose":
            sim.pose(args[0])
        else:
            raise ValueError(f"unknown simulator request {op!r}")
        return None

    def run(self):
        dt, sim = self.cfg.timestep, self.sim
        self.conn.send("ready")
        t0 = time.monotonic() - sim.steps * dt  # step k is due at t0 + k dt
        while True:
            while self.conn.poll():
                request = self.conn.recv()
                if request[0] == "stop":
                    return
                self.conn.send(self._handle(request))
            now = time.monotonic()
            due = int((now - t0) / dt)
            if due <= sim.steps:
                time.sleep(max(0.0, t0 + (sim.steps + 1) * dt - now))
                continue
            behind = (due - sim.steps - 1) * dt
            self.max_lag_s = max(self.max_lag_s, behind)
            if behind > self.cfg.max_catch_up_s:  # a stalled process: resume from now, count the loss
                self.slipped_s += behind
                t0 += behind
                due = sim.steps + 1
            maps_before = sim.steps // self.cfg.map_every
            while sim.steps < due:
                sim.step()
            self._publish_state(now)
            if sim.steps // self.cfg.map_every != maps_before:
                self._publish_map()


def _sim_main(cfg: SimConfig, conn) -> None:
    node = _SimNode(cfg, conn)
    with node.node:
        node.run()


class SimProcess:
    """Starts the simulated G1 on DDS in a child process and talks to it (a context manager).

    Requests return once the sim has handled them (within one physics step): ``stats()`` (see
    :meth:`SimulatedG1.report`, plus ``states``, ``maps``, ``steps``, ``wall_s``: monotonic s when asked,
    ``max_lag_ms``: how far its physics fell behind the wall clock, ``max_state_gap_ms``: the longest wall
    time between two published states, ``slipped_s``; :meth:`real_time` turns two into rates), ``log()``,
    ``reset_extremes()``, faults ``drop_state(s)``, ``nan_joint(motor)`` (the next state), ``bad_state_crc()``
    (the next state), ``freeze_map(on)``, ``remote(buttons, **sticks)`` (held until the next call), and
    ``release()`` (out of the gantry),
    ``pose(qpos)`` (hung again at ``qpos``, motors off).
    """

    def __init__(self, cfg: SimConfig, start_timeout_s: float = 60.0):
        self.cfg = cfg
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_sim_main, args=(cfg, child), daemon=True, name="simulated-g1")
        self.process.start()
        deadline = time.monotonic() + start_timeout_s
        while not self._conn.poll(0.1):
            if not self.process.is_alive() or time.monotonic() > deadline:
                self.close()
                raise RuntimeError(
                    f"the simulated G1 did not start (exit code {self.process.exitcode}, "
                    f"{start_timeout_s} s allowed)"
                )
        if self._conn.recv() != "ready":
            self.close()
            raise RuntimeError("the simulated G1 did not start")

    def _ask(self, *request):
        self._conn.send(request)
        if not self._conn.poll(10.0):
            raise RuntimeError(f"the simulated G1 did not answer {request[0]!r}")
        return self._conn.recv()

    def stats(self) -> dict:
        return self._ask("stats")

    def real_time(self, before: dict, after: dict) -> dict:
        """Between two :meth:`stats`: physics and state rates achieved (Hz) against the nominal one, the
        largest lag behind the wall clock and the longest gap between states (ms, since the last
        ``reset_extremes``) and the time given up as unrecoverable (s)."""
        wall = after["wall_s"] - before["wall_s"]
        return {
            "nominal_hz": 1.0 / self.cfg.timestep,
            "physics_hz": (after["steps"] - before["steps"]) / wall,
            "state_hz": (after["states"] - before["states"]) / wall,
            "max_lag_ms": after["max_lag_ms"],
            "max_state_gap_ms": after["max_state_gap_ms"],
            "slipped_s": after["slipped_s"] - before["slipped_s"],
        }

    def log(self) -> dict:
        return self._ask("log")

    def reset_extremes(self):
        self._ask("reset_extremes")

    def drop_state(self, seconds: float):
        self._ask("drop_state", seconds)

    def nan_joint(self, motor: int):
        self._ask("nan_joint", motor)

    def bad_state_crc(self):
        self._ask("bad_state_crc")

    def freeze_map(self, on: bool = True):
        self._ask("freeze_map", on)

    def remote(self, buttons: int = 0, **sticks: float):
        """Hold the remote's key word ``buttons`` and the named sticks (lx, rx, ry, ly in [-1, 1]; others 0)
        until the next call."""
        self._ask("remote", buttons, sticks)

    def release(self):
        self._ask("release")

    def pose(self, qpos):
        self._ask("pose", np.asarray(qpos, dtype=np.float64))

    def close(self):
        if self.process.is_alive():
            try:
                self._conn.send(("stop",))
            except (BrokenPipeError, OSError):
                pass  # the child is already going: joined (or killed) below all the same
            self.process.join(10.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
