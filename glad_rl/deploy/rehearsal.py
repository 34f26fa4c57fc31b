"""Deployment rehearsal: an exported policy drives a plain CPU MuJoCo G1 at 50 Hz, as a robot would run it.

No glad_rl env is involved. Each control period the robot's readings go in (pelvis IMU orientation and
gyro, joint encoders) with a base-frame elevation map sampled from the ground under the robot, and
:class:`~glad_rl.deploy.PolicyRunner` returns PD position targets, which the model's position actuators
track for the sidecar's ``decimation`` physics steps (MuJoCo's own PD, at the sidecar's gains). The
robot starts in the stand pose at rest, facing +x.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from glad_rl.deploy.runner import PolicyRunner, RobotState
from glad_rl.envs.config import TerminationConfig, env_config_from_dict
from glad_rl.envs.robots import g1

__all__ = ["RehearsalResult", "flat_ground_map", "rehearse", "standing_g1"]


@dataclass
class RehearsalResult:
    """``distance_x`` m along +x, ``lateral_y`` m, ``fell`` (pelvis below ``min_height`` or tilted past
    ``max_tilt``) after ``time_s`` s; ``base_xy`` (steps + 1, 2) the pelvis path."""

    distance_x: float
    lateral_y: float
    fell: bool
    time_s: float
    base_xy: np.ndarray


def flat_ground_map(grid_xy: np.ndarray, base_z: float) -> np.ndarray:
    """The (33, 21, 3) base-frame map of flat ground at z = 0: the nominal cell xy ``grid_xy`` (33, 21, 2),
    height minus base z."""
    return np.concatenate([grid_xy, np.full((*grid_xy.shape[:2], 1), -base_z, np.float32)], axis=-1)


def standing_g1(model: mujoco.MjModel) -> mujoco.MjData:
    """A G1 in the stand pose at rest facing +x, feet just touching flat ground (as the env spawns)."""
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    data.qpos[2] += g1.SPAWN_CLEARANCE
    mujoco.mj_forward(model, data)
    return data


def rehearse(onnx_path: str | os.PathLike, command=(1.0, 0.0, 0.0), seconds: float = 5.0,
             min_height: float | None = None, max_tilt: float | None = None) -> RehearsalResult:
    """Run the exported policy at ``onnx_path`` for ``seconds`` on flat ground under ``command``
    (vx m/s, vy m/s, yaw rate rad/s); stops early when the robot falls: pelvis below ``min_height`` m
    or tilted past ``max_tilt`` rad (None: the fall thresholds of the env the policy was trained in,
    ``min_base_height`` and ``max_tilt_rad`` of the sidecar's env config; a version-1 sidecar has none,
    so today's defaults)."""
    runner = PolicyRunner(onnx_path)
    saved = runner.meta.get("env_config")
    fall = TerminationConfig() if saved is None else env_config_from_dict(saved).terminations
    min_height = fall.min_base_height if min_height is None else min_height
    max_tilt = fall.max_tilt_rad if max_tilt is None else max_tilt
    control = runner.meta["control"]
    model = g1.build_model(None, timestep=control["sim_timestep_s"],
                           pd_natural_freq_hz=runner.meta["pd_gains"]["natural_freq_hz"])
    data = standing_g1(model)
    runner.reset()
    steps = int(round(seconds / control["dt_s"]))
    path = [data.qpos[:2].copy()]
    fell = False
    for _ in range(steps):
        state = RobotState(base_quat_wxyz=data.qpos[3:7], base_ang_vel_b=data.qvel[3:6],
                           joint_pos=data.qpos[7:], joint_vel=data.qvel[6:])
        out = runner.step(state, command, flat_ground_map(runner.map_grid_xy, float(data.qpos[2])))
        data.ctrl[:] = out.joint_targets
        mujoco.mj_step(model, data, nstep=int(control["decimation"]))
        path.append(data.qpos[:2].copy())
        w, x, y, _ = data.qpos[3:7]
        up = 1.0 - 2.0 * (x * x + y * y)  # z of the pelvis' z axis in the world
        if data.qpos[2] < min_height or up < math.cos(max_tilt):
            fell = True
            break
    xy = np.array(path)
    return RehearsalResult(float(xy[-1, 0] - xy[0, 0]), float(xy[-1, 1] - xy[0, 1]), fell,
                           (len(path) - 1) * control["dt_s"], xy)
