"""Does a speed knob change learning? Same seed, same iterations, the knob off and on, plus a second seed
with it off for the seed-to-seed spread; per-iteration reward per step and episode length overlaid.

    python benchmarks/learning_ab.py --knob amp --iterations 150 --num-envs 16 --out runs/ab_amp

Each run is ``recipes/ppo_glad.py``'s trainer on flat ground (``--preset``, default walk). Writes
``ab.json`` (per-run curves, and the mean absolute difference between the A and B curves next to the
one between the two A seeds) and ``ab.png`` under ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import statistics
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from glad_rl.envs.config import make_config  # noqa: E402
from glad_rl.training import PPOConfig, build_trainer, small_demo_config  # noqa: E402

CURVES = ("reward_per_step", "episode_length", "lin_vel_error")


def run(seed: int, knob: str, on: bool, args: argparse.Namespace) -> dict[str, list[float]]:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = small_demo_config(num_envs=args.num_envs, iterations=args.iterations, seed=seed, out=tmp,
                                checkpoint_every=10**9, backend=args.backend, device=args.device,
                                env=make_config(1, args.preset),
                                ppo=dataclasses.replace(PPOConfig(), **{knob: on}))
        trainer = build_trainer(cfg, logger=None)
        trainer.logger = None
        curves: dict[str, list[float]] = {k: [] for k in CURVES}

        def record(_, metrics):
            for k in CURVES:
                curves[k].append(metrics[k])

        trainer.train(progress=args.progress, on_iteration=record)
    return curves


def mean_abs_diff(a: list[float], b: list[float], window: int) -> float:
    """Mean |a - b| of the two curves after a moving average over ``window`` iterations (NaNs skipped)."""
    def smooth(x):
        out = []
        for i in range(len(x)):
            finite = [v for v in x[max(0, i - window + 1):i + 1] if math.isfinite(v)]
            out.append(statistics.fmean(finite) if finite else math.nan)
        return out

    pairs = [(p, q) for p, q in zip(smooth(a), smooth(b), strict=True) if p == p and q == q]
    return statistics.fmean(abs(p - q) for p, q in pairs) if pairs else float("nan")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--knob", choices=("amp", "compile"), default="amp")
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--seeds", default="1,2", help="A seeds (the first also runs B)")
    p.add_argument("--preset", default="walk")
    p.add_argument("--backend", default="cpu")
    p.add_argument("--device", default="cpu")
    p.add_argument("--window", type=int, default=10)
    p.add_argument("--progress", action="store_true")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    runs = {f"{args.knob}=off seed {s}": run(s, args.knob, False, args) for s in seeds}
    runs[f"{args.knob}=on seed {seeds[0]}"] = run(seeds[0], args.knob, True, args)
    names = list(runs)
    a0, b = runs[names[0]], runs[names[-1]]
    summary = {k: {"a_vs_b": mean_abs_diff(a0[k], b[k], args.window),
                   "a_vs_a_other_seed": mean_abs_diff(a0[k], runs[names[1]][k], args.window)
                   if len(seeds) > 1 else None} for k in CURVES}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ab.json").write_text(json.dumps(
        {"args": {k: str(v) for k, v in vars(args).items()}, "summary": summary, "runs": runs}, indent=2))
    fig, axes = plt.subplots(1, len(CURVES), figsize=(5 * len(CURVES), 3.5))
    for ax, key in zip(axes, CURVES, strict=True):
        for name, curves in runs.items():
            ax.plot(curves[key], label=name, lw=1.2)
        ax.set_title(key)
        ax.set_xlabel("iteration")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(args.out / "ab.png", dpi=110)
    for k, v in summary.items():
        print(f"{k}: |A - B| {v['a_vs_b']:.4f}   |A seed 1 - A seed 2| {v['a_vs_a_other_seed']}")


if __name__ == "__main__":
    main()
