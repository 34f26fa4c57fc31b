"""A simulated Livox Mid-360 on the G1's head: MuJoCo's batched ray casts, Livox's spec, a non-repetitive
scan pattern, and a switchable mixed-pixel model.

**Mount** (:data:`MOUNT_XYZ`, :data:`MOUNT_RPY`): Unitree's ``unitree_ros``
``robots/g1_description/g1_29dof_rev_1_0.urdf`` (commit 7c40519, "fix g1 mid360_joint transform"), the
file Menagerie's G1 derives from: fixed joint ``mid360_joint`` from ``torso_link`` to ``mid360_link``,
``xyz = (0.0002835, 0.00003, 0.428434)``, ``rpy = (pi, 0.05112069379091391, 0)``: upside down (roll pi)
and pitched 2.9 deg, so its -7..52 deg field of view looks from 7 deg above the horizon to 52 deg below.
Standing, the sensor is 1.23 m up and never sees the ground within about 0.8 m ahead (1.2 m behind).

**Spec** (:class:`Mid360Spec`, Livox, https://www.livoxtech.com/mid-360/specs): 360 deg x (-7 .. 52 deg)
field of view, 200,000 points/s (first return), 10 Hz frames, 0.1 m blind zone, 40 m range at 10 %
reflectivity, range precision (1 sigma) <= 3 cm at 0.2 m and <= 2 cm at 10 m (interpolated linearly,
constant outside), angular precision (1 sigma) < 0.15 deg. The sheet gives no beam divergence; we take
0.28 deg, the larger axis Livox gives for its Avia / Mid-70 / HAP (an assumption).

**Scan pattern** (:meth:`Mid360.pattern`): Livox publishes the Mid-360's measured pattern only as a table
(``livox_laser_simulation``, ``scan_mode/mid360.csv``); this is a documented approximation of its shape,
not that table. Four beams 90 deg apart spin about the sensor's z axis at ``spin_hz`` while each nods
sinusoidally over the vertical field of view at ``nod_hz``, with ``nod_hz / spin_hz`` irrational (a
golden-ratio multiple): wavy lines that never retrace, so each frame falls between the last ones and
coverage grows with integration time, as Livox's non-repetitive patterns do. Not a uniform grid.

**Rays**: ``mujoco.mj_multiRay`` from the sensor origin against the geoms of ``geomgroup`` only (default
:data:`~glad_rl.envs.robots.g1.RAY_GROUP`, the ``ray_blocks`` that :func:`lidar_scene_model` adds), never
the robot (Menagerie puts its geoms in groups 2-4): rays pass through the body, so it occludes nothing.
Angular noise tilts the cast ray, the reported direction stays the pattern's; range noise is added along
it; returns outside [min_range, max_range] and misses are dropped.

**Mixed pixels** (``mixed_pixels=True``): each beam is cast as its centre ray plus four rays on the edge of
its divergence cone (up, down, left, right). Where one of those hits more than ``mixed_pixel_plane_m``
off the plane through the centre hit (the surface normal MuJoCo returns), the beam straddles a depth
discontinuity and returns the mean of the five ranges: a range between the two surfaces, a point in the
air at the edge. Anywhere else (on any single plane) the return is the centre ray's, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from glad_rl.deploy.lidar import se3
from glad_rl.envs.robots import g1

__all__ = ["MOUNT_BODY", "MOUNT_RPY", "MOUNT_XYZ", "LidarPacket", "Mid360", "Mid360Spec", "lidar_scene_model",
           "sensor_pose"]

MOUNT_BODY = g1.TORSO_BODY
MOUNT_XYZ = (0.0002835, 0.00003, 0.428434)
MOUNT_RPY = (math.pi, 0.05112069379091391, 0.0)
_GOLDEN = (1.0 + math.sqrt(5.0)) / 2.0


@dataclass(frozen=True)
class Mid360Spec:
    """Livox Mid-360 figures (module docstring) and the pattern's parameters (ours)."""

    point_rate_hz: float = 200_000.0
    frame_rate_hz: float = 10.0
    elevation_deg: tuple[float, float] = (-7.0, 52.0)
    min_range_m: float = 0.1
    max_range_m: float = 40.0
    range_sigma_m: tuple[tuple[float, float], ...] = ((0.2, 0.03), (10.0, 0.02))  # (range m, sigma m)
    angular_sigma_deg: float = 0.15
    beam_divergence_deg: float = 0.28
    mixed_pixel_plane_m: float = 0.01
    beams: int = 4
    spin_hz: float = 10.0
    nod_hz: float = 10.0 * 15.0 * _GOLDEN

    def range_sigma(self, r: np.ndarray) -> np.ndarray:
        """Range noise sigma (m) at ranges ``r`` (m)."""
        at, sigma = zip(*self.range_sigma_m, strict=True)
        return np.interp(r, at, sigma)


