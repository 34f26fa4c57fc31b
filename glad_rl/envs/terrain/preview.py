"""Preview pictures of the terrain: ``python -m glad_rl.envs.terrain.preview --out DIR [--seed 42]``.

Writes ``layout_stage1.png``, ``layout_stage2.png`` (height as colour, levels and types labelled) and
``course_a.png`` .. ``course_d.png`` (one instance each, start and finish lines marked); pictures that
exist already are refused unless ``--force``.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from glad_rl.cli import OneLineErrorParser, one_line_errors  # noqa: E402
from glad_rl.envs.terrain.courses import COURSE_NAMES, make_test_course  # noqa: E402
from glad_rl.envs.terrain.grid import HeightGrid  # noqa: E402
from glad_rl.envs.terrain.layout import TerrainLayout  # noqa: E402
from glad_rl.outputs import FORCE_HELP, refuse_existing  # noqa: E402


def _show(ax, grid: HeightGrid, stride: int, vmin: float, vmax: float):
    x0, x1, y0, y1 = grid.extent
    # Image rows = y, columns = x, y up; colour clipped so pits and tall obstacles do not wash out the rest.
    return ax.imshow(grid.heights[::stride, ::stride].T, origin="lower", extent=(x0, x1, y0, y1),
                     cmap="terrain", vmin=vmin, vmax=vmax, interpolation="nearest")


def plot_layout(layout: TerrainLayout, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(12, 1.2 * layout.num_types + 2))
    image = _show(ax, layout.grid, stride=2, vmin=-1.0, vmax=1.0)
    origins = layout.tile_origins
    ax.set_xticks(origins[:, 0, 0], [f"L{lv}" for lv in range(layout.num_levels)])
    ax.set_yticks(origins[0, :, 1], layout.type_names)
    ax.set_xlabel("curriculum level (x, world m)")
    ax.plot(*origins.reshape(-1, 2).T, "r+", ms=6)
    ax.set_title(f"stage {layout.stage} training layout (seed {layout.seed}); + = spawn platform centres")
    fig.colorbar(image, ax=ax, label="height (m), clipped to [-1, 1]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_course(name: str, seed: int, path: Path) -> None:
    course = make_test_course(name, seed)
    fig, ax = plt.subplots(figsize=(12, 3.2))
    image = _show(ax, course.grid, stride=1, vmin=-1.0, vmax=0.1)
    for x, label in ((course.start_x, "start"), (course.finish_x, "finish")):
        ax.axvline(x, color="r", lw=1)
        ax.text(x, course.grid.extent[3], label, color="r", va="bottom", ha="center")
    ax.plot(course.spawn_pose[0], course.spawn_pose[1], "r>", ms=8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"test course ({name}), seed {seed}", pad=14)
    fig.colorbar(image, ax=ax, label="height (m)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> None:
    prog = "glad_rl.envs.terrain.preview"
    parser = OneLineErrorParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="output folder for the PNGs")
    parser.add_argument("--seed", type=int, default=42, help="terrain seed (paper: 42)")
    parser.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = parser.parse_args(argv)
    layouts = {stage: args.out / f"layout_stage{stage}.png" for stage in (1, 2)}
    courses = {name: args.out / f"course_{name}.png" for name in COURSE_NAMES}
    with one_line_errors(prog):
        if args.out.exists() and not args.out.is_dir():
            raise ValueError(f"--out {args.out} is a file, not a directory; pass a directory")
        refuse_existing("--out", args.out, [*layouts.values(), *courses.values()], args.force)
    args.out.mkdir(parents=True, exist_ok=True)
    for stage, path in layouts.items():
        plot_layout(TerrainLayout(stage, args.seed), path)
    for name, path in courses.items():
        plot_course(name, args.seed, path)
    print(f"wrote previews to {args.out}")


if __name__ == "__main__":
    main()
