"""The simulated deployment perception on the paper's four real-world courses: map error, odometry drift,
pictures, and the shipped stand policy standing through the LiDAR-built map.

    python recipes/lidar_courses.py --img-dir docs/img --json runs/lidar_courses.json

Per course (``glad_rl.envs.terrain.real_courses``): the robot stands 2 s at the start, then its base is
carried to the finish at 0.5 m/s (``glad_rl.deploy.lidar.courses.carry_along``), with the true pose and
the mixed-pixel model off and on, and once with KISS-ICP (its drift). Writes ``lidar_<course>.png`` (the
true map beside the LiDAR-built ones, standing and mid-course) to ``--img-dir`` and every number to
``--json`` (updated course by course, other courses' entries kept), and prints the tables.
``--stand-seconds S`` (0: skip) also rehearses ``--checkpoint``'s ONNX export for S s at each course start,
on the true map, the LiDAR map and the LiDAR map with mixed pixels and with KISS-ICP
(``glad_rl.deploy.rehearse``); ``--stand-seeds N`` repeats the LiDAR rehearsals with N noise seeds.
"""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail

PROG = "lidar_courses.py"
COURSES = ("stones", "stairs", "gap", "obstacles")  # glad_rl.envs.terrain.real_courses.REAL_COURSE_NAMES


