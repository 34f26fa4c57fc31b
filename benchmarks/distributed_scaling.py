"""Throughput scaling of data-parallel PPO: the training recipe under torchrun at 1, 2, 4, 8 ranks.

    python benchmarks/distributed_scaling.py --ranks 1,2,4,8 --num-envs 4096 --out bench_out/scaling

Each rank count runs ``torchrun --standalone --nproc-per-node N recipes/ppo_glad.py --distributed``
(``--num-envs`` per rank, so the work grows with N: weak scaling) for
``--iterations`` iterations and reads rank 0's logs: median over the iterations after ``--warmup``
of the iteration time (collect / update / total, s) and of the env steps per second of all ranks.
Speed-up = steps/s over the first rank count's; efficiency = speed-up x first count / N. Rank counts
above the host's GPU count are skipped on CUDA. The environment is passed through (only
``OMP_NUM_THREADS`` defaults to 1, as torchrun does for N > 1), so NCCL's variables (e.g.
``NCCL_NVLS_ENABLE=0`` where NVLink multicast must stay off) hold in every rank. Writes
``scaling.json``.

CPU smoke check (gloo; a functional check, not a scaling measurement):

    python benchmarks/distributed_scaling.py --ranks 1,2 --device cpu --backend cpu --num-envs 4 \\
        --terrain flat --iterations 4 --warmup 1 --out /tmp/scaling
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
import plot_training  # noqa: E402

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_glad.py"
TIMES = ("collect_time_s", "update_time_s", "iteration_time_s", "env_steps_per_s")


def read_scalar(run_dir: Path, name: str) -> list[float]:
    """Values of ``<run>/logs/scalars/<name>.csv`` in iteration order (the header row skipped)."""
    return plot_training.read_scalar(run_dir, name)[1]


def run_ranks(n: int, args: argparse.Namespace) -> dict:
    out = args.out / f"ranks{n}"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(n),
           str(RECIPE), "--distributed", "--paper-scale", "--backend", args.backend, "--device", args.device,
           "--encoder", args.encoder, "--stage", str(args.stage), "--num-envs", str(args.num_envs),
           "--iterations", str(args.iterations), "--checkpoint-every", str(args.iterations),
           "--out", str(out), "--no-progress"]
    if args.terrain:
        cmd += ["--terrain", args.terrain]
    # torchrun sets OMP_NUM_THREADS=1 for N > 1 only; the same for N = 1 keeps the counts comparable.
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    shutil.rmtree(out, ignore_errors=True)  # the CSV logger appends to an earlier run's files
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=args.timeout, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{n} rank(s) failed (exit {proc.returncode}):\n{proc.stdout[-3000:]}\n"
                           f"{proc.stderr[-3000:]}")
    timed = {k: read_scalar(out, k)[args.warmup:] for k in TIMES}
    if not timed["iteration_time_s"]:
        raise ValueError(f"--iterations {args.iterations} leaves no iteration after --warmup {args.warmup}")
    return {"ranks": n, "envs_total": n * args.num_envs, "wall_s": wall,
            **{k: statistics.median(v) for k, v in timed.items()},
            "iteration_times_s": timed["iteration_time_s"]}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ranks", default="1,2,4,8", help="comma-separated rank (GPU) counts")
    p.add_argument("--num-envs", type=int, default=4096, help="envs per rank")
    p.add_argument("--device", default="cuda")
    p.add_argument("--backend", choices=("cpu", "warp"), default="warp")
    p.add_argument("--encoder", default="glad")
    p.add_argument("--stage", type=int, choices=(1, 2), default=1)
    p.add_argument("--terrain", default=None, help="default: the stage's curriculum layout; or flat")
    p.add_argument("--iterations", type=int, default=8)
    p.add_argument("--warmup", type=int, default=3, help="first iterations left out (compile, graphs)")
    p.add_argument("--timeout", type=float, default=900, help="s per rank count")
    p.add_argument("--out", type=Path, default=Path("bench_out/scaling"))
    args = p.parse_args()
    ranks = [int(x) for x in args.ranks.split(",")]
    if args.device.startswith("cuda"):
        gpus = torch.cuda.device_count()
        skipped = [n for n in ranks if n > gpus]
        if skipped:
            print(f"skipping {skipped} rank(s): this host has {gpus} GPU(s)")
        ranks = [n for n in ranks if n <= gpus]
    if not ranks:
        raise SystemExit("no rank count to run")
    rows = []
    for n in ranks:
        rows.append(run_ranks(n, args))
        r = rows[-1]
        print(f"{n} rank(s): {r['env_steps_per_s']:.0f} steps/s, {r['iteration_time_s']:.3f} s/iteration",
              flush=True)
    first = rows[0]
    print(f"\n{'ranks':>5} {'envs':>7} {'collect s':>10} {'update s':>9} {'iter s':>8} {'steps/s':>10} "
          f"{'speed-up':>9} {'effic.':>7}")
    for r in rows:
        r["speedup"] = r["env_steps_per_s"] / first["env_steps_per_s"]  # over the first (smallest) count
        r["efficiency"] = r["speedup"] * first["ranks"] / r["ranks"]
        print(f"{r['ranks']:>5} {r['envs_total']:>7} {r['collect_time_s']:>10.3f} {r['update_time_s']:>9.3f} "
              f"{r['iteration_time_s']:>8.3f} {r['env_steps_per_s']:>10.0f} {r['speedup']:>8.2f}x "
              f"{r['efficiency']:>7.2f}")
    meta = {"host": platform.node(), "torch": torch.__version__, "device": args.device,
            "gpu": torch.cuda.get_device_name(0) if args.device.startswith("cuda") else None,
            "cpu_count": os.cpu_count(), **{k: v for k, v in vars(args).items() if k != "out"}}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "scaling.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2, default=str))
    print(f"wrote {args.out / 'scaling.json'}")


if __name__ == "__main__":
    main()
