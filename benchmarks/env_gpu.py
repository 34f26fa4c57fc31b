"""Env policy steps/s on the warp backend vs raw graph-captured ``mujoco_warp.step``, with a profile.

``python benchmarks/env_gpu.py --num-envs 1024,4096,8192 --out results/``  (GPU, ~5 min incl. compile)
``python benchmarks/env_gpu.py --device cpu --num-envs 4 --steps 5 --out /tmp/b``  (smoke test)

For each env count: ``make_env(backend="warp", stage=2)`` (the stage-2 curriculum terrain by default;
``--stage`` and ``--terrain flat`` pick others; full actor and critic observations, rewards,
terminations, resets, randomisation) is stepped with
``step_and_maybe_reset`` under a fixed seeded random action. In the same run, on the same compiled
model and data (the env's own backend), the ``substeps`` physics steps of a policy step are captured
in one CUDA graph and replayed alone: the physics ceiling. Also reported: the share of env time inside
``backend.step`` (CUDA events around it), the top kernels / ops of a short ``torch.profiler`` trace,
and the contact-buffer peaks (``peak_nacon`` of ``naconmax``, ``peak_nefc`` of ``njmax``), so
``nconmax`` / ``njmax`` can be tuned. Medians of ``--repeats`` timed blocks. JSON to ``--out``.

A/B of env settings: each ``--variant NAME:FIELD=VALUE,...`` (repeatable; any
:class:`~glad_rl.envs.config.EnvConfig` field, values as Python literals; ``NAME:`` = the defaults) is
measured in turn, ``--rounds`` times, in one process, so drift of the machine hits all of them alike;
the printed table gives each variant's median over the rounds (the profile is taken in the first round):

``python benchmarks/env_gpu.py --num-envs 1024,4096 --variant eager: --variant compiled:compile_math=True
--rounds 2 --out results/``
"""

from __future__ import annotations

import argparse
import ast
import functools
import json
import platform
import statistics
import time
from pathlib import Path

import torch
from torchrl.envs import EnvBase

from glad_rl.envs import make_env


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, n: int, device: torch.device) -> float:
    """Wall seconds of ``n`` calls of ``fn`` (device synchronised before and after)."""
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    _sync(device)
    return time.perf_counter() - t0


class _PhysicsTimer:
    """Wraps ``backend.step`` and sums its device time (CUDA events; wall time on the CPU)."""

    def __init__(self, backend, device: torch.device):
        self.backend, self.device, self.inner = backend, device, backend.step
        self.pairs: list = []
        backend.step = self

    def __call__(self, ctrl, held=None):
        if self.device.type == "cuda":
            start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start.record()
            self.inner(ctrl, held)
            end.record()
            self.pairs.append((start, end))
        else:
            t0 = time.perf_counter()
            self.inner(ctrl, held)
            self.pairs.append(time.perf_counter() - t0)

    def seconds(self) -> float:
        _sync(self.device)
        if self.device.type == "cuda":
            return sum(s.elapsed_time(e) for s, e in self.pairs) / 1e3
        return sum(self.pairs)

    def restore(self) -> None:
        self.backend.step = self.inner


def parse_variant(text: str) -> tuple[str, dict]:
    """``"name:a=1,b=True,c=('x', 'y')"`` -> ``("name", {"a": 1, "b": True, "c": ("x", "y")})``: the part
    after the colon is read as Python keyword arguments, so a value may hold commas (a tuple)."""
    name, _, spec = text.partition(":")
    if not name:
        raise argparse.ArgumentTypeError(f"variant needs a name before ':', got {text!r}")
    try:
        call = ast.parse(f"f({spec})", mode="eval").body
        if call.args or any(kw.arg is None for kw in call.keywords):
            raise ValueError("only FIELD=VALUE items")
        return name, {kw.arg: ast.literal_eval(kw.value) for kw in call.keywords}
    except (SyntaxError, ValueError) as e:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE,... (Python literals) in variant {text!r}: "
                                         f"{e}") from None


