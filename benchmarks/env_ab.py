"""A/B of env settings in one process: alternating runs, ms per ``step_and_maybe_reset``.

``python benchmarks/env_ab.py --backend warp --device cuda --num-envs 1024,4096 \\
    --variant eager: --variant compiled:compile_math=1 --out results/``

Each ``--variant NAME:FIELD=VALUE,...`` builds ``make_env(backend, num_envs, stage, device=device, seed=0,
**overrides)`` (any :class:`~glad_rl.envs.config.EnvConfig` field; values parsed as Python literals). The
variants run in turn ``--rounds`` times, so drift of the machine hits all of them alike; each run steps a
fixed seeded random action for ``--warmup`` untimed steps (which pay any compile) and ``--repeats`` x
``--steps`` timed ones (median). Prints the medians per variant and writes ``env_ab.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import ast
import json
import statistics
import time
from pathlib import Path

import torch

from glad_rl.envs import make_env


def parse_variant(text: str) -> tuple[str, dict]:
    """``"name:a=1,b=True"`` -> ``("name", {"a": 1, "b": True})``."""
    name, _, spec = text.partition(":")
    if not name:
        raise argparse.ArgumentTypeError(f"variant needs a name before ':', got {text!r}")
    overrides = {}
    for item in filter(None, spec.split(",")):
        key, eq, value = item.partition("=")
        if not eq:
            raise argparse.ArgumentTypeError(f"expected FIELD=VALUE in variant {text!r}, got {item!r}")
        overrides[key.strip()] = ast.literal_eval(value.strip())
    return name, overrides


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def time_env(env, steps: int, warmup: int, repeats: int) -> tuple[float, list[float]]:
    """(median, runs) ms per ``step_and_maybe_reset`` under a fixed seeded N(0, 0.3) action."""
    gen = torch.Generator(device=env.device).manual_seed(0)
    action = 0.3 * torch.randn(env.num_envs, 29, device=env.device, generator=gen)
    td = env.reset()
    td["action"] = action
    for _ in range(warmup):
        _, td = env.step_and_maybe_reset(td)
        td["action"] = action
    runs = []
    for _ in range(repeats):
        _sync(env.device)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(td)
            td["action"] = action
        _sync(env.device)
        runs.append(1e3 * (time.perf_counter() - t0) / steps)
    return statistics.median(runs), runs


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--backend", default="cpu")
    p.add_argument("--device", default="cpu")
    p.add_argument("--stage", type=int, default=2)
    p.add_argument("--terrain", default=None, help="None: the stage's curriculum layout; 'flat', 'a'..'d'")
    p.add_argument("--num-envs", default="1024,4096", help="comma-separated env counts")
    p.add_argument("--variant", type=parse_variant, action="append", required=True,
                   help="NAME:FIELD=VALUE,... (repeatable; 'NAME:' = defaults)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args(argv)
    device = torch.device(a.device)
    results = []
    for n in [int(x) for x in a.num_envs.split(",")]:
        runs: dict[str, list[float]] = {name: [] for name, _ in a.variant}
        for _ in range(a.rounds):
            for name, overrides in a.variant:
                env = make_env(backend=a.backend, num_envs=n, stage=a.stage, terrain=a.terrain,
                               device=a.device, seed=0, **overrides)
                ms, _ = time_env(env, a.steps, a.warmup, a.repeats)
                env.close()
                runs[name].append(ms)
                print(f"[{n} envs] {name:16s} {ms:8.2f} ms/step {n / ms * 1e3:10.0f} env steps/s", flush=True)
        for name, overrides in a.variant:
            med = statistics.median(runs[name])
            results.append({"num_envs": n, "variant": name, "overrides": overrides, "ms_per_step": med,
                            "env_steps_per_s": n / med * 1e3, "runs_ms": runs[name]})
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else "CPU"
    print(f"\n{a.backend} backend, stage {a.stage}, {card}")
    print(f"{'envs':>6} {'variant':>16} {'ms/step':>9} {'env steps/s':>12}  runs (ms)")
    for r in results:
        runs_ms = ", ".join(f"{x:.2f}" for x in r["runs_ms"])
        print(f"{r['num_envs']:>6} {r['variant']:>16} {r['ms_per_step']:>9.2f} "
              f"{r['env_steps_per_s']:>12.0f}  {runs_ms}")
    if a.out:
        a.out.mkdir(parents=True, exist_ok=True)
        meta = {"backend": a.backend, "device": a.device, "card": card, "stage": a.stage,
                "terrain": a.terrain, "torch": torch.__version__, "date": time.strftime("%Y-%m-%d")}
        (a.out / "env_ab.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))


if __name__ == "__main__":
    main()
