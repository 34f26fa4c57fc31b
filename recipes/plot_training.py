"""Training curves from run directories (the CSV logs of recipes/ppo_glad.py), several runs overlaid.

    python recipes/plot_training.py runs/glad runs/ame runs/ame_gc --out curves.png

One panel per metric (default: mean episode return, mean terrain level, env steps per second,
episode length) against the PPO iteration; each run is one line labelled by its directory name
(paper Fig. 6 compares encoders this way). A resumed run that logged an iteration twice keeps the
last value. An existing --out is refused unless --force.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

from glad_rl.cli import OneLineErrorParser, one_line_errors
from glad_rl.outputs import FORCE_HELP, refuse_existing

DEFAULT_METRICS = ("episode_return", "terrain_level", "env_steps_per_s", "episode_length")


def read_scalar(run_dir: Path, name: str) -> tuple[list[int], list[float]]:
    """(iterations, values) of ``<run_dir>/logs/scalars/<name>.csv`` (an ``iteration,value`` header row,
    then one row per logged iteration; files without the header read too); NaN rows (nothing finished)
    dropped."""
    path = Path(run_dir) / "logs" / "scalars" / f"{name}.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{str(path)!r} not found: is {str(run_dir)!r} a CSV-logged run directory?")
    by_step: dict[int, float] = {}
    with path.open() as f:
        for row in csv.reader(f):
            if len(row) == 2 and row[0] != "iteration":  # not the header row
                by_step[int(float(row[0]))] = float(row[1])
    steps = sorted(s for s, v in by_step.items() if math.isfinite(v))
    return steps, [by_step[s] for s in steps]


def plot_panels(curves: dict[str, dict[str, tuple[list[int], list[float]]]], metrics, out: Path,
                title: str | None = None, log_y=(), styles: dict[str, str] | None = None) -> Path:
    """One panel per metric against the PPO iteration, four to a row, one line per label:
    ``curves[label][metric]`` = (iterations, values); metrics in ``log_y`` on a log axis; ``styles`` label ->
    line style."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = min(len(metrics), 4)
    rows = -(-len(metrics) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for ax in axes.flat[len(metrics):]:
        ax.set_visible(False)
    for ax, name in zip(axes.flat[:len(metrics)], metrics, strict=True):
        for label, series in curves.items():
            if name in series:
                ax.plot(*series[name], label=label, lw=1, ls=(styles or {}).get(label, "-"))
        ax.set_xlabel("PPO iteration")
        ax.set_title(name.replace("_", " "))
        ax.grid(alpha=0.3)
        if name in log_y:
            ax.set_yscale("log")
    if len(curves) > 1:
        axes[0][0].legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_runs(run_dirs: list[Path], out: Path, metrics=DEFAULT_METRICS) -> Path:
    if not run_dirs:
        raise ValueError("give at least one run directory")
    curves = {Path(run).name: {name: read_scalar(run, name) for name in metrics} for run in run_dirs}
    return plot_panels(curves, metrics, out)


def main(argv: list[str] | None = None) -> Path:
    prog = "plot_training.py"
    p = OneLineErrorParser(prog=prog, description=__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, help="run directories (--out of ppo_glad.py)")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--metrics", default=",".join(DEFAULT_METRICS), help="comma-separated scalar names")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    # FileNotFoundError: a folder that is not a CSV-logged run, a metric it did not log
    with one_line_errors(prog, FileNotFoundError):
        refuse_existing("--out", args.out, [args.out], args.force)
        out = plot_runs(args.runs, args.out, tuple(args.metrics.split(",")))
    print(f"wrote {out}")
    return out


if __name__ == "__main__":
    main()
