"""The LiDAR-built map against the true one on the real-world courses, with the robot standing at the start
and then carried along the course at 0.5 m/s (kinematically, legs in the stand pose), so the figures do
not wait for a walking policy.

The base is carried along +x on the lane axis at the stand height above the route: the highest ground up
to ``MAX_CLIMB`` within 0.4 m along x and 0.1 m along y of it (so it bridges gaps, climbs treads and steps
onto the low blocks of the obstacle route, and walks round suitcases and walls). Errors are on the
policy's 33 x 21 cells (z, m): the LiDAR map as the policy reads it (in the base frame the odometry
estimates) against the true map at the true pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import torch

from glad_rl.deploy.lidar import se3
from glad_rl.deploy.lidar.mid360 import Mid360Spec, lidar_scene_model
from glad_rl.deploy.lidar.perception import SimulatedLidar, base_pose
from glad_rl.envs.config import MapConfig
from glad_rl.envs.elevation_map import ElevationMap
from glad_rl.envs.robots import g1

__all__ = ["CarriedRun", "carried_base", "carry_along", "route_height"]

DT = 0.02  # s, the 50 Hz control period
MAX_CLIMB = 0.5  # m: higher ground is walked round


def route_height(grid, x: float, y: float = 0.0) -> float:
    """Ground height (m) the carried base keeps its stand height above at ``(x, y)`` (module docstring)."""
    res = grid.resolution
    i = np.arange(int(np.ceil((x - 0.4 - grid.origin[0]) / res)), int((x + 0.4 - grid.origin[0]) / res) + 1)
    j = np.arange(int(np.ceil((y - 0.1 - grid.origin[1]) / res)), int((y + 0.1 - grid.origin[1]) / res) + 1)
    window = grid.heights[np.clip(i, 0, grid.shape[0] - 1)][:, np.clip(j, 0, grid.shape[1] - 1)]
    return float(window[window <= MAX_CLIMB].max())


def carried_base(course, t: float, stand_s: float = 2.0, speed: float = 0.5) -> tuple[float, float, float]:
    """World position (m) of the carried base at ``t`` s: at the spawn point until ``stand_s``, then along
    +x at ``speed`` m/s, at the stand height above :func:`route_height`."""
    x0, y0 = course.spawn_pose[:2]
    x = x0 + speed * max(0.0, t - stand_s)
    return x, y0, g1.STAND_BASE_HEIGHT + route_height(course.grid, x, y0)


@dataclass
class CarriedRun:
    """Per control step: ``time`` (s), ``base_x`` (m, true), ``rmse`` (m, valid cells), ``holes`` (fraction
    of cells before filling), ``off`` (fraction of valid cells more than 10 cm off), ``drift`` (m) and
    ``tilt`` / ``yaw`` (deg): the odometry's sensor position error and its rotation error (the angle off
    vertical of its z axis; the heading); ``snapshots``: {label: (true map, LiDAR map)} (L, W, 3)."""

    time: np.ndarray
    base_x: np.ndarray
    rmse: np.ndarray
    holes: np.ndarray
    off: np.ndarray
    drift: np.ndarray
    tilt: np.ndarray
    yaw: np.ndarray
    snapshots: dict = field(default_factory=dict)

    def pooled(self, moving: bool) -> dict:
        """Hole fraction, RMSE and share of cells > 10 cm off over the standing (``moving=False``) or the
        carried steps, and the largest drift."""
        pick = (self.base_x > self.base_x[0] + 1e-9) if moving else (self.base_x <= self.base_x[0] + 1e-9)
        w = (1.0 - self.holes[pick])
        rmse = float(np.sqrt(np.nansum(self.rmse[pick] ** 2 * w) / w.sum()))
        return {"holes": float(self.holes[pick].mean()), "rmse": rmse,
                "off": float(np.nansum(self.off[pick] * w) / w.sum()),
                "max_drift": float(self.drift[pick].max()), "max_tilt_deg": float(self.tilt[pick].max()),
                "max_yaw_deg": float(np.abs(self.yaw[pick]).max())}


def carry_along(course, stand_s: float = 2.0, speed: float = 0.5, odometry: str = "given",
                mixed_pixels: bool = False, seed: int = 0, spec: Mid360Spec | None = None,
                snapshot_t: dict | None = None) -> CarriedRun:
    """Stand ``stand_s`` s at ``course``'s spawn point, then carry the base to its finish line at ``speed``
    m/s; ``snapshot_t`` {label: time (s)} keeps the maps of the step at each time."""
    model, mask = lidar_scene_model(course.grid)
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    x0 = course.spawn_pose[0]
    lidar = SimulatedLidar(model, mask, odometry=odometry, mixed_pixels=mixed_pixels, seed=seed, spec=spec)
    truth = ElevationMap(MapConfig(), course.grid, torch.device("cpu"))
    steps = int(round((stand_s + (course.finish_x - x0) / speed) / DT))
    rows, snapshots, pending = [], {}, dict(snapshot_t or {})
    for k in range(1, steps + 1):
        t = k * DT
        data.qpos[:3] = carried_base(course, t, stand_s, speed)
        x = data.qpos[0]
        lidar_map = lidar.step(data, t, DT)
        pose = base_pose(data)
        t_sb = np.linalg.inv(lidar.true_sensor_poses[-1]) @ pose
        true_map = truth(torch.tensor(pose[None, :3, 3], dtype=torch.float32),
                         torch.tensor([se3.yaw_of(pose)], dtype=torch.float32))[0].numpy()
        valid = np.isfinite(lidar_map[..., 2])
        err = lidar_map[..., 2][valid] - true_map[..., 2][valid]
        est, true = lidar.pipeline.sensor_poses[-1], lidar.true_sensor_poses[-1]
        tilt = np.degrees(np.arccos(np.clip(est[:3, 2] @ true[:3, 2], -1.0, 1.0)))
        yaw = np.degrees(np.angle(np.exp(1j * (se3.yaw_of(est @ t_sb) - se3.yaw_of(true @ t_sb)))))
        rows.append((t, x, np.sqrt(np.mean(err**2)) if err.size else np.nan, 1.0 - valid.mean(),
                     np.mean(np.abs(err) > 0.1) if err.size else np.nan,
                     np.linalg.norm(est[:3, 3] - true[:3, 3]), tilt, yaw))
        for label, at in list(pending.items()):
            if t >= at - 1e-9:
                snapshots[label] = (true_map, lidar_map)
                del pending[label]
    cols = np.array(rows).T
    return CarriedRun(*cols, snapshots=snapshots)
