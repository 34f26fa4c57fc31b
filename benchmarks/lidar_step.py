"""The 50 Hz budget of the deployment's perception: elevation mapping + policy per control step, one core.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/lidar_step.py --course stones

Records a run of the simulated Mid-360 (the robot standing 2 s at the course start, then carried to the
finish at 0.5 m/s; ``glad_rl.deploy.lidar``), then replays its packets as a robot would receive them,
timing per control step (each a 20 ms packet of 4,000 beams): **mapping** (``LidarMapping.update``: fuse
the packet, sample the policy's 33 x 21 map) and **policy** (``PolicyRunner.step``: fill the holes, build
the observation, run the ONNX actor on one thread). KISS-ICP's frame registration (10 Hz, its own thread
on a robot, as FAST-LIO is) and the simulator's ray casting are timed apart. Prints median, p99 and max
in ms, of wall time and of the thread's CPU time (``time.thread_time``: what the step costs without the
other jobs of a shared machine; everything runs on the calling thread).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from glad_rl.deploy import PolicyRunner, RobotState, export_policy
from glad_rl.deploy.lidar.courses import DT, carried_base
from glad_rl.deploy.lidar.mid360 import Mid360, lidar_scene_model
from glad_rl.deploy.lidar.perception import LidarMapping, SimulatedLidar
from glad_rl.envs.robots import g1
from glad_rl.envs.terrain.real_courses import REAL_COURSE_NAMES, make_real_course


def record(course, mixed_pixels: bool) -> tuple[list, list]:
    """The packets of the standing-then-carried run (a ``Recording``) and the scan time per step (s)."""
    model, mask = lidar_scene_model(course.grid)
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    lidar = SimulatedLidar(model, mask, mixed_pixels=mixed_pixels, record=True)
    probe = Mid360(model, mask, mixed_pixels=mixed_pixels)  # timed alone, on its own pattern
    scan = []
    for k in range(1, int(round((2.0 + (course.finish_x - course.spawn_pose[0]) / 0.5) / DT)) + 1):
        data.qpos[:3] = carried_base(course, k * DT)
        mujoco.mj_kinematics(model, data)
        t = time.perf_counter()
        probe.scan(data, k * DT, DT)
        scan.append(time.perf_counter() - t)
        lidar.step(data, k * DT, DT)
    return lidar.recording(), scan


def stats(name: str, seconds) -> str:
    ms = 1000.0 * np.asarray(seconds)
    return (f"{name:38s} median {np.median(ms):6.2f} ms   p99 {np.percentile(ms, 99):6.2f} ms   "
            f"max {ms.max():6.2f} ms   (n={len(ms)})")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--course", default="stones", choices=REAL_COURSE_NAMES)
    p.add_argument("--checkpoint", default="checkpoints/g1_stand_cpu.pt")
    p.add_argument("--mixed-pixels", action="store_true")
    args = p.parse_args()
    torch.set_num_threads(1)
    course = make_real_course(args.course)
    rec, scan = record(course, args.mixed_pixels)
    onnx = export_policy(args.checkpoint, Path(tempfile.mkdtemp()) / "p.onnx").onnx_path
    runner = PolicyRunner(onnx, threads=1)
    state = RobotState(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), g1.STAND_JOINT_POS.copy(), np.zeros(29))

    wall, cpu = {"mapping": [], "policy": []}, {"mapping": [], "policy": []}
    pipeline = LidarMapping("given")
    pipeline.initialize(rec.support, rec.t_map_sensor[0])
    for points, stamp, t_ms, t_sb in rec.packets():
        w0, c0 = time.perf_counter(), time.thread_time()
        height_map = pipeline.update(points, stamp, t_sb, t_ms)
        w1, c1 = time.perf_counter(), time.thread_time()
        runner.step(state, (0.0, 0.0, 0.0), height_map)
        w2, c2 = time.perf_counter(), time.thread_time()
        wall["mapping"].append(w1 - w0)
        wall["policy"].append(w2 - w1)
        cpu["mapping"].append(c1 - c0)
        cpu["policy"].append(c2 - c1)

    kiss = LidarMapping("kiss", rec.t_map_sensor[0])
    register = []
    for points, stamp, _, _ in rec.packets():
        n = len(kiss.odometry.poses)
        t0 = time.perf_counter()
        kiss.odometry.add(points, stamp)
        if len(kiss.odometry.poses) > n:
            register.append(time.perf_counter() - t0)

    print(f"course {args.course}, {len(rec.stamps)} control steps, {int(np.mean(rec.counts))} returns a "
          f"packet, mixed pixels {'on' if args.mixed_pixels else 'off'}")
    for kind, times in (("wall", wall), ("CPU", cpu)):
        print(stats(f"{kind}: mapping (fuse + policy map)", times["mapping"]))
        print(stats(f"{kind}: policy (fill + obs + ONNX)", times["policy"]))
        print(stats(f"{kind}: mapping + policy", np.add(times["mapping"], times["policy"])))
    print(stats("KISS-ICP frame registration (10 Hz)", register))
    print(stats("simulated Mid-360 ray casting", scan))


if __name__ == "__main__":
    main()