@dataclass(frozen=True)
class LidarPacket:
    """One stretch of scan: ``points`` (N, 3) m in the sensor frame (``mid360_link``: x forward, z up as
    mounted), all measured at ``stamp`` s from one sensor pose."""

    points: np.ndarray
    stamp: float


def sensor_pose(model: mujoco.MjModel, data: mujoco.MjData) -> np.ndarray:
    """(4, 4) world pose of ``mid360_link`` from ``data``'s body poses (run ``mj_kinematics`` first)."""
    body = model.body(MOUNT_BODY).id
    torso = se3.pose(data.xmat[body].reshape(3, 3), data.xpos[body])
    return torso @ se3.pose(se3.rpy_matrix(*MOUNT_RPY), MOUNT_XYZ)


def lidar_scene_model(grid=None, **build_kwargs) -> tuple[mujoco.MjModel, np.ndarray]:
    """The G1 on ``grid`` (a ``HeightGrid``, or None for the plane) for a LiDAR: the physics exactly
    ``g1.build_model(grid, **build_kwargs)``'s, plus ``grid.blocks()`` as non-colliding ray geoms; returns
    (model, the geomgroup mask a :class:`Mid360` on it casts against)."""
    mask = np.zeros(6, np.uint8)
    if grid is None:
        mask[0] = 1  # the terrain plane
        return g1.build_model(None, **build_kwargs), mask
    mask[g1.RAY_GROUP] = 1
    return g1.build_model(grid, ray_blocks=grid.blocks(), **build_kwargs), mask


