"""Physics cost of the training scene per lever, on CPU MuJoCo (the proxy for MuJoCo-Warp's collision cost).

    OMP_NUM_THREADS=1 python benchmarks/physics_cost.py --out DIR [--levers baseline coarse_0.1 ...]
        [--motions stand step fall] [--levels 0 4 9] [--reps 3] [--passes 2]

For each lever (a set of env config overrides, :data:`LEVERS`), the stage-1 training layout and the G1 are
built through the env's own path (``make_config`` -> ``make_scene`` -> ``g1.build_model(scene.hfields)``)
and G1s are rolled out on one thread with ``mujoco.rollout``: per curriculum level, one robot on every
terrain type's spawn platform and one 1.6 m out on the terrain itself. Motions (:data:`MOTIONS`):
``stand`` (30 Hz passive gains holding the stand pose, 1.5 s), ``step`` (30 Hz gains, the open-loop
stepping-in-place gait of ``tests/test_env_g1.py``, feet lifting at 1.25 Hz, 0.8 s: it topples soon after)
and ``fall`` (the 10 Hz training gains, which cannot hold the pose: the robot folds onto the terrain,
1.5 s). The same robots on a plane are the reference.

Per row: wall time per robot-substep and per 50 Hz policy step (and the rollout thread's CPU time per
substep, ``cpu_us_per_substep``, which other processes on a shared machine disturb far less), the narrow
phase alone (``mj_collision`` timed on every 10th visited state), mean contacts, robots down at the end
(base < 0.5 m above the terrain), and the share of states in which each collider group touches the terrain
(in the baseline: what dropping that group would lose). Times are the best of ``--reps`` back-to-back
rollouts and of ``--passes`` passes over all levers (the machine is shared: the passes spread a lever over
time). A second table gives the terrain's own fidelity cost of a coarse resolution: per coarse-capable
stage-1 type and level, how far the tile's surface at ``--coarse`` lies from the same tile at 0.025 m.
Prints both tables and writes ``DIR/physics_cost.json``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from mujoco import rollout

from glad_rl.envs.config import make_config
from glad_rl.envs.robots import g1
from glad_rl.envs.scene import make_scene
from glad_rl.envs.terrain import STAGE_TYPES, TERRAIN_TYPES, HeightGrid

_LEGS = ("feet", "shins", "thighs", "hips")
_TRUNK = ("pelvis", "torso", "head")

#: Lever name -> env config overrides (``make_config`` field names).
LEVERS: dict[str, dict] = {
    "baseline": {},
    "colliders_feet": {"terrain_colliders": ("feet",)},
    "colliders_legs": {"terrain_colliders": _LEGS},
    "colliders_legs_trunk": {"terrain_colliders": (*_LEGS, *_TRUNK)},
    "colliders_legs_trunk_hands": {"terrain_colliders": (*_LEGS, *_TRUNK, "hands")},
    "split_tiles": {"layout_split": "tiles"},
    "coarse_0.05": {"layout_coarse_resolution": 0.05},
    "coarse_0.1": {"layout_coarse_resolution": 0.1},
    "coarse_0.1_tiles": {"layout_coarse_resolution": 0.1, "layout_split": "tiles"},
    "substeps_5ms_x4": {"timestep": 0.005, "decimation": 4},
    "combined": {"layout_coarse_resolution": 0.1, "terrain_colliders": (*_LEGS, *_TRUNK, "hands"),
                 "timestep": 0.005, "decimation": 4},
}
#: Motion -> (PD natural frequency (Hz), simulated seconds per rollout).
MOTIONS = {"stand": (30.0, 1.5), "step": (30.0, 0.8), "fall": (10.0, 1.5)}
_OFF_PLATFORM_M = 1.6  # second robot per tile: this far out along +x from the platform centre
_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS


def _spawn_xy(scene, levels: list[int]) -> dict[int, np.ndarray]:
    """Level -> (2 * num_types, 2) world xy: every type's platform centre, then 1.6 m out along +x."""
    origins = scene.tile_origins.cpu().double().numpy()
    return {lv: np.concatenate([origins[lv], origins[lv] + [_OFF_PLATFORM_M, 0.0]]) for lv in levels}


