"""The perception stage between a LiDAR and the policy, on plain arrays with timestamps, and its simulated
front end.

- :class:`LidarMapping`: point-cloud packets (N x 3 m in the sensor frame, a stamp in s), the sensor-to-base
  transform from the robot's kinematics, and either given poses (FAST-LIO on a robot, the simulator's
  truth) or KISS-ICP's -> the policy's 33 x 21 map with NaN holes, at the packets' rate. It is a
  :class:`~glad_rl.deploy.g1_bridge.MapSource` of the G1 bridge: calling it returns the newest map and
  its stamp (None before the first packet; stamp packets on ``time.monotonic()``'s clock to feed a
  bridge). No ROS.
- :class:`SimulatedLidar`: a :class:`~.mid360.Mid360` on a MuJoCo G1 feeding a :class:`LidarMapping`,
  one packet per control step; it can record what it fed (:meth:`SimulatedLidar.save`), a
  :class:`Recording` that :func:`map_recording` plays back as a user's own recording would be.

Recording file (``.npz``): ``points`` (M, 3) float32 m, sensor frame, every packet's points one after
the other; ``counts`` (K,) int64 points per packet; ``stamps`` (K,) float64 s; ``t_map_sensor`` (K, 4, 4)
float64 sensor poses in the map frame (z up); ``t_sensor_base`` (K, 4, 4) float64 base (pelvis) pose in
the sensor frame, from joint encoders; ``support`` (F, 3) float64 m, sensor frame, the feet soles at the
first packet (F = 0: no initialisation).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from glad_rl.deploy.lidar import se3
from glad_rl.deploy.lidar.mapping import ElevationMapper, MappingConfig
from glad_rl.deploy.lidar.mid360 import Mid360, Mid360Spec, sensor_pose
from glad_rl.deploy.lidar.odometry import KissOdometry
from glad_rl.envs.config import MapConfig
from glad_rl.envs.robots import g1

__all__ = ["ODOMETRY", "LidarMapping", "Recording", "SimulatedLidar", "base_pose",
           "map_recording"]

#: Pose sources of :class:`LidarMapping`: ``"given"`` with each packet (truth, FAST-LIO), or ``"kiss"``.
ODOMETRY = ("given", "kiss")


def base_pose(data: mujoco.MjData) -> np.ndarray:
    """(4, 4) world pose of the G1's base (pelvis: the free joint's qpos)."""
    rot = np.empty(9)
    mujoco.mju_quat2Mat(rot, data.qpos[3:7])
    return se3.pose(rot.reshape(3, 3), data.qpos[:3])


class LidarMapping:
    """Odometry (given or KISS-ICP) + elevation mapping + the policy's map, per packet.

    Args:
        odometry: one of :data:`ODOMETRY`.
        initial_pose: ``"kiss"`` only: (4, 4) ``T_map_sensor`` over the first 10 Hz frame (at rest).
        mapping: the mapper's settings.
        map_config: the policy's map (the env's ``MapConfig``).

    Attributes:
        mapper: the :class:`ElevationMapper`.
        odometry: the :class:`KissOdometry` (``"kiss"``), else None.
        sensor_poses: the ``T_map_sensor`` each packet was fused with, in order.
    """

    def __init__(self, odometry: str = "given", initial_pose=None, mapping: MappingConfig | None = None,
                 map_config: MapConfig | None = None):
        if odometry not in ODOMETRY:
            raise ValueError(f"unknown odometry {odometry!r}; choose one of {ODOMETRY}")
        if odometry == "kiss" and initial_pose is None:
            raise ValueError("odometry 'kiss' needs initial_pose, the sensor pose over the first frame")
        self.mapper = ElevationMapper(mapping)
        self.odometry = KissOdometry(initial_pose) if odometry == "kiss" else None
        self.map_config = map_config or MapConfig()
        self.sensor_poses: list[np.ndarray] = []
        self._latest: tuple[np.ndarray, float] | None = None

    def initialize(self, support_s, t_map_sensor=None) -> None:
        """Initialise the ground under a robot at rest (:meth:`ElevationMapper.initialize`) from support
        points ``support_s`` (K, 3) in the sensor frame (the feet soles, from the joint encoders), at the
        sensor pose ``t_map_sensor`` (``"given"``) or the odometry's anchor (``"kiss"``)."""
        pose = self._pose(t_map_sensor, None)
        self.mapper.initialize(se3.transform(pose, np.asarray(support_s, dtype=np.float64).reshape(-1, 3)))

    def _pose(self, t_map_sensor, stamp: float | None) -> np.ndarray:
        if self.odometry is not None:
            return self.odometry.anchor if stamp is None else self.odometry.pose_at(stamp)
        if t_map_sensor is None:
            raise ValueError("odometry 'given' needs t_map_sensor with every packet")
        return se3.check_pose("t_map_sensor", t_map_sensor)

    def update(self, points_s, stamp: float, t_sensor_base, t_map_sensor=None) -> np.ndarray:
        """Fuse one packet and return the policy's map (L, W, 3) float32 (NaN z at holes) for the base
        at ``stamp``: ``t_map_sensor`` is the packet's pose with ``"given"`` odometry (ignored with
        ``"kiss"``, which estimates it); ``t_sensor_base`` (4, 4) comes from the joint encoders."""
        if self.odometry is not None:
            self.odometry.add(points_s, stamp)
        pose = self._pose(t_map_sensor, stamp)
        self.mapper.fuse(points_s, pose, stamp)
        self.sensor_poses.append(pose)
        height_map = self.mapper.policy_map(pose @ se3.check_pose("t_sensor_base", t_sensor_base),
                                            self.map_config)
        self._latest = (height_map, float(stamp))
        return height_map

    def latest(self) -> tuple[np.ndarray, float]:
        """The newest policy map and its stamp (s); RuntimeError before the first packet."""
        if self._latest is None:
            raise RuntimeError("no map yet: update() has not been called")
        return self._latest

    def __call__(self) -> tuple[np.ndarray, float] | None:
        """The bridge's map source: :meth:`latest`, or None before the first packet."""
        return self._latest