def bench(num_envs: int, steps: int, warmup: int, repeats: int, device: torch.device, profile_steps: int,
          profile_path: Path | None, stage: int = 2, terrain: str | None = None, generic_reset: bool = False,
          overrides: dict | None = None, close: bool = False) -> dict:
    """One env count: env vs raw physics, physics share, buffer peaks; a profile unless ``profile_path`` is
    None."""
    import mujoco_warp as mjw
    import warp as wp

    t_build = time.perf_counter()
    env = make_env(backend="warp", num_envs=num_envs, stage=stage, terrain=terrain, device=str(device),
                   seed=0, **(overrides or {}))
    if generic_reset:  # torchrl's step_and_maybe_reset (host reads of the done flags) + the action check
        env.step_and_maybe_reset = functools.partial(EnvBase.step_and_maybe_reset, env)
    else:
        env.cfg.check_action = False  # as the training env is built
    backend = env.backend
    gen = torch.Generator(device=device).manual_seed(0)
    action = 0.3 * torch.randn(num_envs, env.action_spec.shape[-1], generator=gen, device=device)
    td = env.reset()

    def env_step():
        nonlocal td
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)

    for _ in range(warmup):  # first calls compile kernels and capture the graphs
        env_step()
    _sync(device)
    build_s = time.perf_counter() - t_build

    env_s, physics_share = [], []
    for _ in range(repeats):
        timer = _PhysicsTimer(backend, device)
        env_s.append(_timed(env_step, steps, device))
        physics_share.append(timer.seconds() / env_s[-1])
        timer.restore()

    # Raw physics: the env's compiled model and data, ``substeps`` mujoco_warp.step in one graph.
    m, d = backend._m, backend._d

    def substeps():
        for _ in range(backend.substeps):
            mjw.step(m, d)

    with wp.ScopedDevice(str(backend._wp_device)):
        if device.type == "cuda":
            with wp.ScopedCapture() as capture:
                substeps()

            def raw_step():
                wp.capture_launch(capture.graph)
        else:
            raw_step = substeps
        raw_step()
        raw_s = [_timed(raw_step, steps, device) for _ in range(repeats)]

    profile_rows = None if profile_path is None else _profile(env_step, profile_steps, device, profile_path)
    backend.check_overflow()
    env_t, raw_t = statistics.median(env_s), statistics.median(raw_s)
    result = {
        "num_envs": num_envs, "substeps": backend.substeps, "steps": steps, "repeats": repeats,
        "env_policy_steps_per_s": num_envs * steps / env_t,
        "raw_policy_steps_per_s": num_envs * steps / raw_t,
        "raw_world_substeps_per_s": num_envs * steps * backend.substeps / raw_t,
        "env_over_raw": raw_t / env_t,
        "physics_share_of_env_time": statistics.median(physics_share),
        "env_step_ms": 1e3 * env_t / steps, "raw_step_ms": 1e3 * raw_t / steps,
        "build_and_warmup_s": build_s,
        "nconmax": backend.nconmax, "njmax": backend.njmax, "naconmax": backend.naconmax,
        "peak_nacon": backend.peak_nacon, "peak_nefc": backend.peak_nefc,
        "overflow_count": backend.overflow_count, "solver_limit_count": backend.solver_limit_count,
        "hfield_cap_count": backend.hfield_cap_count,
        "profile_top": profile_rows,
    }
    if close:  # an A/B builds one env per variant and round
        env.close()
    return result


