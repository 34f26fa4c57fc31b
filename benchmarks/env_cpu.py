"""Env policy steps/s (observations, rewards, resets included) vs raw ``mujoco.rollout`` of the same model.

``python benchmarks/env_cpu.py --num-envs 16 64 --steps 200 --out results/``

Each repeat times the env (``env.step_and_maybe_reset`` with a fixed random action, after 5 untimed
warm-up steps that also pay ``--compile-math``'s compile) while recording every rollout its backend
makes: the initial states and ctrls, and the (state, sensordata) each policy step ends in. The raw side
then replays exactly those rollouts, calling only ``Rollout.rollout`` on preallocated arrays, so both
sides do the same physics work (a fallen robot has more contacts than a standing one, and an eager and a
compiled env drift apart within a few hundred steps); the recording's copies (~30 KB a step at 16 envs)
are inside the env's timing. Then the env's own cost per step is timed with the physics replayed from
the recorded end states (``overhead``). The three alternate (``--repeats``) and medians are reported,
with the share of env wall time spent inside ``Rollout.rollout`` as a load-independent cross-check.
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

_WARMUP_STEPS = 5


class RecordingPool:
    """Wraps a backend's ``Rollout`` pool: records each call's initial state and ctrl (copies) and the
    wall time spent inside ``rollout``. Reads the CPU backend's ``_pool`` for that purpose."""

    def __init__(self, pool: rollout.Rollout):
        self.pool, self.states, self.ctrls, self.seconds = pool, [], [], 0.0

    def rollout(self, models, datas, initial_state, control, **kwargs) -> None:
        self.states.append(initial_state.copy())
        self.ctrls.append(control.copy())
        t0 = time.perf_counter()
        self.pool.rollout(models, datas, initial_state, control, **kwargs)
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        self.pool.close()


def _make(num_envs: int, terrain, stage: int, threads: int, device: str, compile_math: bool):
    """A fresh env (seed 0) and its tensordict after the untimed warm-up steps."""
    env = make_env(num_envs=num_envs, stage=stage, terrain=terrain, device=device, seed=0, nthread=threads,
                   compile_math=compile_math)
    td = env.reset()
    _run_env(env, td, _WARMUP_STEPS)
    return env, td


def _run_env(env, td, steps: int) -> tuple[float, object]:
    """Step ``env`` from ``td`` with a fixed N(0, 0.3) action, auto-resetting done envs; (policy steps/s
    (x num_envs), the tensordict to continue from)."""
    gen = torch.Generator().manual_seed(0)
    action = (0.3 * torch.randn(env.num_envs, 29, generator=gen)).to(env.device)
    t0 = time.perf_counter()
    for _ in range(steps):
        td["action"] = action
        _, td = env.step_and_maybe_reset(td)
    return steps * env.num_envs / (time.perf_counter() - t0), td


def bench_env(num_envs: int, steps: int, terrain, stage: int, threads: int, device: str,
              compile_math: bool = False) -> tuple[float, float, dict]:
    """(env policy steps/s (x num_envs), share of that wall time inside ``Rollout.rollout``, the
    recording: ``model``, ``substeps``, ``states``/``ctrls`` (per step, the rollout inputs) and ``ends``
    (per step, the backend's (state, sensordata) after it))."""
    env, td = _make(num_envs, terrain, stage, threads, device, compile_math)
    backend = env.backend
    pool, step, ends = RecordingPool(backend._pool), backend.step, []
    backend._pool = pool

    def recording_step(ctrl, held=None):
        step(ctrl, held)
        ends.append((backend._state.copy(), backend._sensordata.copy()))

    backend.step = recording_step
    rate, _ = _run_env(env, td, steps)
    env.close()
    recording = {"model": backend.model, "substeps": backend.substeps, "states": pool.states,
                 "ctrls": pool.ctrls, "ends": ends}
    return rate, pool.seconds * rate / (steps * num_envs), recording


def bench_raw(recording: dict, threads: int) -> float:
    """Policy steps/s (x num_envs) of bare ``Rollout.rollout`` calls over the recorded states/ctrls."""
    model, substeps, states = recording["model"], recording["substeps"], recording["states"]
    num_envs = states[0].shape[0]
    out_state = np.empty((num_envs, substeps, states[0].shape[1]))
    out_sens = np.empty((num_envs, substeps, model.nsensordata))
    models = [model] * num_envs
    datas = [mujoco.MjData(model) for _ in range(threads)]
    with rollout.Rollout(nthread=threads) as pool:
        t0 = time.perf_counter()
        for state, ctrl in zip(states, recording["ctrls"], strict=True):
            pool.rollout(models, datas, state, ctrl, skip_checks=True, nstep=substeps, state=out_state,
                         sensordata=out_sens)
        dt = time.perf_counter() - t0
    return len(states) * num_envs / dt


def bench_env_overhead(num_envs: int, terrain, stage: int, threads: int, device: str, compile_math: bool,
                       recording: dict) -> float:
    """ms per ``step_and_maybe_reset`` of everything but the physics: the timed env run again with
    ``backend.step`` replaced by copying in the recorded end state. Terminations follow the replayed
    states, so the resets come at the same steps as in the recorded run."""
    env, td = _make(num_envs, terrain, stage, threads, device, compile_math)
    backend, ends = env.backend, recording["ends"]
    replay = iter(ends)
    no_divergence = torch.zeros(num_envs, dtype=torch.bool, device=env.device)

    def replayed_step(ctrl, held=None):
        state, sensors = next(replay)
        backend._state[:] = state
        backend._sensordata[:] = sensors
        backend._diverged = no_divergence
        backend._refresh_tensors()

    backend.step = replayed_step
    rate, _ = _run_env(env, td, len(ends))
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
        raws, envs, shares, overheads = [], [], [], []
        for _ in range(a.repeats):  # alternate the sides so load changes hit all alike
            rate, share, recording = bench_env(n, a.steps, terrain, a.stage, a.threads, a.device,
                                               a.compile_math)
            envs.append(rate)
            shares.append(share)
            raws.append(bench_raw(recording, min(a.threads, n)))
            overheads.append(bench_env_overhead(n, terrain, a.stage, a.threads, a.device, a.compile_math,
                                                recording))
        substeps = recording["substeps"]
        raw, env = float(np.median(raws)), float(np.median(envs))
        rows.append({"num_envs": n, "raw_policy_steps_per_s": raw, "env_steps_per_s": env,
                     "raw_physics_steps_per_s": raw * substeps, "ratio": env / raw,
                     "ratio_runs": [e / r for e, r in zip(envs, raws, strict=True)],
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
