"""Env policy steps/s (observations, rewards, resets included) vs raw ``mujoco.rollout`` of the same model.

``python benchmarks/env_cpu.py --num-envs 16 64 --steps 200 --out results/``

Both sides step the same compiled model (G1 + terrain of ``--terrain``) with the env's substeps per
policy step on ``--threads`` rollout threads. The env side calls ``env.step_and_maybe_reset`` with a
fixed random action; the raw side replays the very states and ctrls that env run stepped, calling only
``Rollout.rollout`` on preallocated arrays. Runs alternate (``--repeats``), medians are reported, and
the share of env wall time spent in ``backend.step`` is printed as a load-independent cross-check, with
the env's own cost per step measured with the physics replayed from the recording (``overhead``).
Prints a table and writes ``env_cpu.json`` to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import mujoco
import numpy as np
import torch
from mujoco import rollout

from glad_rl.envs import make_env


def record_env_inputs(num_envs: int, steps: int, terrain, stage: int, threads: int
                      ) -> tuple[mujoco.MjModel, int, list[np.ndarray], list[np.ndarray], list[tuple]]:
    """Run the env once and record, per policy step, the physics state and ctrl its backend stepped,
    and the (state, sensordata) it ended in.

    The raw side then replays exactly these rollouts, so both sides do the same physics work (a fallen
    robot has more contacts than a standing one, so timing raw stepping from other states would not
    compare like with like); the end states let :func:`bench_env_overhead` replay the physics. Reads the
    CPU backend's arrays (``_state``, ``_sensordata``) for that purpose.
    """
    env = make_env(num_envs=num_envs, stage=stage, terrain=terrain, seed=0, nthread=threads)
    backend = env.backend
    states, ctrls, ends = [], [], []
    step = backend.step

    def recording_step(ctrl):
        states.append(backend._state.copy())
        ctrls.append(np.repeat(ctrl.double().numpy()[:, None, :], backend.substeps, axis=1))
        step(ctrl)
        ends.append((backend._state.copy(), backend._sensordata.copy()))

    backend.step = recording_step
    _run_env(env, steps, warmup=0)
    env.close()
    return backend.model, backend.substeps, states, ctrls, ends


def bench_raw(model: mujoco.MjModel, substeps: int, states: list[np.ndarray], ctrls: list[np.ndarray],
              threads: int) -> float:
    """Policy steps/s (x num_envs) of bare ``Rollout.rollout`` calls over the recorded states/ctrls."""
    num_envs = states[0].shape[0]
    out_state = np.empty((num_envs, substeps, states[0].shape[1]))
    out_sens = np.empty((num_envs, substeps, model.nsensordata))
    models = [model] * num_envs
    datas = [mujoco.MjData(model) for _ in range(threads)]
    with rollout.Rollout(nthread=threads) as pool:
        t0 = time.perf_counter()
        for state, ctrl in zip(states, ctrls, strict=True):
            pool.rollout(models, datas, state, ctrl, skip_checks=True, nstep=substeps, state=out_state,
                         sensordata=out_sens)
        dt = time.perf_counter() - t0
    return len(states) * num_envs / dt


def _run_env(env, steps: int, warmup: int = 5) -> float:
    """Step ``env`` with a fixed N(0, 0.3) action, auto-resetting done envs; policy steps/s (x num_envs)."""
    gen = torch.Generator().manual_seed(0)
    action = (0.3 * torch.randn(env.num_envs, 29, generator=gen)).to(env.device)
    td = env.reset()
    td["action"] = action
    for _ in range(warmup):
        _, td = env.step_and_maybe_reset(td)
        td["action"] = action
    t0 = time.perf_counter()
    for _ in range(steps):
        _, td = env.step_and_maybe_reset(td)
        td["action"] = action
    return steps * env.num_envs / (time.perf_counter() - t0)


def bench_env(num_envs: int, steps: int, terrain, stage: int, threads: int, device: str,
              compile_math: bool = False) -> tuple[float, float]:
    """(env policy steps/s (x num_envs) with observations, rewards and resets, share of that wall time
    spent inside ``backend.step``), after 5 untimed warm-up steps (which pay ``compile_math``'s compile)."""
    env = make_env(num_envs=num_envs, stage=stage, terrain=terrain, device=device, seed=0, nthread=threads,
                   compile_math=compile_math)
    backend, step, spent = env.backend, env.backend.step, [0.0]

    def timed_step(ctrl):
        t0 = time.perf_counter()
        step(ctrl)
        spent[0] += time.perf_counter() - t0

    if compile_math:
        _run_env(env, 5, warmup=0)
    backend.step = timed_step
    rate = _run_env(env, steps, warmup=0)
    return rate, spent[0] * rate / (steps * num_envs)


def bench_env_overhead(num_envs: int, steps: int, terrain, stage: int, threads: int, ends: list[tuple],
                       compile_math: bool = False) -> float:
    """ms per ``step_and_maybe_reset`` of everything but the physics: the recorded env run again with
    ``backend.step`` replaced by copying in the recorded end state. Terminations follow the replayed
    states, so the resets come at the same steps as in the recorded run."""
    env = make_env(num_envs=num_envs, stage=stage, terrain=terrain, seed=0, nthread=threads,
                   compile_math=compile_math)
    backend = env.backend
    if compile_math:  # pay the compile outside the timing
        _run_env(env, 5, warmup=0)
    replay = iter(ends)
    no_divergence = torch.zeros(num_envs, dtype=torch.bool)

    def replayed_step(ctrl):
        state, sensors = next(replay)
        backend._state[:] = state
        backend._sensordata[:] = sensors
        backend._diverged = no_divergence
        backend._refresh_tensors()

    backend.step = replayed_step
    rate = _run_env(env, steps, warmup=0)
    env.close()
    return 1e3 * num_envs / rate


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, nargs="+", default=[16, 64])
    p.add_argument("--steps", type=int, default=200, help="policy steps timed per setting")
    p.add_argument("--terrain", default="flat", help="'flat', 'a'..'d' or 'layout'")
    p.add_argument("--stage", type=int, default=1)
    p.add_argument("--threads", type=int, default=os.cpu_count())
    p.add_argument("--device", default="cpu", help="torch device of the env tensors (physics is CPU)")
    p.add_argument("--repeats", type=int, default=3, help="alternating raw/env runs; medians reported")
    p.add_argument("--compile-math", action="store_true", help="env with compile_math=True (torch.compile)")
    p.add_argument("--out", default=None, help="folder for env_cpu.json")
    a = p.parse_args(argv)
    terrain = None if a.terrain == "layout" else a.terrain
    rows = []
    for n in a.num_envs:
        model, substeps, states, ctrls, ends = record_env_inputs(n, a.steps, terrain, a.stage, a.threads)
        raws, envs, shares, overheads = [], [], [], []
        for _ in range(a.repeats):  # alternate the two sides so load changes hit both alike
            raws.append(bench_raw(model, substeps, states, ctrls, min(a.threads, n)))
            rate, share = bench_env(n, a.steps, terrain, a.stage, a.threads, a.device, a.compile_math)
            envs.append(rate)
            shares.append(share)
            overheads.append(bench_env_overhead(n, a.steps, terrain, a.stage, a.threads, ends,
                                                a.compile_math))
        raw, env = float(np.median(raws)), float(np.median(envs))
        rows.append({"num_envs": n, "raw_policy_steps_per_s": raw, "env_steps_per_s": env,
                     "raw_physics_steps_per_s": raw * substeps, "ratio": env / raw,
                     "env_physics_share": float(np.median(shares)),
                     "env_overhead_ms_per_step": float(np.median(overheads)),
                     "raw_runs": raws, "env_runs": envs, "overhead_runs_ms": overheads})
    print(f"terrain={a.terrain} stage={a.stage} substeps={substeps} threads={a.threads} device={a.device} "
          f"compile_math={a.compile_math}")
    print(f"{'envs':>6} {'raw rollout (steps/s)':>22} {'env (steps/s)':>14} {'ratio':>6} "
          f"{'physics share':>14} {'overhead ms/step':>17}")
    for r in rows:
        print(f"{r['num_envs']:>6} {r['raw_policy_steps_per_s']:>22.0f} {r['env_steps_per_s']:>14.0f} "
              f"{r['ratio']:>6.2f} {r['env_physics_share']:>14.2f} {r['env_overhead_ms_per_step']:>17.2f}")
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        meta = {"terrain": a.terrain, "stage": a.stage, "substeps": substeps, "threads": a.threads,
                "device": a.device, "compile_math": a.compile_math, "cpu_count": os.cpu_count(),
                "machine": platform.machine(),
                "torch": torch.__version__, "mujoco": mujoco.__version__, "steps": a.steps}
        (out / "env_cpu.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()