def _initial_states(model: mujoco.MjModel, sampler, xy: np.ndarray) -> np.ndarray:
    """(N, nstate) stand pose at ``xy`` (N, 2), base 5 mm above the stand height over the highest terrain
    point within 0.2 m (feet never start inside a riser), at rest."""
    offsets = torch.stack(torch.meshgrid(torch.linspace(-0.2, 0.2, 9), torch.linspace(-0.2, 0.2, 9),
                                         indexing="ij"), -1).reshape(-1, 2).double()
    ground = sampler.sample(torch.as_tensor(xy)[:, None] + offsets).amax(1).numpy()
    data = mujoco.MjData(model)
    states = np.empty((len(xy), mujoco.mj_stateSize(model, _FULL)))
    for i, (p, z) in enumerate(zip(xy, ground, strict=True)):
        mujoco.mj_resetData(model, data)
        data.qpos[:] = g1.STAND_QPOS
        data.qpos[:2] = p
        data.qpos[2] = z + g1.STAND_BASE_HEIGHT + 0.005
        mujoco.mj_forward(model, data)
        mujoco.mj_getState(model, data, states[i], _FULL)
    return states


def _controls(model: mujoco.MjModel, motion: str, n: int, substeps: int, decimation: int) -> np.ndarray:
    """(n, substeps, nu) PD targets (rad), held for ``decimation`` substeps like the env's policy steps."""
    nsteps = math.ceil(substeps / decimation)
    action = np.zeros((nsteps, g1.NUM_JOINTS))
    if motion == "step":
        phase = np.sin(2 * math.pi * 1.25 * np.arange(nsteps) * 0.02)
        for side, lift in (("left", np.maximum(phase, 0)), ("right", np.maximum(-phase, 0))):
            for joint, gain in (("hip_pitch", -0.6), ("knee", 1.2), ("ankle_pitch", -0.6)):
                action[:, g1.JOINT_NAMES.index(f"{side}_{joint}_joint")] = gain * lift
    target = g1.STAND_JOINT_POS + action * g1.action_scale(model)
    return np.broadcast_to(np.repeat(target, decimation, axis=0)[:substeps], (n, substeps, model.nu)).copy()


def _group_of(model: mujoco.MjModel) -> dict[int, str]:
    return {model.geom(name).id: group for group, names in g1.COLLIDER_GROUPS.items() for name in names}


def _collision_stats(model: mujoco.MjModel, states: np.ndarray, reps: int = 5) -> dict:
    """``mj_collision`` wall time (us, mean over ``states``), mean contacts and the share of states in
    which each collider group touches the terrain."""
    data = mujoco.MjData(model)
    group_of = _group_of(model)
    touched = dict.fromkeys(g1.COLLIDER_GROUPS, 0)
    total, ncon = 0.0, 0
    for s in states:
        mujoco.mj_setState(model, data, s, _FULL)
        mujoco.mj_kinematics(model, data)
        t0 = time.perf_counter()
        for _ in range(reps):
            mujoco.mj_collision(model, data)
        total += (time.perf_counter() - t0) / reps
        ncon += data.ncon
        geoms = {int(g) for c in data.contact[:data.ncon] for g in c.geom}
        for group in {group_of[g] for g in geoms if g in group_of}:
            touched[group] += 1
    n = len(states)
    return {"collision_us": total / n * 1e6, "ncon": ncon / n,
            "touch_share": {k: v / n for k, v in touched.items()}}


def _run(model, sampler, xy: np.ndarray, motion: str, decimation: int, reps: int, pool: rollout.Rollout
         ) -> dict:
    substeps = int(round(MOTIONS[motion][1] / model.opt.timestep))
    init = _initial_states(model, sampler, xy)
    ctrl = _controls(model, motion, len(xy), substeps, decimation)
    data = [mujoco.MjData(model)]
    best, best_cpu = math.inf, math.inf
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.thread_time()
        states, _ = pool.rollout(model, data, init, ctrl)
        best, best_cpu = min(best, time.perf_counter() - t0), min(best_cpu, time.thread_time() - c0)
    us = best / (len(xy) * substeps) * 1e6
    end = states[:, -1]
    ground = sampler.sample(torch.as_tensor(end[:, 1:3])).numpy()
    row = {"us_per_substep": us, "us_per_policy_step": us * decimation, "robots": len(xy),
           "cpu_us_per_substep": best_cpu / (len(xy) * substeps) * 1e6,
           "substeps": substeps, "down": int((end[:, 3] - ground < 0.5).sum())}
    row.update(_collision_stats(model, states[:, ::10].reshape(-1, states.shape[-1])))
    return row


