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
compiled networks). ``--collector torchrl`` against ``lean`` alone is the collectors' overhead
(``collect_time_s``).

``--count-reads`` also counts, during one more rollout, every tensor -> Python read (``bool``, ``item``,
``tolist``, ``int``, ``float``, ``nonzero``; each a host sync on a GPU) per env step and where it comes
from, on any device. The CPU count of docs/BENCHMARKS.md ("Host reads per env step") runs the GPU's reset
mode on the CPU backend with short episodes, so that resets happen:

    python benchmarks/ppo_iteration.py --num-envs 16 --encoders glad --stage 1 --terrain flat --repeats 1 \
        --branch-free-reset --env-override episode_length_s=0.5 --count-reads \
        [--collector torchrl [--generic-reset --check-action]] --out DIR

(the CPU backend's numpy hand-off of the physics state is not a read of a device value and is not
counted).
"""

from __future__ import annotations

import argparse
import ast
import collections
import functools
import json
import platform
import statistics
import tempfile
import time
import traceback
import warnings
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from glad_rl.envs.config import make_config
from glad_rl.modules import ENCODERS
from glad_rl.training import PPOConfig, TrainConfig, build_trainer
from glad_rl.training.build import make_training_env


def bench_encoder(encoder: str, args: argparse.Namespace) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env_cfg = make_config(args.stage, args.preset or "paper", **dict(args.env_override))
        cfg = TrainConfig(encoder=encoder, backend=args.backend, device=args.device, num_envs=args.num_envs,
                          terrain=args.terrain, iterations=args.repeats + 1, seed=42, out=tmp, env=env_cfg,
                          ppo=PPOConfig(steps_per_env=args.steps_per_env, collector=args.collector,
                                        amp=args.amp, compile=args.compile))
        t0 = time.perf_counter()
        env = make_training_env(cfg)
        getattr(env, "base_env", env).cfg.check_action = args.check_action  # the training env's: off
        if args.generic_reset:  # torchrl's own step_and_maybe_reset (host reads of the done flags)
            env.step_and_maybe_reset = functools.partial(EnvBase.step_and_maybe_reset, env)
        if args.branch_free_reset:  # the GPU's reset mode (the default off the CPU)
            getattr(env, "base_env", env).branch_free_reset = True
        trainer = build_trainer(cfg, env=env, logger=None)
        trainer.logger = None
        build_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        trainer.train_iteration()  # warm-up
        warmup_s = time.perf_counter() - t0
        runs = [trainer.train_iteration() for _ in range(args.repeats)]
        syncs = count_syncs(trainer) / args.steps_per_env if args.device.startswith("cuda") else None
        reads = count_reads(trainer) if args.count_reads else None
    keys = ("collect_time_s", "update_time_s", "iteration_time_s")
    med = {k: statistics.median(r[k] for r in runs) for k in keys}
    frames = args.num_envs * args.steps_per_env
    return {"encoder": encoder, "build_s": build_s, "warmup_s": warmup_s, **med,
            "env_steps_per_s": frames / med["iteration_time_s"], "host_syncs_per_step": syncs,
            "iteration_times_s": [r["iteration_time_s"] for r in runs],
            **({} if reads is None else {"host_reads_per_step": sum(reads.values()),
                                         "host_read_sites": reads})}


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


READS = ("__bool__", "item", "tolist", "__int__", "__float__", "nonzero")


def count_reads(trainer) -> dict[str, float]:
    """Tensor -> Python reads per env step during one rollout, by ``"method file:line"`` of the caller."""
    sites: collections.Counter[str] = collections.Counter()
    originals = {name: getattr(torch.Tensor, name) for name in READS}

    def counted(name, orig):
        def read(tensor, *a, **kw):
            frame = traceback.extract_stack(limit=2)[0]
            where = frame.filename.split("site-packages/")[-1].split("/glad_rl/")[-1]
            sites[f"{name} {where}:{frame.lineno}"] += 1
            return orig(tensor, *a, **kw)
        return read

    for name, orig in originals.items():
        setattr(torch.Tensor, name, counted(name, orig))
    try:
        trainer.collector.rollout()
    finally:
        for name, orig in originals.items():
            setattr(torch.Tensor, name, orig)
    steps = trainer.cfg.ppo.steps_per_env
    return {k: v / steps for k, v in sites.most_common()}


def parse_override(text: str) -> tuple[str, object]:
    """``"episode_length_s=0.5"`` -> ``("episode_length_s", 0.5)`` (the value as a Python literal)."""
    key, eq, value = text.partition("=")
    if not eq or not key:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        return key.strip(), ast.literal_eval(value.strip())
    except (ValueError, SyntaxError):
        return key.strip(), value.strip()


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
    p.add_argument("--branch-free-reset", action="store_true",
                   help="the env's GPU reset mode (a masked reset every step) on any device")
    p.add_argument("--env-override", type=parse_override, action="append", default=[], metavar="FIELD=VALUE",
                   help="an EnvConfig field for make_env (repeatable), e.g. episode_length_s=0.5")
    p.add_argument("--count-reads", action="store_true",
                   help="count the tensor -> Python reads of one more rollout per env step, with their sites")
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
    for r in results:
        if "host_reads_per_step" in r:
            print(f"{r['encoder']}: {r['host_reads_per_step']:.2f} host reads per env step")
            for site, n in r["host_read_sites"].items():
                print(f"    {n:5.2f}  {site}")
    device_name = torch.cuda.get_device_name() if args.device.startswith("cuda") else platform.processor()
    meta = {"args": {k: str(v) for k, v in vars(args).items()}, "device_name": device_name,
            "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "ppo_iteration.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))
    print(f"wrote {args.out / 'ppo_iteration.json'}")


if __name__ == "__main__":
    main()
