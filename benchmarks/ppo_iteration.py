"""Time one full PPO iteration (collection + update) per encoder, end to end.

    python benchmarks/ppo_iteration.py --device cuda --backend warp --num-envs 4096 \\
        --encoders glad,ame,ame_gc --out bench_out

Per encoder: build env + trainer, one warm-up iteration (compilation, CUDA graphs, allocator), then
``--repeats`` timed iterations (each synchronised). Prints a table and writes ``ppo_iteration.json``
to ``--out``: seconds per iteration (collect / update / total), env steps per second, and each
encoder's iteration time relative to the first encoder (the paper: GLAD 1.00, AME 1.36, AME-GC 1.50
days of training). On a GPU it also counts the host syncs of one extra rollout
(``torch.cuda.set_sync_debug_mode``), per env step.

The training path is set by flags, so one script times the old and the new path side by side:
``--collector torchrl --generic-reset --check-action`` (torchrl's Collector and its generic
``step_and_maybe_reset``, the per-step action check, fp32 eager: the path before the fused reset) against
the defaults plus ``--amp --compile`` (the lean collector, the fused sync-free reset, bf16 encoders,
compiled networks).
"""

from __future__ import annotations

import argparse
import functools
import json
import platform
import statistics
import tempfile
import time
import warnings
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from glad_rl.modules import ENCODERS
from glad_rl.training import PPOConfig, TrainConfig, build_trainer
from glad_rl.training.build import make_training_env


def bench_encoder(encoder: str, args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        overrides = {"check_action": args.check_action}
        if args.preset:
            overrides["preset"] = args.preset
        cfg = TrainConfig(encoder=encoder, backend=args.backend, device=args.device, num_envs=args.num_envs,
                          stage=args.stage, terrain=args.terrain, iterations=args.repeats + 1, seed=42,
                          out=tmp, env_overrides=overrides,
                          ppo=PPOConfig(steps_per_env=args.steps_per_env, collector=args.collector,
                                        amp=args.amp, compile=args.compile))
        t0 = time.perf_counter()
        env = make_training_env(cfg)
        if args.generic_reset:  # torchrl's own step_and_maybe_reset (host reads of the done flags)
            env.step_and_maybe_reset = functools.partial(EnvBase.step_and_maybe_reset, env)
        trainer = build_trainer(cfg, env=env, logger=None)
        trainer.logger = None
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        trainer.train_iteration()  # warm-up
        warmup_s = time.perf_counter() - t0
        runs = [trainer.train_iteration() for _ in range(args.repeats)]
        syncs = count_syncs(trainer) / args.steps_per_env if args.device.startswith("cuda") else None
    keys = ("collect_time_s", "update_time_s", "iteration_time_s")
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    frames = args.num_envs * args.steps_per_env
    return {"encoder": encoder, "build_s": build_s, "warmup_s": warmup_s, **med,
            "env_steps_per_s": frames / med["iteration_time_s"], "host_syncs_per_step": syncs,
            "iteration_times_s": [r["iteration_time_s"] for r in runs]}


def count_syncs(trainer) -> int:
    """Host syncs during one rollout, counted by torch's CUDA sync debug mode (one warning each)."""
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            trainer.collector.rollout()
        finally:
            torch.cuda.set_sync_debug_mode(0)
    return sum("synchroniz" in str(w.message) for w in caught)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", choices=("cpu", "warp"), default="cpu")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--encoders", default="glad,ame,ame_gc")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--terrain", default=None, help="None: the stage's curriculum layout; or flat")
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--preset", default=None, help="env preset (glad_rl.envs.config.ENV_PRESETS)")
    p.add_argument("--collector", choices=("torchrl", "lean"), default="lean")
    p.add_argument("--amp", action="store_true", help="bf16 autocast of the encoders (PPOConfig.amp)")
    p.add_argument("--compile", action="store_true", help="torch.compile the networks (PPOConfig.compile)")
    p.add_argument("--generic-reset", action="store_true", help="torchrl's generic step_and_maybe_reset")
    p.add_argument("--check-action", action="store_true", help="the env's per-step non-finite action check")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("bench_out"))
    args = p.parse_args()
    encoders = args.encoders.split(",")
    bad = [e for e in encoders if e not in ENCODERS]
    if bad:
        raise ValueError(f"unknown encoders {bad}; valid: {sorted(ENCODERS)}")
    results = [bench_encoder(e, args) for e in encoders]
    ref = results[0]["iteration_time_s"]
    print(f"{'encoder':<16}{'collect s':>11}{'update s':>11}{'iter s':>10}{'steps/s':>12}{'ratio':>8}"
          f"{'syncs/step':>11}")
    for r in results:
        r["ratio_to_first"] = r["iteration_time_s"] / ref
        syncs = "-" if r["host_syncs_per_step"] is None else f"{r['host_syncs_per_step']:.1f}"
        print(f"{r['encoder']:<16}{r['collect_time_s']:>11.3f}{r['update_time_s']:>11.3f}"
              f"{r['iteration_time_s']:>10.3f}{r['env_steps_per_s']:>12.0f}{r['ratio_to_first']:>8.2f}"
              f"{syncs:>11}")
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.processor()
    meta = {"args": {k: str(v) for k, v in vars(args).items()}, "device_name": device_name,
            "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ppo_iteration.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print(f"wrote {args.out / 'ppo_iteration.json'}")


if __name__ == "__main__":
    main()
