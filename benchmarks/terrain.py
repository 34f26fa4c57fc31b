"""Terrain speed: layout generation + MuJoCo compile per stage, and ``HeightGrid.sample`` throughput.

    python benchmarks/terrain.py --device cpu|cuda --out DIR [--robots 4096 --points 693 --reps 50]

Prints a table and writes ``DIR/terrain.json``. ``sample`` is timed on the stage-2 layout for
robots x points random world xy (paper map: 33 x 21 = 693 points per robot), float32.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import mujoco
import numpy as np
import torch

from glad_rl.envs.terrain import TerrainLayout


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_layouts(seed: int, warp: bool) -> tuple[list[dict], TerrainLayout]:
    """Generate and compile each stage's full layout; returns the timings and the stage-2 layout."""
    rows = []
    for stage in (1, 2):
        t0 = time.perf_counter()
        layout = TerrainLayout(stage, seed)
        t1 = time.perf_counter()
        spec = mujoco.MjSpec()
        layout.grid.to_mujoco(spec)
        model = spec.compile()
        t2 = time.perf_counter()
        row = {"stage": stage, "cells": int(np.prod(layout.grid.shape)), "shape": list(layout.grid.shape),
               "generate_s": t1 - t0, "mujoco_compile_s": t2 - t1}
        if warp:
            import mujoco_warp as mjw
            import warp as wp

            with wp.ScopedDevice("cuda:0" if torch.cuda.is_available() else "cpu"):
                t3 = time.perf_counter()
                mjw.put_model(model)
                wp.synchronize()
                row["warp_put_model_s"] = time.perf_counter() - t3
        rows.append(row)
    return rows, layout


def time_sample(layout: TerrainLayout, device: torch.device, robots: int, points: int, reps: int) -> dict:
    """Median wall time of ``layout.grid.sample`` on (robots, points, 2) uniform random world xy."""
    gen = torch.Generator(device=device).manual_seed(0)
    x0, x1, y0, y1 = layout.grid.extent
    xy = torch.rand(robots, points, 2, generator=gen, device=device)
    xy = torch.stack([x0 + (x1 - x0) * xy[..., 0], y0 + (y1 - y0) * xy[..., 1]], dim=-1)
    layout.grid.sample(xy)  # warm-up: uploads the heights to the device
    times = []
    for _ in range(reps):
        _sync(device)
        t0 = time.perf_counter()
        layout.grid.sample(xy)
        _sync(device)
        times.append(time.perf_counter() - t0)
    median = float(np.median(times))
    return {"robots": robots, "points": points, "reps": reps, "median_ms": median * 1e3,
            "min_ms": float(np.min(times)) * 1e3, "points_per_s": robots * points / median}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="torch device for sample (cpu or cuda)")
    parser.add_argument("--out", type=Path, required=True, help="folder for terrain.json")
    parser.add_argument("--robots", type=int, default=4096)
    parser.add_argument("--points", type=int, default=693)
    parser.add_argument("--reps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=42)
    parser.add_argument("--warp", action="store_true", help="also time mujoco_warp.put_model per stage")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {args.device!r} requested but CUDA is not available")
    layouts, layout = time_layouts(args.seed, args.warp)
    sample = time_sample(layout, device, args.robots, args.points, args.reps)
    print(f"{'stage':>5} {'cells':>10} {'generate s':>11} {'compile s':>10} {'warp put s':>11}")
    for row in layouts:
        warp_s = row.get("warp_put_model_s", float("nan"))
        print(f"{row['stage']:>5} {row['cells']:>10} {row['generate_s']:>11.2f} "
              f"{row['mujoco_compile_s']:>10.2f} {warp_s:>11.2f}")
    print(f"sample {args.robots} x {args.points} on {device}: median {sample['median_ms']:.3f} ms, "
          f"{sample['points_per_s'] / 1e6:.1f} M points/s")
    cpu_name = platform.processor() or "cpu"
    device_name = torch.cuda.get_device_name(device) if device.type == "cuda" else cpu_name
    result = {"device": str(device), "device_name": device_name, "torch_threads": torch.get_num_threads(),
              "layouts": layouts, "sample": sample}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "terrain.json").write_text(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