class Mid360:
    """The sensor on ``model``'s ``torso_link`` (:func:`sensor_pose`).

    Args:
        model: the MuJoCo model it scans (its terrain geoms in ``geomgroup``).
        geomgroup: (6,) uint8 mask of the geom groups rays may hit (:func:`lidar_scene_model` gives it).
        spec: sensor figures and pattern.
        mixed_pixels: the mixed-pixel model on (module docstring).
        noise: range and angular noise on (off: exact ranges, for known-answer tests).
        seed: the noise generator's seed (``numpy.random.default_rng``).
    """

    def __init__(self, model: mujoco.MjModel, geomgroup: np.ndarray, spec: Mid360Spec | None = None,
                 mixed_pixels: bool = False, noise: bool = True, seed: int = 0):
        geomgroup = np.asarray(geomgroup, dtype=np.uint8)
        if geomgroup.shape != (6,):
            raise ValueError(f"geomgroup must be a (6,) mask of MuJoCo geom groups, got shape "
                             f"{geomgroup.shape}")
        self.model, self.geomgroup, self.spec = model, geomgroup, spec or Mid360Spec()
        self.mixed_pixels, self.noise = mixed_pixels, noise
        self.rng = np.random.default_rng(seed)
        self._sample = 0  # pattern index of the next point

    def pattern(self, first: int, count: int) -> np.ndarray:
        """(count, 3) unit directions (sensor frame) of pattern samples ``first .. first + count - 1``."""
        s = self.spec
        k = np.arange(first, first + count)
        t = k / s.point_rate_hz
        beam = (k % s.beams) / s.beams
        azimuth = 2.0 * math.pi * (s.spin_hz * t + beam)
        lo, hi = np.radians(s.elevation_deg)
        elevation = (lo + hi) / 2 + (hi - lo) / 2 * np.sin(2.0 * math.pi * (s.nod_hz * t + beam))
        ce = np.cos(elevation)
        return np.stack([ce * np.cos(azimuth), ce * np.sin(azimuth), np.sin(elevation)], axis=1)

    def scan(self, data: mujoco.MjData, stamp: float, duration: float) -> LidarPacket:
        """The next ``duration`` s of pattern (``point_rate_hz * duration`` beams) from the sensor's pose in
        ``data`` now, returned as one packet stamped ``stamp``."""
        count = int(round(self.spec.point_rate_hz * duration))
        directions = self.pattern(self._sample, count)
        self._sample += count
        ranges, _, _ = self.measure(data, directions)
        keep = np.isfinite(ranges)
        return LidarPacket(directions[keep] * ranges[keep, None], float(stamp))

    def measure(self, data: mujoco.MjData, directions: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Beams along ``directions`` (N, 3) (sensor frame) from the pose in ``data``: (ranges (N,) m, NaN
        where there is no return; geom id hit by the centre ray (N,), -1 for none; mixed (N,) bool, the
        beams that returned a mixed range)."""
        s, n = self.spec, len(directions)
        t_ws = sensor_pose(self.model, data)
        rot = t_ws[:3, :3]
        cast = directions
        if self.noise:
            cast = _tilt(directions, self.rng.normal(0.0, math.radians(s.angular_sigma_deg), (n, 2)))
        rays = [cast]
        if self.mixed_pixels:
            half = math.tan(math.radians(s.beam_divergence_deg) / 2)
            up, left = _tangents(cast)
            rays += [_unit(cast + sign * half * axis) for axis in (up, left) for sign in (1.0, -1.0)]
        dist, geomid, normal = self._cast(data, t_ws[:3, 3], np.concatenate(rays) @ rot.T)
        dist = dist.reshape(len(rays), n)
        ranges = np.where(dist[0] >= 0, dist[0], np.nan)
        mixed = np.zeros(n, bool)
        if self.mixed_pixels:
            hit = np.where(dist >= 0, dist, np.nan)  # (5, N)
            points = hit[..., None] * np.stack(rays)  # sensor frame
            normal_s = normal.reshape(len(rays), n, 3)[0] @ rot  # centre hit's normal, sensor frame
            off_plane = np.abs(np.einsum("knc,nc->kn", points[1:] - points[0], normal_s))
            mixed = np.isfinite(ranges) & (np.nan_to_num(off_plane, nan=0.0) > s.mixed_pixel_plane_m).any(0)
            mean = np.nansum(hit, axis=0) / np.maximum(np.isfinite(hit).sum(0), 1)
            ranges = np.where(mixed, mean, ranges)
        if self.noise:
            ranges = ranges + self.rng.normal(0.0, 1.0, n) * s.range_sigma(np.nan_to_num(ranges))
        ranges[(ranges < s.min_range_m) | (ranges > s.max_range_m)] = np.nan
        return ranges, geomid[:n], mixed

    def _cast(self, data: mujoco.MjData, origin_w: np.ndarray, vec_w: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``mujoco.mj_multiRay`` of the rays ``vec_w`` (M, 3) from ``origin_w``: (distance (M,) m or -1,
        geom id (M,), hit normal (M, 3) world)."""
        m = len(vec_w)
        dist, geomid, normal = np.empty(m), np.empty(m, np.int32), np.empty(3 * m)
        mujoco.mj_multiRay(self.model, data, np.ascontiguousarray(origin_w, dtype=np.float64),
                           np.ascontiguousarray(vec_w, dtype=np.float64).ravel(), self.geomgroup, 1, -1,
                           geomid, dist, normal, m, self.spec.max_range_m + 1.0)
        return dist, geomid, normal.reshape(m, 3)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tangents(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors (N, 3) along increasing elevation and azimuth at directions ``d`` (N, 3)."""
    horizontal = np.hypot(d[:, 0], d[:, 1])
    c, s = d[:, 0] / horizontal, d[:, 1] / horizontal
    up = np.stack([-d[:, 2] * c, -d[:, 2] * s, horizontal], axis=1)
    left = np.stack([-s, c, np.zeros_like(c)], axis=1)
    return up, left


def _tilt(d: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Directions ``d`` (N, 3) tilted by small ``angles`` (N, 2) rad along elevation and azimuth."""
    up, left = _tangents(d)
    return _unit(d + angles[:, :1] * up + angles[:, 1:] * left)