def _model(cfg, scene, motion: str) -> mujoco.MjModel:
    return g1.build_model(scene.hfields, timestep=cfg.sim.timestep, iterations=cfg.sim.iterations,
                          ls_iterations=cfg.sim.ls_iterations, pd_natural_freq_hz=MOTIONS[motion][0],
                          terrain_colliders=cfg.sim.terrain_colliders)


def measure(lever: str, motions: list[str], levels: list[int], reps: int, seed: int) -> list[dict]:
    """Rows of one lever: each motion on the layout per level, and on a plane."""
    cfg = make_config(1, **LEVERS[lever])
    layout = make_scene(None, cfg, seed, torch.device("cpu"))
    plane = make_scene("flat", cfg, seed, torch.device("cpu"))
    spawns = _spawn_xy(layout, levels)
    rows = []
    with rollout.Rollout(nthread=0) as pool:
        for motion in motions:
            for scene, where in ((layout, "layout"), (plane, "plane")):
                model = _model(cfg, scene, motion)
                hfields = int((model.geom_type == mujoco.mjtGeom.mjGEOM_HFIELD).sum())
                for lv in levels if where == "layout" else [None]:
                    xy = spawns[lv] if lv is not None else np.zeros((len(spawns[levels[0]]), 2))
                    row = _run(model, scene.sampler, xy, motion, cfg.sim.decimation, reps, pool)
                    row.update(lever=lever, motion=motion, terrain=where, level=lv, hfields=hfields,
                               terrain_pairs=len(g1.terrain_pair_ids(model)), timestep=cfg.sim.timestep,
                               decimation=cfg.sim.decimation)
                    rows.append(row)
                    print(_format(row), flush=True)
    return rows


def best_of_passes(passes: list[list[dict]]) -> list[dict]:
    """One row per (lever, motion, terrain, level): the first pass's, with each time the best over passes
    (the passes' wall times kept in ``us_per_substep_passes``)."""
    rows = []
    for same in zip(*passes, strict=True):
        row = dict(same[0])
        row["us_per_substep_passes"] = [r["us_per_substep"] for r in same]
        for key in ("us_per_substep", "us_per_policy_step", "collision_us"):
            row[key] = min(r[key] for r in same)
        rows.append(row)
    return rows


def summary(rows: list[dict]) -> list[dict]:
    """Per lever and motion: the layout rows' means over levels beside the plane row."""
    out = []
    for lever in dict.fromkeys(r["lever"] for r in rows):
        for motion in dict.fromkeys(r["motion"] for r in rows):
            same = [r for r in rows if r["lever"] == lever and r["motion"] == motion]
            layout = [r for r in same if r["terrain"] == "layout"]
            if not layout:
                continue
            plane = next(r for r in same if r["terrain"] == "plane")
            mean = {k: float(np.mean([r[k] for r in layout]))
                    for k in ("us_per_substep", "cpu_us_per_substep", "us_per_policy_step", "collision_us",
                              "ncon")}
            out.append({"lever": lever, "motion": motion, **mean,
                        "plane_us_per_substep": plane["us_per_substep"],
                        "plane_cpu_us_per_substep": plane["cpu_us_per_substep"],
                        "plane_us_per_policy_step": plane["us_per_policy_step"]})
    return out