def draw(course: str, snapshots: dict, path: Path) -> None:
    """One row per moment (standing, mid-course), columns true / LiDAR / LiDAR with mixed pixels: z of the
    policy's cells, forward up, left to the left; holes grey."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = list(snapshots)
    fig, axes = plt.subplots(len(rows), 3, figsize=(6.0, 2.9 * len(rows)), squeeze=False)
    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.8")
    for r, moment in enumerate(rows):
        maps = snapshots[moment]
        true_z = maps["true"][..., 2]
        lo, hi = float(np.nanmin(true_z)) - 0.05, float(np.nanmax(true_z)) + 0.05
        for c, (label, m) in enumerate(maps.items()):
            ax = axes[r, c]
            image = ax.imshow(m[::-1, ::-1, 2], cmap=cmap, vmin=lo, vmax=hi, interpolation="nearest")
            ax.set_title(label, fontsize=7)
            ax.set_xticks([])
            ax.set_yticks([])
        axes[r, 0].set_ylabel(moment, fontsize=7)
        bar = fig.colorbar(image, ax=axes[r].tolist(), shrink=0.8)
        bar.set_label("z - base z (m); grey: hole", fontsize=7)
    fig.suptitle(f"{course}: the policy's 33 x 21 map, forward up", fontsize=8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=70)
    plt.close(fig)


def markdown_tables(results: dict) -> str:
    """The map-error, drift and stand tables of ``results`` (what ``--json`` holds) as markdown."""
    lines = ["| course | map | standing: holes | standing: RMSE m | carried: holes | carried: RMSE m | "
             "carried: cells > 10 cm off |", "|---|---|---|---|---|---|---|"]
    for name, entry in results.items():
        for label in ("LiDAR", "LiDAR, mixed pixels", "LiDAR, KISS-ICP"):
            st, ca = entry[label]["standing"], entry[label]["carried"]
            lines.append(f"| {name} | {label} | {st['holes']:.0%} | {st['rmse']:.3f} | {ca['holes']:.0%} | "
                         f"{ca['rmse']:.3f} | {ca['off']:.1%} |")
    lines += ["", "| course | path m | standing: drift m, tilt deg, yaw deg | "
                  "carried: drift m, tilt deg, yaw deg |", "|---|---|---|---|"]
    for name, entry in results.items():
        kiss = entry["LiDAR, KISS-ICP"]
        st, ca = kiss["standing"], kiss["carried"]
        lines.append(f"| {name} | {kiss['path_m']:.1f} | {st['max_drift']:.3f}, {st['max_tilt_deg']:.2f}, "
                     f"{st['max_yaw_deg']:.2f} | {ca['max_drift']:.3f}, {ca['max_tilt_deg']:.2f}, "
                     f"{ca['max_yaw_deg']:.2f} |")
    if all("stand" in entry for entry in results.values()):
        labels = list(next(iter(results.values()))["stand"])
        lines += ["", "| course | " + " | ".join(labels) + " |", "|---|" + "---|" * len(labels)]
        for name, entry in results.items():
            cells = [", ".join(f"fell at {r['time_s']:.1f} s" if r["fell"] else f"up {r['time_s']:.0f} s"
                               for r in runs)
                     for runs in entry["stand"].values()]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = OneLineErrorParser(prog=PROG, description=__doc__.splitlines()[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--courses", default=",".join(COURSES), help="comma-separated course names")
    p.add_argument("--img-dir", default="docs/img", help="where lidar_<course>.png go")
    p.add_argument("--json", default=None, help="write every number here")
    p.add_argument("--seed", type=int, default=0, help="the sensor noise's seed")
    p.add_argument("--stand-seconds", type=float, default=10.0, help="rehearsal at each start, s (0: none)")
    p.add_argument("--checkpoint", default="checkpoints/g1_stand_cpu.pt", help="policy for the rehearsals")
    p.add_argument("--stand-seeds", type=int, default=1, help="noise seeds of the LiDAR rehearsals")
    args = p.parse_args(argv)
    courses = [c for c in args.courses.split(",") if c]
    unknown = [c for c in courses if c not in COURSES]
    if unknown or not courses:
        fail(PROG, f"--courses: unknown course(s) {unknown}; choose from {list(COURSES)}")
    if args.stand_seconds < 0 or args.stand_seeds < 1:
        fail(PROG, f"--stand-seconds must be >= 0 and --stand-seeds >= 1, got {args.stand_seconds}, "
                   f"{args.stand_seeds}")
    if args.stand_seconds and not Path(args.checkpoint).is_file():
        fail(PROG, f"--checkpoint {args.checkpoint!r} not found")

    from glad_rl.deploy import export_policy, rehearse
    from glad_rl.deploy.lidar.courses import carry_along
    from glad_rl.envs.terrain.real_courses import make_real_course

    results: dict = {}
    if args.json and Path(args.json).is_file():  # runs may be split by course: keep the others
        results = json.loads(Path(args.json).read_text())
    onnx = None
    if args.stand_seconds:
        onnx = export_policy(args.checkpoint, Path(tempfile.mkdtemp()) / "policy.onnx").onnx_path
    for name in courses:
        course = make_real_course(name)
        x0 = course.spawn_pose[0]
        mid = 2.0 + (course.start_x + 0.3 - x0) / 0.5  # the base 0.3 m into the course
        times = {"standing at the start": 2.0, "carried 0.3 m into the course": mid}
        entry, snaps = {}, {moment: {} for moment in times}
        for label, kw in (("LiDAR", {}), ("LiDAR, mixed pixels", {"mixed_pixels": True}),
                          ("LiDAR, KISS-ICP", {"odometry": "kiss"})):
            run = carry_along(course, seed=args.seed, snapshot_t=times, **kw)
            entry[label] = {"standing": run.pooled(moving=False), "carried": run.pooled(moving=True),
                            "path_m": float(course.finish_x - x0)}
            for moment in times:
                true_map, lidar_map = run.snapshots[moment]
                snaps[moment].setdefault("true", true_map)
                if label != "LiDAR, KISS-ICP":
                    snaps[moment][label] = lidar_map
            print(f"{name:9s} {label:20s} standing {entry[label]['standing']} "
                  f"carried {entry[label]['carried']}", flush=True)
        draw(name, snaps, Path(args.img_dir) / f"lidar_{name}.png")
        if onnx is not None:
            entry["stand"] = {}
            for label, lidar in (("true map", None), ("LiDAR", {}),
                                 ("LiDAR, mixed pixels", {"mixed_pixels": True}),
                                 ("LiDAR, KISS-ICP", {"odometry": "kiss"})):
                entry["stand"][label] = []
                for seed in range(1 if lidar is None else args.stand_seeds):
                    r = rehearse(onnx, command=(0.0, 0.0, 0.0), seconds=args.stand_seconds,
                                 terrain=course.grid, spawn_xy=course.spawn_pose[:2],
                                 perception="truth" if lidar is None else "lidar",
                                 lidar=None if lidar is None else {**lidar, "seed": seed})
                    entry["stand"][label].append({"fell": r.fell, "time_s": r.time_s, "drift_m": float(
                        (r.distance_x**2 + r.lateral_y**2) ** 0.5), "holes": float(r.hole_fraction.mean())})
                    print(f"{name:9s} stand {label:20s} seed {seed} {entry['stand'][label][-1]}", flush=True)
        entry["snapshots"] = {moment: {label: m[..., 2].tolist() for label, m in maps.items()}
                              for moment, maps in snaps.items()}
        results[name] = entry
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps(results, indent=1))
    print(markdown_tables({name: results[name] for name in COURSES if name in results}))


if __name__ == "__main__":
    main()
