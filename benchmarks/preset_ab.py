"""One preset at two revisions of the code: same command, same seeds, the per-term rewards, episode length,
fall rate and tracking error side by side (and their curves overlaid).

    python benchmarks/preset_ab.py --old 9f8dd68 --seeds 1 2 --iterations 200 --num-envs 16 --out runs/ab_walk

Each run is the recipe's demo config (flat ground) with ``--preset`` in a subprocess whose ``glad_rl`` is a
git worktree of ``--old`` / ``--new`` (default: this tree); ``--override FIELD=VALUE`` changes the new
side. Writes ``ab.json`` (means over the last ``--last`` iterations of every logged scalar and reward term,
per run) and ``ab.png`` under ``--out``, and prints a Markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
from plot_training import plot_panels, read_scalar  # noqa: E402

from glad_rl.cli import parse_field_value  # noqa: E402

CURVES = ("episode_length", "fall_rate", "lin_vel_error", "reward_per_step")


def read_scalars(run: Path) -> dict[str, tuple[list[int], list[float]]]:
    """Logged scalar name (reward terms as ``reward_terms/<name>``) -> (iterations, finite values)."""
    base = run / "logs" / "scalars"
    names = [str(p.relative_to(base).with_suffix("")) for p in base.rglob("*.csv")]
    return {name: read_scalar(run, name) for name in names}


def mean(values: list[float]) -> float:
    return statistics.fmean(values) if values else math.nan


#: Trains one run in a subprocess whose ``glad_rl`` is the tree's: the recipe's no-flag demo config (flat
#: ground) with the run's num_envs, iterations, seed and env overrides (as a typed env config where the
#: tree's TrainConfig has one, as its env_overrides dict before that).
_DRIVER = """
import dataclasses, json, sys
from glad_rl.training import TrainConfig, build_trainer, small_demo_config
a = json.loads(sys.argv[1])
overrides = dict(a["env_overrides"])
if "env" in {f.name for f in dataclasses.fields(TrainConfig)}:
    from glad_rl.envs.config import make_config
    env = {"env": make_config(1, overrides.pop("preset", "paper"), **overrides)}
else:
    env = {"env_overrides": overrides}
cfg = small_demo_config(num_envs=a["num_envs"], iterations=a["iterations"], seed=a["seed"], out=a["out"],
                        checkpoint_every=10**6, **env)
build_trainer(cfg).train(progress=False)
"""


def train(tree: Path, seed: int, out: Path, overrides: dict, args: argparse.Namespace) -> None:
    env = {**os.environ, "PYTHONPATH": f"{tree}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
           "OMP_NUM_THREADS": "1"}
    run = {"num_envs": args.num_envs, "iterations": args.iterations, "seed": seed, "out": str(out),
           "env_overrides": {"preset": args.preset, **overrides}}
    print(f"{tree}: {json.dumps(run)}", flush=True)
    subprocess.run([sys.executable, "-c", _DRIVER, json.dumps(run)], env=env, check=True, cwd=tree)



def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True, help="git revision of the old code")
    p.add_argument("--new", default=None, help="git revision of the new code (default: this working tree)")
    p.add_argument("--preset", default="walk")
    p.add_argument("--override", type=parse_field_value, action="append", default=[],
                   help="FIELD=VALUE: an env config override of the new side (repeatable)")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    p.add_argument("--iterations", type=int, default=200)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--last", type=int, default=50, help="iterations the table averages over")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, float]] = {}
    curves: dict[str, dict[str, tuple[list[int], list[float]]]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"old": Path(tmp) / "old", "new": Path(tmp) / "new" if args.new else ROOT}
        for label, rev in (("old", args.old), ("new", args.new)):
            if rev is not None:
                add = ["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(trees[label]), rev]
                subprocess.run(add, check=True)
        try:
            for label, tree in trees.items():
                for seed in args.seeds:
                    name = f"{label}_s{seed}"
                    run = args.out / name
                    if not (run / "checkpoints" / "last.pt").is_file():
                        train(tree, seed, run, dict(args.override) if label == "new" else {}, args)
                    scalars = read_scalars(run)
                    curves[name] = {k: scalars[k] for k in CURVES if k in scalars}
                    results[name] = {k: mean(v[-args.last:]) for k, (_, v) in sorted(scalars.items())}
                    results[name].update({f"{k} (first {args.last})": mean(scalars[k][1][:args.last])
                                          for k in CURVES if k in scalars})
        finally:
            for tree in trees.values():
                if tree != ROOT:
                    subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                                   check=False)
    (args.out / "ab.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                   "last_means": results}, indent=2))
    styles = {name: "-" if name.startswith("new") else "--" for name in curves}
    plot_panels(curves, CURVES, args.out / "ab.png", styles=styles)
    shown = (*CURVES, "reward_terms")
    keys = sorted({k for r in results.values() for k in r if k.split(" ")[0].split("/")[0] in shown})
    print(f"| scalar (mean of the last {args.last} iterations, or the first) | " + " | ".join(results) + " |")
    print("|---|" + "---:|" * len(results))
    for key in keys:
        cells = [f"{results[n][key]:.4g}" if key in results[n] else "–" for n in results]
        print(f"| {key} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
