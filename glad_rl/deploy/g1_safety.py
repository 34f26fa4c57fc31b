"""The G1 bridge's control law with its safety behaviour, free of DDS: a reading and a map in, a motor command
out, once per control period.

Phases (each command is for the 29 motors in Unitree's order, :data:`~glad_rl.deploy.g1_motors.G1_MOTORS`):

- ``wait``: no ``LowState_`` yet; nothing is sent (``deploy_real.py``'s ``wait_for_low_state``).
- ``zero_torque``: kp = kd = 0 until the operator starts (``zero_torque_state`` / ``create_zero_cmd``).
- ``ramp``: from the measured pose to the policy's stand pose in ``ramp_s`` (2 s as ``move_to_default_pos``),
  linear, at the sidecar's PD gains.
- ``stand``: holds the stand pose until the operator hands over (``default_pos_state``).
- ``policy``: :class:`~glad_rl.deploy.PolicyRunner` with the map; targets clamped to the joint limits. The
  policy's command starts at zero and follows the operator's at most ``command_slew`` per second
  (:func:`slew_toward`).
- ``damping``: kp = 0, kd = ``damping_kd`` (8, ``create_damping_cmd``), q = dq = tau = 0. Latched: entered on
  an e-stop, a ``LowState_`` older than ``state_timeout_s``, a map older than ``map_timeout_s`` (in
  ``policy``), a reading that is NaN or out of range, a policy output that is not finite, or any error in
  the step; only a restart leaves it.

``deploy_real.py`` is unitree_rl_gym's ``deploy/deploy_real/deploy_real.py``. The range checks and their
bounds are Unitree's G1 terminations (``unitree_sdk2/include/unitree/robot/g1/common/terminations.hpp``:
tilt 1.0 rad, joint speed 10 rad/s, gyro 6 rad/s, winding 120 C, casing 85 C), plus joint positions
within the table's limits (``joint_margin_rad`` of slack) and a unit quaternion.

The state-age bound (40 ms) is set from the physics, not from a link-loss timeout: with a sustained delay
the shipped stand policy's loop stays stable at 30 ms and oscillates from 40 ms (the ankles pass 10 rad/s
within 3.3 s; ``benchmarks/g1_delay_tolerance.py``, docs/BENCHMARKS.md), so a state older than that is
one the policy cannot act on. It is 20 ``LowState_`` periods, two control periods: a single late sample does
not trip it, and damping drops a free-standing robot, so tighter is not safer. Unitree's examples have no
tighter bound: unitree_rl_gym's ``deploy_real.py`` none, unitree_rl_lab's FSM goes to Passive on
``lowstate->isTimeout()`` (``dds_wrapper`` ``SubscriptionBase``: 1000 ms), a lost link, not a late state.
The map bound (200 ms) allows one missed frame of a 10 Hz LiDAR map.

The command slew (0.5 m/s per s forward and sideways, 1 rad/s per s in yaw) is set from the shipped walking
policy, not from Unitree (its examples pass the sticks straight through): a step from standing to 1.0 m/s
swings an ankle past the 10 rad/s bound in the first second, which would damp the robot mid-stride; at
0.5 m/s per s no trained command (up to 1.5 m/s, yaw rate 0.5 rad/s) passes 9.8 rad/s on plain MuJoCo
(docs/RESULTS.md, "The walking policy through the bridge").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from glad_rl.deploy.g1_motors import G1_MOTORS, MODE_PR, MotorSpec, motor_indices
from glad_rl.deploy.runner import PolicyRunner, RobotState

__all__ = ["SafetyConfig", "G1Reading", "MotorCommand", "G1Controller", "PHASES", "check_reading",
           "check_command_slew", "slew_toward"]

PHASES = ("wait", "zero_torque", "ramp", "stand", "policy", "damping")


@dataclass(frozen=True)
class SafetyConfig:
    """Bounds of the bridge (s, rad, rad/s, C), its damping gain (N m s/rad) and the command's slew limit
    ``command_slew`` (vx m/s per s, vy m/s per s, yaw rate rad/s per s; ``inf`` passes a component
    straight through)."""

    ramp_s: float = 2.0
    state_timeout_s: float = 0.04
    map_timeout_s: float = 0.2
    damping_kd: float = 8.0
    max_tilt_rad: float = 1.0
    max_joint_vel: float = 10.0
    max_gyro: float = 6.0
    max_winding_temp: float = 120.0
    max_casing_temp: float = 85.0
    joint_margin_rad: float = 0.1
    command_slew: tuple[float, float, float] = (0.5, 0.5, 1.0)

    def __post_init__(self):
        for name in ("ramp_s", "state_timeout_s", "map_timeout_s", "max_joint_vel"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        check_command_slew(self.command_slew)
        if not self.damping_kd >= 0:
            raise ValueError(f"damping_kd must be >= 0, got {self.damping_kd}")


@dataclass(frozen=True)
class G1Reading:
    """One ``LowState_`` in motor order (29 motors), with the local time it arrived (s, monotonic).

    Attributes: q (29,) rad, dq (29,) rad/s, quat (4,) pelvis IMU (w, x, y, z), gyro (3,) rad/s pelvis
    axes, temperature (29, 2) C (casing, winding), mode_pr, mode_machine, tick, wireless_remote (40,) bytes.
    """

    q: np.ndarray
    dq: np.ndarray
    quat: np.ndarray
    gyro: np.ndarray
    temperature: np.ndarray
    mode_pr: int
    mode_machine: int
    tick: int
    wireless_remote: bytes
    received_s: float


@dataclass(frozen=True)
class MotorCommand:
    """What to send, per motor (29,): q rad, dq rad/s, kp N m/rad, kd N m s/rad, tau N m; the phase it was
    made in and, in damping, why."""

    q: np.ndarray
    dq: np.ndarray
    kp: np.ndarray
    kd: np.ndarray
    tau: np.ndarray
    phase: str
    reason: str = ""


def check_command_slew(rates) -> None:
    """Raise ValueError unless ``rates`` are three rates > 0 (vx, vy m/s per s, yaw rate rad/s per s)."""
    rates = tuple(rates)
    if len(rates) != 3 or not all(rate > 0 for rate in rates):
        raise ValueError(f"command_slew must be three rates > 0 (vx, vy, yaw rate per s), got {rates}")


def slew_toward(current: np.ndarray, target: np.ndarray, rates, dt: float) -> np.ndarray:
    """``current`` (3,) moved toward ``target`` (3,) by at most ``rates`` (3,) per s times ``dt`` s, each
    component on its own; float32."""
    step = np.asarray(rates, dtype=np.float64) * dt
    current = np.asarray(current, dtype=np.float64)
    return (current + np.clip(np.asarray(target, dtype=np.float64) - current, -step, step)).astype(np.float32)


def check_reading(r: G1Reading, cfg: SafetyConfig, motors: Sequence[MotorSpec] = G1_MOTORS) -> str | None:
    """Why ``r`` cannot be trusted (one line naming the value), or None."""
    for name in ("q", "dq", "quat", "gyro", "temperature"):
        value = np.asarray(getattr(r, name), dtype=np.float64)
        if not np.isfinite(value).all():
            bad = np.flatnonzero(~np.isfinite(value.ravel()))
            return f"reading {name} is not finite at index {bad.tolist()}"
    norm = float(np.linalg.norm(r.quat))
    if abs(norm - 1.0) > 0.05:
        return f"IMU quaternion norm {norm:.3f} is not 1"
    w, x, y, _ = np.asarray(r.quat) / norm
    tilt = math.acos(float(np.clip(1.0 - 2.0 * (x * x + y * y), -1.0, 1.0)))
    if tilt > cfg.max_tilt_rad:
        return f"pelvis tilt {tilt:.2f} rad exceeds {cfg.max_tilt_rad} rad"
    lower = np.array([m.lower for m in motors]) - cfg.joint_margin_rad
    upper = np.array([m.upper for m in motors]) + cfg.joint_margin_rad
    out = np.flatnonzero((r.q < lower) | (r.q > upper))
    if out.size:
        i = int(out[0])
        return (
            f"motor {i} ({motors[i].joint}) at {r.q[i]:.3f} rad is outside [{lower[i]:.3f}, {upper[i]:.3f}]"
        )
    checks = (
        ("joint speed", np.abs(r.dq), cfg.max_joint_vel),
        ("gyro", np.abs(r.gyro), cfg.max_gyro),
        ("casing temperature", r.temperature[:, 0], cfg.max_casing_temp),
        ("winding temperature", r.temperature[:, 1], cfg.max_winding_temp),
    )
    for what, value, bound in checks:
        if (value > bound).any():
            i = int(np.argmax(value))
            return f"{what} {float(value[i]):.2f} at index {i} exceeds {bound}"
    return None


class G1Controller:
    """The per-period control law; see the module docstring for the phases.

    Args:
        runner: the exported policy (its sidecar gives joint order, stand pose, PD gains).
        config: the safety bounds.
        command: (vx m/s, vy m/s, yaw rate rad/s) the operator asks for; the policy gets
            ``applied_command``, which starts at zero in the policy phase and follows it at
            ``config.command_slew``.
        auto_advance: start the ramp and hand over to the policy without an operator (tests, simulation).
        motors: the motor table (Unitree's by default).
    """

    def __init__(
        self,
        runner: PolicyRunner,
        config: SafetyConfig = SafetyConfig(),
        command=(0.0, 0.0, 0.0),
        auto_advance: bool = False,
        motors: Sequence[MotorSpec] = G1_MOTORS,
    ):
        self.runner, self.cfg, self.motors = runner, config, tuple(motors)
        self.command = np.asarray(command, dtype=np.float32)
        self.applied_command = np.zeros(3, np.float32)
        self.auto_advance = auto_advance
        self.joint_to_motor = motor_indices(runner.meta["joint_names"], self.motors)
        n = len(self.motors)
        self.kp, self.kd = (
            self._by_motor(runner.meta["pd_gains"]["kp"]),
            self._by_motor(runner.meta["pd_gains"]["kd"]),
        )
        self.stand = self._by_motor(runner.meta["default_joint_pos"])
        self.lower = np.array([m.lower for m in self.motors])
        self.upper = np.array([m.upper for m in self.motors])
        self.zeros = np.zeros(n)
        self.dt = float(runner.meta["control"]["dt_s"])
        self.ramp_steps = max(1, round(config.ramp_s / self.dt))
        self.phase, self.reason = "wait", ""
        self._advance = False
        self._ramp_from: np.ndarray | None = None
        self._ramp_k = 0
        self.last_state: RobotState | None = None

    def _by_motor(self, by_joint) -> np.ndarray:
        out = np.empty(len(self.motors))
        out[self.joint_to_motor] = np.asarray(by_joint, dtype=np.float64)
        return out

    def advance(self) -> None:
        """The operator's go: zero torque -> ramp, or stand -> policy."""
        self._advance = True

    def estop(self, reason: str = "e-stop") -> None:
        """Enter damping now and stay there."""
        self._damp(reason)

    def _damp(self, reason: str) -> None:
        if self.phase != "damping":
            self.phase, self.reason = "damping", reason

    def _command(self, q, kp, kd) -> MotorCommand:
        return MotorCommand(
            np.asarray(q, dtype=np.float64), self.zeros, kp, kd, self.zeros, self.phase, self.reason
        )

    def step(
        self, now: float, reading: G1Reading | None, height_map=None, map_stamp: float | None = None
    ) -> MotorCommand | None:
        """The command for this period (None: send nothing, no state yet). Never raises: an error is a
        damping reason. ``height_map`` (33, 21, 3) and its ``map_stamp`` (s, same clock as ``now``) are read
        in the policy phase only."""
        try:
            command = self._step(now, reading, height_map, map_stamp)
        except Exception as err:  # noqa: BLE001 - whatever went wrong, the robot is damped, not left as it was
            self._damp(f"error in the control step: {type(err).__name__}: {err}")
            command = None
        if self.phase == "damping":
            return self._command(self.zeros, self.zeros, np.full(len(self.motors), self.cfg.damping_kd))
        return command

    def _step(self, now, reading, height_map, map_stamp) -> MotorCommand | None:
        if self.phase == "damping":
            return None
        if reading is None:
            if self.phase != "wait":
                self._damp("lowstate lost")
            return None
        age = now - reading.received_s
        if age > self.cfg.state_timeout_s:
            self._damp(f"lowstate is {age * 1e3:.0f} ms old (bound {self.cfg.state_timeout_s * 1e3:.0f} ms)")
            return None
        problem = check_reading(reading, self.cfg, self.motors)
        if problem is not None:
            self._damp(problem)
            return None
        go, self._advance = self._advance or self.auto_advance, False
        if self.phase == "wait":
            self.phase = "zero_torque"
        if self.phase == "zero_torque":
            if not go:
                return self._command(self.zeros, self.zeros, self.zeros)
            self.phase, self._ramp_from, self._ramp_k = "ramp", np.asarray(reading.q, np.float64), 0
        if self.phase == "ramp":
            self._ramp_k += 1
            alpha = min(1.0, self._ramp_k / self.ramp_steps)
            command = self._command((1.0 - alpha) * self._ramp_from + alpha * self.stand, self.kp, self.kd)
            if alpha >= 1.0:
                self.phase = "stand"
            return command
        if self.phase == "stand":
            if not go:
                return self._command(self.stand, self.kp, self.kd)
            self.phase = "policy"
            self.runner.reset()
            self.applied_command = np.zeros(3, np.float32)
        return self._policy(now, reading, height_map, map_stamp)

    def _policy(self, now, reading, height_map, map_stamp) -> MotorCommand | None:
        if reading.mode_pr != MODE_PR:
            self._damp(
                f"lowstate mode_pr is {reading.mode_pr}, not PR ({MODE_PR}): ankle/waist readings are "
                "not the policy's joints"
            )
            return None
        if height_map is None or map_stamp is None:
            self._damp("no map")
            return None
        map_age = now - map_stamp
        if map_age > self.cfg.map_timeout_s:
            self._damp(f"map is {map_age * 1e3:.0f} ms old (bound {self.cfg.map_timeout_s * 1e3:.0f} ms)")
            return None
        j = self.joint_to_motor
        state = RobotState(
            base_quat_wxyz=reading.quat / np.linalg.norm(reading.quat),
            base_ang_vel_b=reading.gyro,
            joint_pos=reading.q[j],
            joint_vel=reading.dq[j],
        )
        self.applied_command = slew_toward(self.applied_command, self.command, self.cfg.command_slew, self.dt)
        out = self.runner.step(state, self.applied_command, height_map)
        self.last_state = state
        if not (np.isfinite(out.joint_targets).all() and np.isfinite(out.action).all()):
            self._damp("policy output is not finite")
            return None
        target = np.clip(self._by_motor(out.joint_targets), self.lower, self.upper)
        return self._command(target, self.kp, self.kd)
