"""A simulated G1 behind Unitree's DDS topics, in the role unitree_mujoco plays: CPU MuJoCo on flat ground
that publishes ``rt/lowstate`` at 500 Hz and applies ``rt/lowcmd`` as the motors' PD at every 2 ms physics
step, and feeds the ground-truth map on ``glad/height_map`` at 50 Hz.

It runs in its own process (:class:`SimProcess`), so bridge and robot talk over a real DDS loopback (Cyclone
delivers between participants of one process without the network). The scene is
:func:`glad_rl.envs.robots.g1.build_model` on a plane, started by
:func:`~glad_rl.deploy.rehearsal.standing_g1`.

Motors are the model's actuators in their order, as unitree_mujoco maps motor ``i`` to actuator ``i``
(``simulate_python/unitree_sdk2py_bridge.py``); Menagerie's actuator order is Unitree's. Each actuator becomes
the motor law ``tau = kp (q* - q) + kd (dq* - dq) + tau_ff`` (MuJoCo ``gain = 1``, ``bias = -kp q - kd dq``,
``ctrl = kp q* + kd dq* + tau_ff``), clipped by the joints' torque limits; until a command arrives the
motors are off. A command is applied only with the right CRC and the ``mode_machine`` this robot reports.
The IMU is the pelvis's (Menagerie's ``imu_in_pelvis`` sensors), as on the G1. The robot can hang in a
gantry: its pelvis held still at the spawn pose until :meth:`SimProcess.release` lowers it.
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

__all__ = ["SimConfig", "SimProcess"]


@dataclass(frozen=True)
class SimConfig:
    """``domain_id`` and Cyclone ``dds_config`` XML; ``timestep`` s (one ``LowState_`` per step);
    ``mode_machine`` the G1 type code it reports (any nonzero value; the bridge must echo it);
    ``map_grid_xy`` (33, 21, 2) base-frame cell xy of the map it publishes (the policy's sidecar ``grid_xy``);
    ``map_every`` physics steps per map; ``hung`` starts it in the gantry."""

    domain_id: int
    dds_config: str
    map_grid_xy: tuple
    timestep: float = 0.002
    mode_machine: int = 5
    map_every: int = 10
    hung: bool = True
    log_len: int = 20000


class _Sim:
    """The simulation loop (inside the sim process)."""

    def __init__(self, cfg: SimConfig, conn):
        from glad_rl.deploy import cdr
        from glad_rl.deploy import unitree_hg as hg
        from glad_rl.deploy.dds import LOWCMD_TOPIC, LOWSTATE_TOPIC, MAP_TOPIC, DdsNode
        from glad_rl.deploy.rehearsal import flat_ground_map, standing_g1
        from glad_rl.envs.robots import g1

        self.cfg, self.conn, self.hg, self.cdr, self.flat_ground_map = cfg, conn, hg, cdr, flat_ground_map
        self.grid = np.asarray(cfg.map_grid_xy, dtype=np.float32)
        m = self.model = g1.build_model(None, timestep=cfg.timestep)
        self.data = standing_g1(m)
        self.spawn_qpos = self.data.qpos.copy()
        joints = m.actuator_trnid[:, 0]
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
        self.hung = cfg.hung
        self.mode_pr = 0
        self.tick = 0
        self.lock = threading.Lock()
        self.pending = None  # (LowCmd_, arrival s) newest valid command
        self.counts = {"applied": 0, "rejected_crc": 0, "rejected_mode_machine": 0, "states": 0, "maps": 0}
        self.max_torque_ratio = 0.0
        self.last_targets = None
        self.received = deque(maxlen=cfg.log_len)  # (crc, arrival s) of every valid command
        self.published = deque(maxlen=cfg.log_len)  # (tick, publish s)
        self.faults = {
            "drop_state_until": 0.0,
            "nan_motor": None,
            "map_frozen": False,
            "remote": 0,
            "bad_crc": False,
        }
        self.node = DdsNode(cfg.domain_id, cfg.dds_config)
        self.state_writer = self.node.writer(LOWSTATE_TOPIC, hg.LowState_)
        self.map_writer = self.node.writer(MAP_TOPIC, hg.HeightMap_)
        self.cmd_reader = self.node.reader(LOWCMD_TOPIC, hg.LowCmd_, self._on_command, raw=True)

    def _set_gains(self, kp, kd, ctrl):
        self.model.actuator_biasprm[:, 1] = -kp
        self.model.actuator_biasprm[:, 2] = -kd
        self.data.ctrl[:] = ctrl
        self.kp, self.kd = kp, kd

    def _on_command(self, data: bytes, arrival_s):
        msg = self.cdr.LOWCMD.decode(data)
        with self.lock:
            if int(msg["crc"]) != self.hg.lowcmd_crc(msg):
                self.counts["rejected_crc"] += 1
            elif int(msg["mode_machine"]) != self.cfg.mode_machine:
                self.counts["rejected_mode_machine"] += 1
            else:
                self.pending = msg
                self.received.append((int(msg["crc"]), arrival_s))

    def _apply_pending(self):
        with self.lock:
            msg, self.pending = self.pending, None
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
        self.counts["applied"] += 1

    def _physics_step(self):
        d = self.data
        q, dq = d.qpos[self.qadr], d.qvel[self.vadr]
        demanded = d.ctrl - self.kp * q - self.kd * dq
        self.max_torque_ratio = max(self.max_torque_ratio, float(np.max(np.abs(demanded) / self.tau_limit)))
        mujoco.mj_step(self.model, d)
        if self.hung:
            d.qpos[:7] = self.spawn_qpos[:7]
            d.qvel[:6] = 0.0
            mujoco.mj_forward(self.model, d)

    def _publish_state(self, now):
        d = self.data
        self.tick += 1
        if now < self.faults["drop_state_until"]:
            return
        w, x, y, z = quat = d.sensordata[self.imu["orientation"]]
        pad = np.zeros(35 - self.n)
        q = np.concatenate([d.qpos[self.qadr], pad])
        if self.faults["nan_motor"] is not None:
            q[self.faults["nan_motor"]] = np.nan
            self.faults["nan_motor"] = None
        rpy = [
            math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
            math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
        ]
        remote = np.zeros(40, np.uint8)
        remote[2:4] = np.frombuffer(int(self.faults["remote"]).to_bytes(2, "little"), np.uint8)
        tick = int(round(self.tick * self.cfg.timestep * 1000)) & 0xFFFFFFFF  # ms
        values = {
            "mode_pr": self.mode_pr,
            "mode_machine": self.cfg.mode_machine,
            "tick": tick,
            "imu_state.quaternion": quat,
            "imu_state.gyroscope": d.sensordata[self.imu["gyro"]],
            "imu_state.accelerometer": d.sensordata[self.imu["accelerometer"]],
            "imu_state.rpy": rpy,
            "motor_state.mode": np.r_[np.ones(self.n), pad],
            "motor_state.q": q,
            "motor_state.dq": np.concatenate([d.qvel[self.vadr], pad]),
            "motor_state.tau_est": np.concatenate([d.actuator_force, pad]),
            "wireless_remote": remote,
        }
        values["crc"] = self.hg.lowstate_crc(values) ^ int(self.faults["bad_crc"])
        self.faults["bad_crc"] = False
        self.cdr.write_raw(self.state_writer, self.cdr.LOWSTATE.encode(values))
        self.published.append((tick, time.monotonic()))
        self.counts["states"] += 1

    def _publish_map(self):
        if self.faults["map_frozen"]:
            return
        hmap = self.flat_ground_map(self.grid, float(self.data.qpos[2]))
        self.map_writer.write(self.hg.HeightMap_(self.counts["maps"], hmap.ravel().tolist()))
        self.counts["maps"] += 1

    def _report(self) -> dict:
        d = self.data
        return {
            **self.counts,
            "max_torque_ratio": self.max_torque_ratio,
            "last_targets": self.last_targets,
            "pelvis_quat": d.xquat[self.pelvis].tolist(),
            "torso_quat": d.xquat[self.torso].tolist(),
            "pelvis_gyro": d.sensordata[self.imu["gyro"]].tolist(),
            "base_z": float(d.qpos[2]),
            "joint_q": d.qpos[self.qadr].tolist(),
            "hung": self.hung,
            "actuator_joints": [self.model.joint(j).name for j in self.model.actuator_trnid[:, 0]],
        }

    def _handle(self, request):
        op, *args = request
        if op == "stats":
            return self._report()
        if op == "log":
            return {"received": list(self.received), "published": list(self.published)}
        if op == "reset_torque_max":
            self.max_torque_ratio = 0.0
        elif op == "drop_state":
            self.faults["drop_state_until"] = time.monotonic() + args[0]
        elif op == "nan_joint":
            self.faults["nan_motor"] = int(args[0])
        elif op == "bad_state_crc":
            self.faults["bad_crc"] = True
        elif op == "freeze_map":
            self.faults["map_frozen"] = bool(args[0])
        elif op == "remote":
            self.faults["remote"] = int(args[0])
        elif op == "release":
            self.hung = False
        elif op == "pose":  # hang the robot at qpos (pelvis pose + joints), at rest, motors off
            self.data.qpos[:] = args[0]
            self.data.qvel[:] = 0.0
            self.spawn_qpos = self.data.qpos.copy()
            self.hung = True
            self._set_gains(np.zeros(self.n), np.zeros(self.n), np.zeros(self.n))
            mujoco.mj_forward(self.model, self.data)
        else:
            raise ValueError(f"unknown simulator request {op!r}")
        return None

    def run(self):
        dt = self.cfg.timestep
        next_t = time.monotonic()
        self.conn.send("ready")
        step = 0
        while True:
            while self.conn.poll():
                request = self.conn.recv()
                if request[0] == "stop":
                    return
                self.conn.send(self._handle(request))
            self._apply_pending()
            self._physics_step()
            now = time.monotonic()
            self._publish_state(now)
            step += 1
            if step % self.cfg.map_every == 0:
                self._publish_map()
            next_t += dt
            delay = next_t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -0.1:  # more than 100 ms behind (a loaded machine): do not try to catch up
                next_t = time.monotonic()


def _sim_main(cfg: SimConfig, conn) -> None:
    _Sim(cfg, conn).run()


class SimProcess:
    """Starts the simulated G1 in a child process and talks to it (a context manager).

    Requests return once the sim has handled them (within one physics step): ``stats()``, ``log()``,
    faults ``drop_state(s)``, ``nan_joint(motor)`` (the next state), ``bad_state_crc()`` (the next state),
    ``freeze_map(on)``, ``remote(buttons)``, and
    ``release()`` (out of the gantry), ``pose(qpos)`` (hung again at ``qpos``, motors off).
    """

    def __init__(self, cfg: SimConfig, start_timeout_s: float = 60.0):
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

    def log(self) -> dict:
        return self._ask("log")

    def reset_torque_max(self):
        self._ask("reset_torque_max")

    def drop_state(self, seconds: float):
        self._ask("drop_state", seconds)

    def nan_joint(self, motor: int):
        self._ask("nan_joint", motor)

    def bad_state_crc(self):
        self._ask("bad_state_crc")

    def freeze_map(self, on: bool = True):
        self._ask("freeze_map", on)

    def remote(self, buttons: int):
        self._ask("remote", buttons)

    def release(self):
        self._ask("release")

    def pose(self, qpos):
        self._ask("pose", np.asarray(qpos, dtype=np.float64))

    def close(self):
        if self.process.is_alive():
            try:
                self._conn.send(("stop",))
            except (BrokenPipeError, OSError):
                pass
            self.process.join(10.0)
            if self.process.is_alive():
                self.process.kill()
                self.process.join()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
