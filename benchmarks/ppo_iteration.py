"""Time one full PPO iteration (collection + update) per encoder, end to end.

    python benchmarks/ppo_iteration.py --device cuda --backend warp --num-envs 4096 \\
        --encoders glad,ame,ame_gc --out bench_out

Per encoder: build env + trainer, one warm-up iteration (compilation, CUDA graphs, allocator), then
``--repeats`` timed iterations (each synchronised). Prints a table and writes ``ppo_iteration.json``
to ``--out``: seconds per iteration (collect / update / total), env steps per second, and each
encoder's iteration time relative to the first encoder (the paper: GLAD 1.00, AME 1.36, AME-GC 1.50
days of training).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

from glad_rl.modules import ENCODERS
from glad_rl.training import PPOConfig, TrainConfig, build_trainer


def bench_encoder(encoder: str, args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(encoder=encoder, backend=args.backend, device=args.device, num_envs=args.num_envs,
                          stage=args.stage, terrain=args.terrain, iterations=args.repeats + 1, seed=42,
                          out=tmp, ppo=PPOConfig(steps_per_env=args.steps_per_env))
        t0 = time.perf_counter()
        trainer = build_trainer(cfg, logger=None)
        trainer.logger = None
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        trainer.train_iteration()  # warm-up
        warmup_s = time.perf_counter() - t0
        runs = [trainer.train_iteration() for _ in range(args.repeats)]
    keys = ("collect_time_s", "update_time_s", "iteration_time_s")
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    frames = args.num_envs * args.steps_per_env
    return {"encoder": encoder, "build_s": build_s, "warmup_s": warmup_s, **med,
            "env_steps_per_s": frames / med["iteration_time_s"],
            "iteration_times_s": [r["iteration_time_s"] for r in runs]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", choices=("cpu", "warp"), default="cpu")
    p.add_argument("--num-envs", type=int, default=4)
    p.add_argument("--encoders", default="glad,ame,ame_gc")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--terrain", default=None, help="None: the stage's curriculum layout; or flat")
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=Path("bench_out"))
    args = p.parse_args()
    encoders = args.encoders.split(",")
    bad = [e for e in encoders if e not in ENCODERS]
    if bad:
        raise ValueError(f"unknown encoders {bad}; valid: {sorted(ENCODERS)}")
    results = [bench_encoder(e, args) for e in encoders]
    ref = results[0]["iteration_time_s"]
    print(f"{'encoder':<16}{'collect s':>11}{'update s':>11}{'iter s':>10}{'steps/s':>12}{'ratio':>8}")
    for r in results:
        r["ratio_to_first"] = r["iteration_time_s"] / ref
        print(f"{r['encoder']:<16}{r['collect_time_s']:>11.3f}{r['update_time_s']:>11.3f}"
              f"{r['iteration_time_s']:>10.3f}{r['env_steps_per_s']:>12.0f}{r['ratio_to_first']:>8.2f}")
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.processor()
    meta = {"args": {k: str(v) for k, v in vars(args).items()}, "device_name": device_name,
            "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ppo_iteration.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print(f"wrote {args.out / 'ppo_iteration.json'}")


if __name__ == "__main__":
    main()
