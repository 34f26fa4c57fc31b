"""Build the policy's elevation map from a recorded LiDAR sequence, as from a user's own robot recording.

    python examples/lidar_map_from_recording.py --simulate stairs --seconds 6 --recording /tmp/stairs.npz
    python examples/lidar_map_from_recording.py --recording /tmp/stairs.npz --odometry kiss --png map.png

``--simulate COURSE`` first writes a recording: the simulated Mid-360 on the G1 standing 2 s at the start of
a real-world course, then carried along it at 0.5 m/s. The recording is the documented ``.npz``
(``glad_rl.deploy.lidar.perception``: points N x 3 in the sensor frame per packet, stamps, sensor poses,
the sensor-to-base transform, the feet at the start), so a recording of a real robot (Livox points, poses
from FAST-LIO, the base from the joint encoders) plays the same way; no ROS. ``--odometry kiss`` ignores
the recorded poses and estimates them with KISS-ICP. Prints the map's holes and heights at the last
packet; ``--png`` draws the mapper's grid and the policy's map.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def simulate(course_name: str, seconds: float, path: Path, point_rate: float) -> None:
    import mujoco

    from glad_rl.deploy.lidar.courses import DT, carried_base
    from glad_rl.deploy.lidar.mid360 import Mid360Spec, lidar_scene_model
    from glad_rl.deploy.lidar.perception import SimulatedLidar
    from glad_rl.envs.robots import g1
    from glad_rl.envs.terrain.real_courses import make_real_course

    course = make_real_course(course_name)
    model, mask = lidar_scene_model(course.grid)
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    lidar = SimulatedLidar(model, mask, spec=Mid360Spec(point_rate_hz=point_rate), record=True)
    for k in range(1, int(round(seconds / DT)) + 1):
        data.qpos[:3] = carried_base(course, k * DT)
        lidar.step(data, k * DT, DT)
    lidar.save(path)
    print(f"wrote {path}: {len(lidar.recording().stamps)} packets of the {course_name} course")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--recording", required=True, help=".npz recording to read (and to write with --simulate)")
    p.add_argument("--simulate", help="record this course first (stones, stairs, gap or obstacles)")
    p.add_argument("--seconds", type=float, default=6.0, help="length of the simulated recording")
    p.add_argument("--point-rate", type=float, default=200_000.0, help="simulated points/s (Mid-360: 2e5)")
    p.add_argument("--odometry", default="given", choices=("given", "kiss"))
    p.add_argument("--png", default=None, help="draw the maps here")
    args = p.parse_args(argv)

    from glad_rl.deploy.lidar.perception import Recording, map_recording

    if args.simulate:
        simulate(args.simulate, args.seconds, Path(args.recording), args.point_rate)
    pipeline = map_recording(Recording.load(args.recording), odometry=args.odometry)
    height_map, stamp = pipeline.latest()
    z = height_map[..., 2]
    print(f"policy map at {stamp:.2f} s: {np.isnan(z).mean():.0%} holes (fill them before inference), "
          f"z from {np.nanmin(z):.3f} to {np.nanmax(z):.3f} m relative to the base")
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        mapper = pipeline.mapper
        fig, (a, b) = plt.subplots(1, 2, figsize=(7, 3.2))
        extent = np.array([*mapper.cell_centres()[[0, -1], 0, 0], *mapper.cell_centres()[0, [0, -1], 1]])
        a.imshow(mapper.height.T, origin="lower", extent=extent, cmap="viridis")
        a.set(title="mapper grid (map frame, m)", xlabel="x", ylabel="y")
        b.imshow(z[::-1, ::-1], cmap="viridis")
        b.set(title="policy map (forward up)", xticks=[], yticks=[])
        fig.tight_layout()
        fig.savefig(args.png, dpi=80)
        print(f"wrote {args.png}")


if __name__ == "__main__":
    main()