@dataclass
class Recording:
    """Packets as the recording file stores them (module docstring)."""

    points: np.ndarray
    counts: np.ndarray
    stamps: np.ndarray
    t_map_sensor: np.ndarray
    t_sensor_base: np.ndarray
    support: np.ndarray

    def packets(self):
        """Yield (points (N, 3), stamp, t_map_sensor, t_sensor_base) per packet."""
        ends = np.cumsum(self.counts)
        for k, end in enumerate(ends):
            yield (self.points[end - self.counts[k]:end].astype(np.float64), float(self.stamps[k]),
                   self.t_map_sensor[k], self.t_sensor_base[k])

    def save(self, path: str | os.PathLike) -> None:
        np.savez_compressed(path, points=self.points.astype(np.float32), counts=self.counts,
                            stamps=self.stamps, t_map_sensor=self.t_map_sensor,
                            t_sensor_base=self.t_sensor_base, support=self.support)

    @classmethod
    def load(cls, path: str | os.PathLike) -> Recording:
        """Read a recording file; ValueError naming a missing array or inconsistent sizes."""
        with np.load(Path(path)) as f:
            names = ("points", "counts", "stamps", "t_map_sensor", "t_sensor_base", "support")
            missing = [k for k in names if k not in f]
            if missing:
                raise ValueError(f"{str(path)!r} is not a LiDAR recording: no {missing}")
            rec = cls(*(f[k] for k in names))
        rec.counts = rec.counts.astype(np.int64)
        k = len(rec.counts)
        if (rec.points.ndim != 2 or rec.points.shape[1] != 3 or int(rec.counts.sum()) != len(rec.points)
                or rec.stamps.shape != (k,) or rec.t_map_sensor.shape != (k, 4, 4)
                or rec.t_sensor_base.shape != (k, 4, 4) or rec.support.ndim != 2
                or rec.support.shape[1] != 3):
            raise ValueError(f"{str(path)!r}: inconsistent recording: points {rec.points.shape}, {k} packets "
                             f"of {int(rec.counts.sum())} points, stamps {rec.stamps.shape}, poses "
                             f"{rec.t_map_sensor.shape}, {rec.t_sensor_base.shape}, support "
                             f"{rec.support.shape}")
        return rec


