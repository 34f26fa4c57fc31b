"""Lean RolloutCollector vs torchrl's Collector on the real env, same policy, same rollout length.

    python benchmarks/collector_overhead.py --device cuda --backend warp --num-envs 4096 --out bench_out

Also times the env alone (``step_and_maybe_reset`` with a constant action) and the policy alone, so
the collector's own overhead per step = collector time - env time - policy time. Prints a table and
writes ``collector_overhead.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.collectors import RolloutCollector, make_torchrl_collector
from glad_rl.envs import make_env
from glad_rl.training.build import g1_actor_critic


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, device, repeats: int) -> float:
    fn()  # warm-up
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    _sync(device)
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default="cpu")
    p.add_argument("--backend", choices=("cpu", "warp"), default="cpu")
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--terrain", default=None, help="None: stage-1 curriculum layout; or flat")
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--rounds", type=int, default=3, help="alternating rounds; the best of each is kept")
    p.add_argument("--out", type=Path, default=Path("bench_out"))
    args = p.parse_args()
    torch.manual_seed(0)
    env = make_env(backend=args.backend, num_envs=args.num_envs, terrain=args.terrain, device=args.device,
                   seed=0)
    dev, T = env.device, args.steps_per_env
    actor, _ = g1_actor_critic("glad", device=dev)

    lean = RolloutCollector(env, actor, T)
    collector = make_torchrl_collector(env, actor, T)
    it = iter(collector)
    # Alternate the two (both step the same env) and keep each one's best round: the 2-core CI box is
    # shared, so the minimum is the least disturbed number.
    lean_s = torchrl_s = float("inf")
    for _ in range(args.rounds):
        lean_s = min(lean_s, timed(lean.rollout, dev, args.repeats) / T)
        torchrl_s = min(torchrl_s, timed(lambda: next(it), dev, args.repeats) / T)
    collector.shutdown()

    root = env.reset()
    action = torch.zeros(env.action_spec.shape, device=dev)

    def env_only():
        nonlocal root
        for _ in range(T):
            root.set("action", action)
            _, root = env.step_and_maybe_reset(root)

    env_s = timed(env_only, dev, args.repeats) / T
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        policy_s = timed(lambda: actor(root.clone()), dev, args.repeats * T)

    rows = {"lean RolloutCollector": lean_s, "torchrl Collector": torchrl_s, "env only": env_s,
            "policy only": policy_s}
    print(f"{args.num_envs} envs, backend {args.backend}, device {dev}; ms per policy step")
    for name, s in rows.items():
        print(f"  {name:<24}{1e3 * s:9.2f}")
    for name in ("lean RolloutCollector", "torchrl Collector"):
        print(f"  {name + ' overhead':<24}{1e3 * (rows[name] - env_s - policy_s):9.2f}")
    args.out.mkdir(parents=True, exist_ok=True)
    result = {"args": {k: str(v) for k, v in vars(args).items()},
              "ms_per_step": {k: 1e3 * v for k, v in rows.items()},
              "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    (args.out / "collector_overhead.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {args.out / 'collector_overhead.json'}")


if __name__ == "__main__":
    main()
