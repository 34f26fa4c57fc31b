"""LiDAR odometry in FAST-LIO's role: KISS-ICP (``kiss-icp`` on PyPI, its Python API) on 10 Hz frames.

KISS-ICP (Vizzo et al., RA-L 2023) registers each frame to a local voxel map, point-to-point ICP with an
adaptive threshold and a constant-velocity prediction; it de-skews a frame with that prediction from the
points' timestamps. Its poses are the sensor's at each frame's last timestamp, in the frame of its first
frame; :class:`KissOdometry` anchors that frame at ``initial_pose`` (the sensor pose in the map frame
while the robot stands still over the first frame: levelled by the IMU's gravity on a robot, the true
pose in simulation) and
extrapolates between frames with the same constant-velocity model (:func:`~.se3.extrapolate`), so a
50 Hz consumer gets a pose at any time.

Frames are assembled from packets (:meth:`KissOdometry.add`): a frame is registered once its packets
span ``frame_period`` s. A simulated packet's points share its stamp; KISS-ICP normalises a frame's
timestamps to [0, 1] over their span (80 ms for five 20 ms packets, not the 100 ms frame), so its de-skew
over-corrects the earliest packet by a quarter of its motion (1 cm at 0.5 m/s).
"""

from __future__ import annotations

import numpy as np

from glad_rl.deploy.lidar import se3

__all__ = ["KissOdometry"]


class KissOdometry:
    """KISS-ICP fed packets, asked for poses.

    Args:
        initial_pose: (4, 4) ``T_map_sensor`` over the first frame (the robot at rest).
        frame_period: s of packets per registered frame (the Mid-360's 10 Hz).
        voxel_size: m, KISS-ICP's local-map voxel (its default, max_range / 100, is sized for cars; 0.3 m
            drifted least on the four real-world scenes, of 0.1 / 0.2 / 0.3 / 0.5 m tried).
        max_range, min_range: m, KISS-ICP's range crop.
        threads: KISS-ICP's registration threads (1: one core, and bit-reproducible).
    """

    def __init__(self, initial_pose, frame_period: float = 0.1, voxel_size: float = 0.3,
                 max_range: float = 20.0, min_range: float = 0.1, threads: int = 1):
        try:
            from kiss_icp.config import KISSConfig
            from kiss_icp.config.config import DataConfig, MappingConfig, RegistrationConfig
            from kiss_icp.kiss_icp import KissICP
        except ImportError as err:
            raise ImportError(f"KISS-ICP odometry needs kiss-icp: pip install -e '.[lidar]' ({err})") from err

        if not frame_period > 0:
            raise ValueError(f"frame_period must be > 0 s, got {frame_period!r}")
        config = KISSConfig(data=DataConfig(max_range=max_range, min_range=min_range, deskew=True),
                            mapping=MappingConfig(voxel_size=voxel_size),
                            registration=RegistrationConfig(max_num_threads=threads))
        self.icp = KissICP(config)
        self.anchor = se3.check_pose("initial_pose", initial_pose)
        self.frame_period = float(frame_period)
        self.poses: list[tuple[float, np.ndarray]] = []  # (stamp s, T_map_sensor) per registered frame
        self._points: list[np.ndarray] = []
        self._stamps: list[np.ndarray] = []
        self._frame_end: float | None = None

    def add(self, points_s: np.ndarray, stamp: float) -> np.ndarray | None:
        """Queue a packet (points (N, 3) in the sensor frame, all at ``stamp`` s); frames end at whole
        multiples of ``frame_period``: at the packet that reaches its frame's end, register the frame and
        return its ``T_map_sensor``, else None."""
        points = np.asarray(points_s, dtype=np.float64).reshape(-1, 3)
        if self._frame_end is None:
            self._frame_end = (np.floor(stamp / self.frame_period - 1e-9) + 1) * self.frame_period
        self._points.append(points)
        self._stamps.append(np.full(len(points), float(stamp)))
        if stamp < self._frame_end - 1e-9:
            return None
        frame, stamps = np.concatenate(self._points), np.concatenate(self._stamps)
        self._points, self._stamps, self._frame_end = [], [], None
        if len(frame):  # one stamp for the whole frame: nothing to de-skew (KISS-ICP would divide by 0)
            self.icp.register_frame(frame, stamps if np.ptp(stamps) > 0 else np.array([]))
        pose = self.anchor @ self.icp.last_pose
        self.poses.append((float(stamp), pose))
        return pose

    def pose_at(self, t: float) -> np.ndarray:
        """``T_map_sensor`` at ``t`` s: the last registered frame's pose moved on at the constant velocity
        of the last two (the anchor before the first frame)."""
        if not self.poses:
            return self.anchor
        t_last, last = self.poses[-1]
        if len(self.poses) == 1:
            return last
        t_prev, prev = self.poses[-2]
        return se3.extrapolate(prev, last, (t - t_last) / (t_last - t_prev))
