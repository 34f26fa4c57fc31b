"""Robot-centric elevation mapping in the role of Miki et al. 2022 (and Fankhauser et al. 2014 / 2018 on
which it builds): a grid of height + variance per cell, fused point by point with a Kalman update, gated
against outliers, moved with the robot; cells never seen are holes.

References: P. Fankhauser, M. Bloesch, C. Gehring, M. Hutter, R. Siegwart, "Robot-centric elevation
mapping with uncertainty estimates", CLAWAR 2014 (and Fankhauser et al., "Probabilistic terrain mapping
for mobile robots with uncertain localization", RA-L 2018), whose reference implementation is ANYbotics'
``elevation_mapping`` (``ElevationMap::add``, ``LaserSensorProcessor::computeVariances``); T. Miki et al.,
"Elevation Mapping for Locomotion and Navigation using GPU", IROS 2022, implemented in
``elevation_mapping_cupy`` (``kernels/custom_kernels.py``: ``add_points_kernel``, ``average_map_kernel``).

Per point p (map frame, z up) from a sensor at s, range d = |p - s|, unit beam u = (p - s) / d:

- measurement variance (first-order error propagation of the sensor's noise onto height, Fankhauser
  2014's law): ``sigma_p^2 = sigma_r^2 u_z^2 + (d sigma_theta)^2 (1 - u_z^2)``, range precision sigma_r
  along the beam, angular precision sigma_theta across it;
- several heights in one cell from one scan (a wall, an edge): points lower than the cell's highest by
  more than ``multi_height_sigmas * sqrt(2) * sigma_p`` are ignored (Fankhauser's rule: "ignore point if
  measurement is from the same point cloud and lower than the elevation"), so an edge cell takes its top;
- gate (Mahalanobis distance of the innovation): an outlier if
  ``|p_z - h| > gate_sigmas * sqrt(sigma_h^2 + sigma_p^2)``; each outlier adds ``outlier_variance`` to the
  cell (Miki's ``outlier_variance``, Fankhauser's ``multiHeightNoise``), so a cell whose ground changed
  lets the new height in after a few scans. (Fankhauser divides by the cell's sigma alone, Miki compares
  with its variance; we gate the innovation, the Kalman filter's own test.)
- Kalman update of the inliers (Fankhauser 2014; Miki 2022):
  ``h+ = (sigma_p^2 h- + sigma_h^2 p_z) / (sigma_p^2 + sigma_h^2)``,
  ``sigma_h+^2 = sigma_h^2 sigma_p^2 / (sigma_h^2 + sigma_p^2)``, applied to all of a scan's inliers of a
  cell at once in information form (``1/sigma+^2 = 1/sigma^2 + sum 1/sigma_p^2``), which equals the
  updates one after the other; an unseen cell takes the inliers' weighted mean;
- process noise: every valid cell's variance grows by ``process_noise`` per second (Miki's
  ``time_variance``); a cell whose variance passes ``max_variance`` is a hole again (Miki's reset);
- initialisation (:meth:`ElevationMapper.initialize`, Miki's ``use_initializer_at_start``): a square of
  ``initialize_size_m`` (their ``initialize_tf_grid_size``, 0.5 m) around support points (the feet), at
  their height, so the ground under a robot that has not moved yet, which a head-mounted LiDAR never
  sees, is not all holes.

Left out: visibility clean-up by ray tracing, drift compensation, traversability (not needed for the
policy's map, which is heights only).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from glad_rl.deploy.lidar import se3
from glad_rl.envs.config import MapConfig
from glad_rl.envs.elevation_map import ElevationMap

__all__ = ["ElevationMapper", "MappingConfig"]


@dataclass(frozen=True)
class MappingConfig:
    """The mapper's grid and filter settings (ours unless cited in the module docstring).

    ``length_m`` x ``length_m`` at ``resolution_m`` (default 4 m x 4 m at 2.5 cm, 160 x 160 cells): larger
    than the policy's 1.6 m x 1.0 m, so the ground the robot walked over, and the ground it saw ahead
    before it came under the sensor's 0.8 m blind zone, stays in the map.
    """

    length_m: float = 4.0
    resolution_m: float = 0.025
    range_sigma_m: float = 0.02  # Mid-360: <= 2 cm (1 sigma) at 10 m
    angular_sigma_deg: float = 0.15  # Mid-360: < 0.15 deg (1 sigma)
    gate_sigmas: float = 3.0
    multi_height_sigmas: float = 4.0
    outlier_variance: float = 0.01  # m^2, Miki's default
    process_noise: float = 1e-4  # m^2 / s
    max_variance: float = 0.09  # m^2
    max_height_above_sensor_m: float = 1.0  # Miki's max_height_range: ceilings are dropped
    max_pose_jump_m: float = 0.3  # between two fused scans: more is an odometry failure
    initialize_size_m: float = 0.5  # Miki's initialize_tf_grid_size
    initialize_variance: float = 0.01  # m^2

    def __post_init__(self):
        cells = self.length_m / self.resolution_m
        if not (self.resolution_m > 0 and cells >= 2 and abs(cells - round(cells)) < 1e-6):
            raise ValueError(f"length_m {self.length_m!r} must be a whole number (>= 2) of resolution_m "
                             f"{self.resolution_m!r} cells")


class ElevationMapper:
    """The map: ``height`` (n, n) m (NaN at holes), ``variance`` (n, n) m^2 at each cell's last update
    ``updated`` (n, n) s (process noise is added when a cell is next touched), ``valid`` (n, n) bool, in the
    odometry (map) frame, z up. Cell (i, j) is centred at map xy ``(origin_index + (i, j)) * resolution``
    (x along i); the grid re-centres on the sensor, in whole cells, on every :meth:`fuse`.

    It is a ``terrain`` for :class:`glad_rl.envs.elevation_map.ElevationMap` (:meth:`sample`), which is
    how :meth:`policy_map` gives the policy's 33 x 21 map exactly as the env samples its ground truth.
    """

    def __init__(self, config: MappingConfig | None = None):
        self.config = config = config or MappingConfig()
        n = int(round(config.length_m / config.resolution_m))
        self.n = n
        self.height = np.full((n, n), np.nan)
        self.variance = np.full((n, n), np.inf)
        self.valid = np.zeros((n, n), bool)
        self.updated = np.zeros((n, n))
        self.origin_index = np.array([-(n // 2), -(n // 2)])
        self.stamp: float | None = None
        self._last_position: np.ndarray | None = None
        self._policy_sampler: ElevationMap | None = None

    # -- fusing --------------------------------------------------------------------------------------
    def fuse(self, points_s, t_map_sensor, stamp: float) -> int:
        """Fuse one scan: ``points_s`` (N, 3) m in the sensor frame, measured at ``stamp`` s from the
        sensor pose ``t_map_sensor`` (4, 4). Returns the number of points fused (an empty scan is legal:
        the map only ages). Raises ValueError on a bad shape, a NaN or inf point, a non-rigid pose, a
        stamp before the last one, or a pose more than ``max_pose_jump_m`` from the last scan's."""
        cfg = self.config
        points = np.asarray(points_s, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise ValueError(f"points must be (N, 3) in the sensor frame, got shape {points.shape}")
        if not np.isfinite(points).all():
            bad = ~np.isfinite(points).all(1)
            raise ValueError(f"{int(bad.sum())} of {len(points)} points are NaN or inf (first at row "
                             f"{int(np.argmax(bad))}); drop no-return points before fusing")
        pose = se3.check_pose("t_map_sensor", t_map_sensor)
        stamp = float(stamp)
        if not math.isfinite(stamp) or (self.stamp is not None and stamp < self.stamp):
            raise ValueError(f"stamp {stamp!r} s must be finite and not before the last scan's "
                             f"{self.stamp!r} s")
        sensor = pose[:3, 3]
        if self._last_position is not None:
            jump = float(np.linalg.norm(sensor - self._last_position))
            if jump > cfg.max_pose_jump_m:
                raise ValueError(f"the sensor pose jumped {jump:.3f} m since the last scan (>"
                                 f" {cfg.max_pose_jump_m} m): odometry failed; start a new map")
        self.stamp, self._last_position = stamp, sensor.copy()
        self._recentre(sensor[:2])

        p = se3.transform(pose, points)
        rng = np.sqrt(np.einsum("ij,ij->i", points, points))
        cell = np.rint(p[:, :2] / cfg.resolution_m).astype(np.int64) - self.origin_index
        keep = ((rng > 0) & (p[:, 2] - sensor[2] <= cfg.max_height_above_sensor_m)
                & (cell.min(1) >= 0) & (cell.max(1) < self.n))
        p, rng, cell = p[keep], rng[keep], cell[keep]
        if not len(p):
            return 0
        uz2 = ((p[:, 2] - sensor[2]) / rng) ** 2
        var_p = cfg.range_sigma_m**2 * uz2 + (rng * math.radians(cfg.angular_sigma_deg)) ** 2 * (1.0 - uz2)
        z = p[:, 2]
        cells, k = np.unique(cell[:, 0] * self.n + cell[:, 1], return_inverse=True)  # k: point -> cell
        top = np.full(len(cells), -np.inf)
        np.maximum.at(top, k, z)
        same_scan = z >= top[k] - cfg.multi_height_sigmas * np.sqrt(2.0 * var_p)

        h, var, valid, updated = (a.reshape(-1)[cells] for a in (self.height, self.variance, self.valid,
                                                                  self.updated))
        var = np.where(valid, var + cfg.process_noise * (stamp - updated), np.inf)
        gate = cfg.gate_sigmas * np.sqrt(np.where(valid[k], var[k], 0.0) + var_p)
        inlier = same_scan & (~valid[k] | (np.abs(z - np.nan_to_num(h)[k]) <= gate))
        var = var + cfg.outlier_variance * np.bincount(k[same_scan & ~inlier], minlength=len(cells))

        info = np.bincount(k[inlier], 1.0 / var_p[inlier], minlength=len(cells))  # sum of 1 / sigma_p^2
        weighted = np.bincount(k[inlier], z[inlier] / var_p[inlier], minlength=len(cells))
        prior_info = np.where(valid, 1.0 / var, 0.0)
        seen = info > 0
        new_var = 1.0 / np.where(seen, prior_info + info, 1.0)
        h = np.where(seen, new_var * (prior_info * np.nan_to_num(h) + weighted), h)
        var = np.where(seen, new_var, var)
        valid = (valid | seen) & (var <= cfg.max_variance)
        self.height.reshape(-1)[cells] = np.where(valid, h, np.nan)
        self.variance.reshape(-1)[cells] = np.where(valid, var, np.inf)
        self.valid.reshape(-1)[cells] = valid
        self.updated.reshape(-1)[cells] = stamp
        return int(inlier.sum())

    def initialize(self, support_map) -> None:
        """Fill the holes of the ``initialize_size_m`` square around support points ``support_map`` (K, 3)
        (map frame; the feet soles) with their mean height, at ``initialize_variance``."""
        support = np.asarray(support_map, dtype=np.float64).reshape(-1, 3)
        if not len(support) or not np.isfinite(support).all():
            raise ValueError(f"support points must be finite (K >= 1, 3) map-frame points, got "
                             f"{support.tolist()}")
        self._recentre(support[:, :2].mean(0))
        half = self.config.initialize_size_m / 2
        square = (np.abs(self.cell_centres() - support[:, :2].mean(0)) <= half + 1e-9).all(-1) & ~self.valid
        self.height[square], self.variance[square] = support[:, 2].mean(), self.config.initialize_variance
        self.valid[square], self.updated[square] = True, self.stamp or 0.0

    def _recentre(self, xy: np.ndarray) -> None:
        """Move the grid (whole cells) so that map xy ``xy`` is in its centre cell; cells that scroll in are
        holes."""
        new = np.rint(xy / self.config.resolution_m).astype(np.int64) - self.n // 2
        shift = self.origin_index - new
        if not shift.any():
            return
        for name, empty in (("height", np.nan), ("variance", np.inf), ("valid", False), ("updated", 0.0)):
            old = getattr(self, name)
            out = np.full_like(old, empty)
            src = [slice(max(0, -s), self.n - max(0, s)) for s in shift]
            dst = [slice(max(0, s), self.n - max(0, -s)) for s in shift]
            out[dst[0], dst[1]] = old[src[0], src[1]]
            setattr(self, name, out)
        self.origin_index = new

    # -- reading ------------------------------------------------------------------------------------
    def sample(self, xy: torch.Tensor) -> torch.Tensor:
        """Heights (...) at map-frame points ``xy`` (..., 2): the nearest cell's (grid_map's default
        nearest-neighbour lookup), NaN at holes and outside the grid; ``xy``'s dtype and device."""
        cell = np.rint(xy.detach().cpu().double().numpy() / self.config.resolution_m).astype(np.int64)
        cell -= self.origin_index
        inside = ((cell >= 0) & (cell < self.n)).all(-1)
        clipped = np.clip(cell, 0, self.n - 1)
        z = np.where(inside, self.height[clipped[..., 0], clipped[..., 1]], np.nan)
        return torch.as_tensor(z, dtype=xy.dtype, device=xy.device)

    def policy_map(self, t_map_base, map_config: MapConfig | None = None) -> np.ndarray:
        """The policy's map (L, W, 3) float32 for the base pose ``t_map_base`` (4, 4), sampled by the env's
        own :class:`~glad_rl.envs.elevation_map.ElevationMap` (yaw-aligned base frame: nominal cell xy,
        z = height - base z; x forward along L, y left along W, cell (0, 0) rear right); z is NaN at
        holes (fill them with ``glad_rl.modules.fill_map_holes`` before inference)."""
        pose = se3.check_pose("t_map_base", t_map_base)
        map_config = map_config or MapConfig()
        sampler = self._policy_sampler
        if sampler is None or sampler.cfg != map_config:
            sampler = self._policy_sampler = ElevationMap(map_config, self, torch.device("cpu"))
        base = torch.from_numpy(pose[None, :3, 3].astype(np.float32))
        yaw = torch.from_numpy(np.array([se3.yaw_of(pose)], np.float32))
        return sampler(base, yaw)[0].numpy()

    def cell_centres(self) -> np.ndarray:
        """(n, n, 2) map xy (m) of the cell centres."""
        k = np.arange(self.n)
        i, j = np.meshgrid(k + self.origin_index[0], k + self.origin_index[1], indexing="ij")
        return np.stack([i, j], -1) * self.config.resolution_m
