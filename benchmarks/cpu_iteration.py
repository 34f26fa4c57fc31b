"""Where one CPU PPO iteration goes: collection against update, and the update's parts (GAE, the minibatch
losses' forward, backward, optimiser step), with torch.profiler's top operators.

    python benchmarks/cpu_iteration.py --num-envs 64 --steps-per-env 24 --out runs/cpu_iteration

The trainer is ``recipes/ppo_glad.py``'s (GLAD, stage 1, flat ground, ``--preset``, default stand). One
warm-up iteration, then ``--repeats`` timed ones; medians per phase in ``cpu_iteration.json`` and the top
operators of one profiled update in ``profile.txt`` under ``--out``, and the actor's forward pass alone
(ms per sample at the collector's batch). Also prints a checksum of the parameters after the timed
iterations: two code versions that are bit-identical print the same one.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import torch

from glad_rl.envs.config import make_config
from glad_rl.training import PPOConfig, build_trainer, small_demo_config


def timed_update(trainer) -> dict[str, float]:
    """One iteration with the update's phases timed by wrapping the trainer's own methods."""
    spent = {"gae": 0.0, "loss_forward": 0.0, "backward": 0.0, "optimizer": 0.0}
    gae, loss, opt_step = trainer.gae.forward, trainer.compute_loss, trainer.optimizer.step

    def clock(name, fn):
        def run(*a, **k):
            t = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                spent[name] += time.perf_counter() - t
        return run

    backward = torch.Tensor.backward
    trainer.gae.forward = clock("gae", gae)
    trainer.compute_loss = clock("loss_forward", loss)
    trainer.optimizer.step = clock("optimizer", opt_step)
    torch.Tensor.backward = clock("backward", backward)
    try:
        m = trainer.train_iteration()
    finally:
        trainer.gae.forward, trainer.compute_loss, trainer.optimizer.step = gae, loss, opt_step
        torch.Tensor.backward = backward
    return {"collect": m["collect_time_s"], "update": m["update_time_s"], "iteration": m["iteration_time_s"],
            **spent}


def actor_forward_ms(trainer, calls: int = 10) -> float:
    """Median ms per sample of the actor's no-grad forward pass on one env step's batch (the collector's)."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    td = trainer.env.reset()
    times = []
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        trainer.policy(td.clone())
        for _ in range(calls):
            t = time.perf_counter()
            trainer.policy(td.clone())
            times.append(time.perf_counter() - t)
    return statistics.median(times) / td.shape[0] * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--preset", default="stand")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = small_demo_config(num_envs=args.num_envs, iterations=10**6, seed=1, out=tmp,
                                env=make_config(1, args.preset),
                                ppo=PPOConfig(steps_per_env=args.steps_per_env))
        trainer = build_trainer(cfg, logger=None)
        trainer.train_iteration()  # warm-up
        runs = [timed_update(trainer) for _ in range(args.repeats)]
        from torch.profiler import ProfilerActivity, profile

        batch = trainer.collector.rollout()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            trainer.update(batch)
        actor_ms = actor_forward_ms(trainer)
        trainer.env.close()
    medians = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    checksum = sum(float(q.detach().double().sum()) for q in trainer.optimizer.param_groups[0]["params"])
    result = {"num_envs": args.num_envs, "steps_per_env": args.steps_per_env, "preset": args.preset,
              "threads": torch.get_num_threads(), "repeats": args.repeats, "median_s": medians,
              "param_checksum": checksum, "actor_forward_ms_per_sample": actor_ms}
    (args.out / "cpu_iteration.json").write_text(json.dumps(result, indent=2) + "\n")
    table = prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=25)
    (args.out / "profile.txt").write_text(table)
    samples = args.num_envs * args.steps_per_env
    print(f"{samples} samples per iteration, {torch.get_num_threads()} torch thread(s), "
          f"median of {args.repeats}:")
    for k, v in medians.items():
        print(f"  {k:13s} {v:7.3f} s")
    print(f"  actor forward {actor_ms:.3f} ms per sample (batch {args.num_envs}, median of 10)")
    print(f"parameter checksum {checksum:.10e}")


if __name__ == "__main__":
    main()
