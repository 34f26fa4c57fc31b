"""How far the warp backend (warp's CPU device) and the CPU backend part: same seed, same actions.

``python benchmarks/backend_parity.py`` prints three tables (docs/ARCHITECTURE.md, "Parity", quotes them):

1. ``free``: flat ground, stage 2 without observation noise and pushes, 3 envs, seed 11, 10 policy steps of
   ``torch.randn(10, 3, 29) * 0.2`` (torch seed 0); worst ``proprio`` difference, the number of steps
   that differ by more than 1e-3 and the first of them, per randomisation switched on.
2. ``resync``: the same, but after every step the warp env's physics state is overwritten with the CPU
   env's, so each step starts from one state and a difference cannot compound.
3. ``rough``: robots standing (zero action) on the stage-1 training layout, ``--num-envs`` envs per
   ``--seeds`` seed; worst differences over the first 10 and 50 policy steps.
"""

from __future__ import annotations

import argparse

import torch

from glad_rl.envs import make_env

_FLAT = {"friction only": dict(torso_mass=False), "torso mass only": dict(friction=False),
         "both (stage-2 default)": {}, "neither (stage 1)": dict(stage=1)}
_THRESHOLD = 1e-3


def _flat_pair(overrides: dict) -> dict:
    kw = dict(stage=2, terrain="flat", seed=11, obs_noise=False, pushes=False) | overrides
    return {b: make_env(backend=b, num_envs=3, **kw) for b in ("cpu", "warp")}


def flat_table(resync: bool) -> None:
    """Per flat configuration: worst |cpu - warp| of ``proprio`` over 10 steps, how many steps and which one
    first differ by more than 1e-3."""
    mode = "state resynced every step" if resync else "free running"
    print(f"\nflat ground, 3 envs, seed 11, 10 steps, {mode}")
    print(f"{'randomisation on':<24} {'worst proprio diff':>18} {'steps > 1e-3':>13} {'first':>6}")
    everyone = torch.ones(3, dtype=torch.bool)
    for name, overrides in _FLAT.items():
        envs = _flat_pair(overrides)
        tds = {b: e.reset() for b, e in envs.items()}
        torch.manual_seed(0)
        actions = torch.randn(10, 3, 29) * 0.2
        worst, over = 0.0, []
        for k, action in enumerate(actions):
            nxt = {}
            for b, env in envs.items():
                tds[b]["action"] = action
                out, tds[b] = env.step_and_maybe_reset(tds[b])
                nxt[b] = out["next"]
            err = (nxt["cpu"]["proprio"] - nxt["warp"]["proprio"]).abs().max().item()
            worst = max(worst, err)
            over += [k] if err > _THRESHOLD else []
            if resync:
                envs["warp"].backend.set_state(everyone, envs["cpu"].backend.qpos, envs["cpu"].backend.qvel)
        print(f"{name:<24} {worst:>18.2e} {len(over):>13} {over[0] if over else '-':>6}")


def rough_table(num_envs: int, seeds: list[int]) -> None:
    """Worst |cpu - warp| standing on the stage-1 layout after 10 and 50 steps, per seed."""
    print(f"\nstage-1 layout, {num_envs} robots standing (zero action), free running")
    cols = ("base xyz m", "joint pos rad", "joint vel rad/s", "ang vel rad/s", "map max m", "map mean m",
            "reward")
    print(f"{'seed':>4} {'steps':>5} " + " ".join(f"{c:>15}" for c in cols))
    for seed in seeds:
        envs = {b: make_env(backend=b, num_envs=num_envs, stage=1, seed=seed) for b in ("cpu", "warp")}
        tds = {b: e.reset() for b, e in envs.items()}
        worst, done = torch.zeros(len(cols)), 0
        for k in range(50):
            nxt = {}
            for b, env in envs.items():
                tds[b]["action"] = torch.zeros(num_envs, 29)
                out, tds[b] = env.step_and_maybe_reset(tds[b])
                nxt[b] = out["next"]
            c, w = nxt["cpu"], nxt["warp"]
            dp = (c["proprio"] - w["proprio"]).abs()
            dmap = (c["height_map"][..., 2] - w["height_map"][..., 2]).abs()
            now = torch.stack([(c["base_pos_w"] - w["base_pos_w"]).abs().max(), dp[:, 9:38].max(),
                               dp[:, 38:67].max(), dp[:, 0:3].max(), dmap.max(), dmap.mean(),
                               (c["reward"] - w["reward"]).abs().max()])
            worst = torch.maximum(worst, now)
            done += int(c["done"].sum()) + int(w["done"].sum())
            if k + 1 in (10, 50):
                print(f"{seed:>4} {k + 1:>5} " + " ".join(f"{v:>15.2e}" for v in worst.tolist()))
        print(f"{'':>4} episodes ended in 50 steps (cpu + warp): {done}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tables", default="free,resync,rough", help="comma list of free, resync, rough")
    p.add_argument("--num-envs", type=int, default=16, help="robots on the rough layout")
    p.add_argument("--seeds", default="0,1,2", help="comma list of layout / env seeds for the rough table")
    args = p.parse_args()
    tables = args.tables.split(",")
    if "free" in tables:
        flat_table(resync=False)
    if "resync" in tables:
        flat_table(resync=True)
    if "rough" in tables:
        rough_table(args.num_envs, [int(s) for s in args.seeds.split(",")])


if __name__ == "__main__":
    main()