def terrain_fidelity(coarse: float, levels: list[int], points: int = 40000) -> list[dict]:
    """Per stage-1 type that allows ``coarse`` and level: |height difference| (m) between the tile at 0.025 m
    and the same tile (same seed) at ``coarse``, both centred on the tile, at uniform points of the tile."""
    xy = torch.as_tensor(np.random.default_rng(0).uniform(-3.9, 3.9, (points, 2)))
    rows = []
    for name in STAGE_TYPES[1]:
        kind = TERRAIN_TYPES[name]
        if kind.max_resolution < coarse - 1e-12:
            continue
        for lv in levels:
            surfaces = []
            for res in (0.025, coarse):
                h = kind.fn(lv / 9, np.random.default_rng([0, 1, lv, 0]), resolution=res)
                half = (len(h) - 1) / 2 * res
                surfaces.append(HeightGrid(h, res, origin=(-half, -half)).sample(xy))
            dh = (surfaces[0] - surfaces[1]).abs().numpy()
            rows.append({"type": name, "level": lv, "resolution": coarse, "mean_abs_m": float(dh.mean()),
                         "share_over_2cm": float((dh > 0.02).mean()),
                         "share_over_10cm": float((dh > 0.1).mean())})
    return rows


def _format(row: dict) -> str:
    where = row["terrain"] if row["level"] is None else f"level {row['level']}"
    return (f"{row['lever']:26s} {row['motion']:6s} {where:8s} {row['us_per_substep']:7.1f} "
            f"{row['us_per_policy_step']:8.0f} {row['collision_us']:7.1f} {row['ncon']:6.1f} "
            f"{row['down']:3d}/{row['robots']:<3d} {row['hfields']:4d} {row['terrain_pairs']:5d}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--levers", nargs="+", default=list(LEVERS), choices=list(LEVERS))
    parser.add_argument("--motions", nargs="+", default=list(MOTIONS), choices=list(MOTIONS))
    parser.add_argument("--levels", nargs="+", type=int, default=[0, 4, 9])
    parser.add_argument("--reps", type=int, default=3, help="timed repeats of each rollout (best kept)")
    parser.add_argument("--passes", type=int, default=2, help="passes over all levers (best kept)")
    parser.add_argument("--coarse", type=float, default=0.1, help="resolution of the fidelity table (m)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    header = (f"{'lever':26s} {'motion':6s} {'where':8s} {'us/sub':>7s} {'us/pstep':>8s} {'collide':>7s} "
              f"{'ncon':>6s} {'down':>7s} {'hfld':>4s} {'pairs':>5s}")
    passes = []
    for k in range(args.passes):
        print(f"pass {k + 1} of {args.passes}\n{header}", flush=True)
        passes.append([row for lever in args.levers
                       for row in measure(lever, args.motions, args.levels, args.reps, args.seed)])
    rows = best_of_passes(passes)
    print(f"best of {args.passes} passes\n{header}")
    for row in rows:
        print(_format(row))
    means = summary(rows)
    print(f"\nmeans over levels {args.levels}: layout us per substep (plane), us per policy step (plane), "
          "collision us, contacts")
    for m in means:
        print(f"{m['lever']:26s} {m['motion']:6s} {m['us_per_substep']:6.1f} "
              f"({m['plane_us_per_substep']:5.1f}) {m['us_per_policy_step']:5.0f} "
              f"({m['plane_us_per_policy_step']:4.0f}) {m['collision_us']:5.1f} {m['ncon']:5.1f}")
    fidelity = terrain_fidelity(args.coarse, args.levels)
    print(f"\nterrain at {args.coarse} m against 0.025 m: |dh| mean (cm), share > 2 cm, share > 10 cm")
    for f in fidelity:
        print(f"{f['type']:14s} level {f['level']}  {f['mean_abs_m'] * 100:5.2f}  "
              f"{f['share_over_2cm']:6.1%}  {f['share_over_10cm']:6.1%}")
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=Path(__file__).parent).stdout.strip()
    out = {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
           "command": " ".join(["python", *sys.argv]), "commit": commit, "machine": platform.platform(),
           "processor": platform.processor(), "mujoco": mujoco.__version__, "load_avg": os.getloadavg(),
           "rows": rows, "summary": means, "terrain_fidelity": fidelity}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "physics_cost.json").write_text(json.dumps(out, indent=1))
    print(f"wrote {args.out / 'physics_cost.json'}")


if __name__ == "__main__":
    main()