def _profile(env_step, n: int, device: torch.device, path: Path) -> list[dict]:
    """``torch.profiler`` over ``n`` env steps; the table goes to ``path``, the top 10 rows are returned."""
    activities = [torch.profiler.ProfilerActivity.CPU]
    if device.type == "cuda":
        activities.append(torch.profiler.ProfilerActivity.CUDA)
    with torch.profiler.profile(activities=activities) as prof:
        for _ in range(n):
            env_step()
        _sync(device)
    sort = "self_cuda_time_total" if device.type == "cuda" else "self_cpu_time_total"
    averages = prof.key_averages()
    path.write_text(averages.table(sort_by=sort, row_limit=40))
    attr = "self_device_time_total" if device.type == "cuda" else "self_cpu_time_total"
    rows = sorted(averages, key=lambda e: getattr(e, attr, 0.0), reverse=True)[:10]
    return [{"name": e.key, "self_ms_per_step": getattr(e, attr, 0.0) / 1e3 / n, "calls": e.count}
            for e in rows]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", default="1024,4096,8192", help="comma-separated env counts")
    p.add_argument("--steps", type=int, default=100, help="policy steps per timed block")
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--profile-steps", type=int, default=10)
    p.add_argument("--device", default="cuda")
    p.add_argument("--stage", type=int, choices=(1, 2), default=2)
    p.add_argument("--terrain", default=None, help="None: the stage's curriculum layout; or flat")
    p.add_argument("--generic-reset", action="store_true",
                   help="torchrl's generic step_and_maybe_reset and the action check (the path before the "
                        "env's fused reset); default: the fused reset, no action check")
    p.add_argument("--variant", type=parse_variant, action="append", default=None,
                   help="NAME:FIELD=VALUE,... (repeatable): an A/B of make_env overrides; 'NAME:' = defaults")
    p.add_argument("--rounds", type=int, default=1, help="passes over the variants, in turn")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    counts = [int(v) for v in args.num_envs.split(",")]
    if any(c < 1 for c in counts) or min(args.steps, args.warmup, args.repeats, args.profile_steps,
                                         args.rounds) < 1:
        raise ValueError(f"env counts and step counts must be >= 1, got {args}")
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)

    variants = args.variant or [("default", {})]
    ab = len(variants) > 1 or args.rounds > 1
    results = []
    for n in counts:
        for k in range(args.rounds):
            for name, overrides in variants:
                profile = None if k else args.out / (f"profile_{n}_{name}.txt" if ab else f"profile_{n}.txt")
                r = bench(n, args.steps, args.warmup, args.repeats, device, args.profile_steps, profile,
                          args.stage, args.terrain, args.generic_reset, overrides, close=ab)
                results.append({"variant": name, "overrides": overrides, "round": k, **r})
                print(f"[{n} envs{f', {name}, round {k}' if ab else ''}] env {r['env_step_ms']:.2f} ms/step, "
                      f"raw {r['raw_step_ms']:.2f} ms/step, build+warmup {r['build_and_warmup_s']:.0f} s",
                      flush=True)
    card = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
    import mujoco
    import mujoco_warp
    import warp

    meta = {"device": card, "torch": torch.__version__, "mujoco": mujoco.__version__,
            "mujoco_warp": mujoco_warp.__version__, "warp": warp.__version__,
            "date": time.strftime("%Y-%m-%d"),
            "command": "python benchmarks/env_gpu.py " + " ".join(
                f"--{k.replace('_', '-')} {v}" for k, v in vars(args).items())}
    (args.out / "env_gpu.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))

    print(f"\nwarp backend, stage {args.stage}, terrain {args.terrain or 'curriculum layout'}, {card}")
    head = (f"{'envs':>6} {'env steps/s':>12} {'raw steps/s':>12} {'env/raw':>8} {'physics %':>9} "
            f"{'nacon/max':>11} {'nefc/max':>10} {'overflow':>8} {'hfield cap':>10}")
    print(head)
    for r in results:
        print(f"{r['num_envs']:>6} {r['env_policy_steps_per_s']:>12,.0f} "
              f"{r['raw_policy_steps_per_s']:>12,.0f} "
              f"{r['env_over_raw']:>8.2f} {100 * r['physics_share_of_env_time']:>8.0f}% "
              f"{r['peak_nacon']:>5}/{r['naconmax']:<5} {r['peak_nefc']:>4}/{r['njmax']:<5} "
              f"{r['overflow_count']:>8} {r['hfield_cap_count']:>10}")
    if ab:
        print(f"\n{'envs':>6} {'variant':>16} {'env ms/step':>12} {'env steps/s':>12}  runs (ms)")
        for n in counts:
            for name, _ in variants:
                runs = [r["env_step_ms"] for r in results if r["num_envs"] == n and r["variant"] == name]
                med = statistics.median(runs)
                print(f"{n:>6} {name:>16} {med:>12.2f} {n / med * 1e3:>12,.0f}  "
                      + ", ".join(f"{x:.2f}" for x in runs))
    last = next(r for r in reversed(results) if r["profile_top"] is not None)
    print("\ntop ops per env step at", last["num_envs"], "envs (self time):")
    for row in last["profile_top"]:
        print(f"  {row['self_ms_per_step']:8.3f} ms  x{row['calls']:<6} {row['name'][:80]}")


if __name__ == "__main__":
    main()