def map_recording(recording: Recording, odometry: str = "given", mapping: MappingConfig | None = None,
                  map_config: MapConfig | None = None) -> LidarMapping:
    """Play ``recording`` through a fresh :class:`LidarMapping` (``"kiss"``: anchored at the first
    packet's recorded pose, the robot at rest over the first frame) and return it, its map built."""
    initial = recording.t_map_sensor[0] if odometry == "kiss" and len(recording.stamps) else None
    pipeline = LidarMapping(odometry, initial, mapping, map_config)
    if len(recording.support) and len(recording.stamps):
        pipeline.initialize(recording.support, recording.t_map_sensor[0])
    for points, stamp, t_ms, t_sb in recording.packets():
        pipeline.update(points, stamp, t_sb, t_ms)
    return pipeline


class SimulatedLidar:
    """A Mid-360 on a MuJoCo G1 feeding :class:`LidarMapping`, one packet per :meth:`step`.

    Args:
        model: the G1 and its scene (``lidar_scene_model``), whose ``geomgroup`` the rays see.
        geomgroup: the (6,) geom-group mask for the rays.
        odometry: ``"given"`` (the simulator's true sensor pose) or ``"kiss"`` (KISS-ICP, anchored at the
            true pose of the first step: the robot must be at rest for the first 0.1 s).
        mixed_pixels, noise, seed, spec: the sensor's (:class:`Mid360`).
        record: keep every packet for :meth:`save`.
    """

    def __init__(self, model: mujoco.MjModel, geomgroup: np.ndarray, odometry: str = "given",
                 mixed_pixels: bool = False, noise: bool = True, seed: int = 0,
                 spec: Mid360Spec | None = None, mapping: MappingConfig | None = None,
                 map_config: MapConfig | None = None, record: bool = False):
        if odometry not in ODOMETRY:
            raise ValueError(f"unknown odometry {odometry!r}; choose one of {ODOMETRY}")
        self.model = model
        self.sensor = Mid360(model, geomgroup, spec, mixed_pixels=mixed_pixels, noise=noise, seed=seed)
        self._odometry, self._mapping, self._map_config = odometry, mapping, map_config
        self.pipeline: LidarMapping | None = None
        self.true_sensor_poses: list[np.ndarray] = []
        self._support = np.zeros((0, 3))  # the feet at the first step, sensor frame
        self._record: list | None = [] if record else None

    def step(self, data: mujoco.MjData, stamp: float, duration: float) -> np.ndarray:
        """Scan ``duration`` s of pattern from the robot's pose in ``data`` (its kinematics are refreshed)
        and map it: the policy's map (L, W, 3) float32, NaN at holes."""
        mujoco.mj_kinematics(self.model, data)
        packet = self.sensor.scan(data, stamp, duration)
        t_ws = sensor_pose(self.model, data)
        t_sb = np.linalg.inv(t_ws) @ base_pose(data)
        if self.pipeline is None:  # the robot is at rest: the ground under its feet seeds the map
            self.pipeline = LidarMapping(self._odometry, t_ws if self._odometry == "kiss" else None,
                                         self._mapping, self._map_config)
            feet = np.array([data.site(name).xpos for name in g1.FOOT_SITES])
            self._support = se3.transform(np.linalg.inv(t_ws), feet)
            self.pipeline.initialize(self._support, t_ws)
        self.true_sensor_poses.append(t_ws)
        if self._record is not None:
            self._record.append((packet.points, packet.stamp, t_ws, t_sb))
        return self.pipeline.update(packet.points, packet.stamp, t_sb, t_ws)

    def latest(self) -> tuple[np.ndarray, float]:
        if self.pipeline is None:
            raise RuntimeError("no map yet: step() has not been called")
        return self.pipeline.latest()

    def recording(self) -> Recording:
        """What was fed so far (``record=True``), with the true sensor poses."""
        if self._record is None:
            raise ValueError("this SimulatedLidar was built with record=False")
        points, stamps, t_ms, t_sb = zip(*self._record, strict=True) if self._record else ((), (), (), ())
        return Recording(np.concatenate(points) if points else np.zeros((0, 3)),
                         np.array([len(p) for p in points], np.int64), np.array(stamps, np.float64),
                         np.array(t_ms).reshape(-1, 4, 4), np.array(t_sb).reshape(-1, 4, 4),
                         self._support)

    def save(self, path: str | os.PathLike) -> None:
        self.recording().save(path)
