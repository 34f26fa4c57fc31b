"""Deployment rehearsal: an exported policy drives a plain CPU MuJoCo G1 at 50 Hz, as a robot would run it.

No glad_rl env is involved. Each control period the robot's readings go in (pelvis IMU orientation and
gyro, joint encoders) with a base-frame elevation map, and :class:`~glad_rl.deploy.PolicyRunner` returns
PD position targets, which the model's position actuators track for the sidecar's ``decimation`` physics
steps (MuJoCo's own PD, at the sidecar's gains). The robot starts in the stand pose at rest, facing +x.

The map (``perception``): ``"truth"`` samples the ground under the robot as the env does; ``"lidar"``
is built by the deployment's perception, simulated: a Mid-360 on the robot's head scanning the scene,
odometry (the true pose or KISS-ICP), the elevation mapper, holes filled by the runner
(:mod:`glad_rl.deploy.lidar`). Everything else is the same.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from glad_rl.deploy.g1_safety import check_command_slew, slew_toward
from glad_rl.deploy.runner import PolicyRunner, RobotState
from glad_rl.envs.config import MapConfig, TerminationConfig, env_config_from_dict
from glad_rl.envs.elevation_map import ElevationMap
from glad_rl.envs.robots import g1
from glad_rl.envs.rotations import yaw_from_quat

__all__ = ["PERCEPTION", "RehearsalResult", "flat_ground_map", "rehearse", "standing_g1"]

#: Where the rehearsal's map comes from (:func:`rehearse`'s ``perception``).
PERCEPTION = ("truth", "lidar")


@dataclass
class RehearsalResult:
    """``distance_x`` m along +x, ``lateral_y`` m, ``fell`` (pelvis below ``min_height`` or tilted past
    ``max_tilt``) after ``time_s`` s; ``base_xy`` (steps + 1, 2) the pelvis path; ``hole_fraction``
    (steps,) the share of the policy's map cells that were holes before filling, each step;
    ``joint_speed`` (steps, joints) |dq| rad/s at the end of each period, joints in ``joint_names`` order
    (the sidecar's); ``dt`` s the control period."""

    distance_x: float
    lateral_y: float
    fell: bool
    time_s: float
    base_xy: np.ndarray
    hole_fraction: np.ndarray
    joint_speed: np.ndarray
    joint_names: tuple[str, ...]
    dt: float


def flat_ground_map(grid_xy: np.ndarray, base_z: float) -> np.ndarray:
    """The (33, 21, 3) base-frame map of flat ground at z = 0: the nominal cell xy ``grid_xy`` (33, 21, 2),
    height minus base z."""
    return np.concatenate([grid_xy, np.full((*grid_xy.shape[:2], 1), -base_z, np.float32)], axis=-1)


def standing_g1(model: mujoco.MjModel, xy=(0.0, 0.0), ground_z: float = 0.0) -> mujoco.MjData:
    """A G1 in the stand pose at rest facing +x at world ``xy`` (m), feet just touching ground at height
    ``ground_z`` (m) there (as the env spawns)."""
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    data.qpos[:2] = xy
    data.qpos[2] += ground_z + g1.SPAWN_CLEARANCE
    mujoco.mj_forward(model, data)
    return data


def _ground(terrain, xy: np.ndarray) -> float:
    """Terrain height (m) at world ``xy`` (flat ground: 0)."""
    return 0.0 if terrain is None else float(terrain.sample(torch.tensor(xy[None], dtype=torch.float64))[0])


def _truth_map(truth: ElevationMap, data: mujoco.MjData) -> np.ndarray:
    """The env's map of the true ground for the base in ``data`` (its free joint's pose)."""
    quat = torch.tensor(data.qpos[None, 3:7], dtype=torch.float32)
    base = torch.tensor(data.qpos[None, :3], dtype=torch.float32)
    return truth(base, yaw_from_quat(quat))[0].numpy()


def rehearse(onnx_path: str | os.PathLike, command=(1.0, 0.0, 0.0), seconds: float = 5.0,
             min_height: float | None = None, max_tilt: float | None = None, terrain=None,
             spawn_xy=(0.0, 0.0), perception: str = "truth", lidar: dict | None = None,
             command_slew=None) -> RehearsalResult:
    """Run the exported policy at ``onnx_path`` for ``seconds`` under ``command`` (vx m/s, vy m/s, yaw
    rate rad/s) on ``terrain`` (None: flat ground; a ``HeightGrid``), spawned at world ``spawn_xy`` (m) on
    the ground there; stops early when the robot falls: pelvis below ``min_height`` m (above the terrain
    under it) or tilted past ``max_tilt`` rad (None: the fall thresholds of the env the policy was trained
    in, ``min_base_height`` and ``max_tilt_rad`` of the sidecar's env config; a version-1 sidecar has none,
    so today's defaults).

    ``perception`` (:data:`PERCEPTION`): ``"truth"``, or ``"lidar"``, set up by ``lidar``, keyword
    arguments of :class:`~glad_rl.deploy.lidar.perception.SimulatedLidar` (``odometry``: ``"given"``, the
    true pose, or ``"kiss"``; ``mixed_pixels``; ``noise``; ``seed``; ``spec``; ``mapping``).

    ``command_slew`` (vx, vy m/s per s, yaw rate rad/s per s): the policy's command starts at zero and
    follows ``command`` at these rates, as the G1 bridge applies it (``SafetyConfig.command_slew``); None:
    ``command`` from the first period."""
    if perception not in PERCEPTION:
        raise ValueError(f"unknown perception {perception!r}; choose one of {PERCEPTION}")
    if command_slew is not None:
        check_command_slew(command_slew)
    runner = PolicyRunner(onnx_path)
    saved = runner.meta.get("env_config")
    env_cfg = None if saved is None else env_config_from_dict(saved)
    fall = TerminationConfig() if env_cfg is None else env_cfg.terminations
    min_height = fall.min_base_height if min_height is None else min_height
    max_tilt = fall.max_tilt_rad if max_tilt is None else max_tilt
    control = runner.meta["control"]
    physics = {"timestep": control["sim_timestep_s"],
                "pd_natural_freq_hz": runner.meta["pd_gains"]["natural_freq_hz"]}
    if perception == "lidar":
        from glad_rl.deploy.lidar.mid360 import lidar_scene_model
        from glad_rl.deploy.lidar.perception import SimulatedLidar

        model, geomgroup = lidar_scene_model(terrain, **physics)
    else:
        model = g1.build_model(terrain, **physics)
    data = standing_g1(model, spawn_xy, _ground(terrain, np.asarray(spawn_xy, dtype=np.float64)))
    runner.reset()
    map_cfg = MapConfig() if env_cfg is None else env_cfg.map
    if perception == "lidar":
        sensor = SimulatedLidar(model, geomgroup, map_config=map_cfg, **(lidar or {}))
    elif terrain is not None:
        truth = ElevationMap(map_cfg, terrain, torch.device("cpu"))
    steps = int(round(seconds / control["dt_s"]))
    path = [data.qpos[:2].copy()]
    holes, speeds = [], []
    fell = False
    target = np.asarray(command, dtype=np.float32)
    applied = target if command_slew is None else np.zeros(3, np.float32)
    for k in range(steps):
        state = RobotState(base_quat_wxyz=data.qpos[3:7], base_ang_vel_b=data.qvel[3:6],
                           joint_pos=data.qpos[7:], joint_vel=data.qvel[6:])
        if perception == "lidar":
            height_map = sensor.step(data, (k + 1) * control["dt_s"], control["dt_s"])
        elif terrain is None:
            height_map = flat_ground_map(runner.map_grid_xy, float(data.qpos[2]))
        else:
            height_map = _truth_map(truth, data)
        holes.append(float(np.mean(~np.isfinite(height_map[..., 2]))))
        if command_slew is not None:
            applied = slew_toward(applied, target, command_slew, control["dt_s"])
        out = runner.step(state, applied, height_map)
        data.ctrl[:] = out.joint_targets
        mujoco.mj_step(model, data, nstep=int(control["decimation"]))
        path.append(data.qpos[:2].copy())
        speeds.append(np.abs(data.qvel[6:]))
        w, x, y, _ = data.qpos[3:7]
        up = 1.0 - 2.0 * (x * x + y * y)  # z of the pelvis' z axis in the world
        if data.qpos[2] - _ground(terrain, data.qpos[:2]) < min_height or up < math.cos(max_tilt):
            fell = True
            break
    xy = np.array(path)
    return RehearsalResult(float(xy[-1, 0] - xy[0, 0]), float(xy[-1, 1] - xy[0, 1]), fell,
                           (len(path) - 1) * control["dt_s"], xy, np.array(holes), np.array(speeds),
                           tuple(runner.meta["joint_names"]), float(control["dt_s"]))
