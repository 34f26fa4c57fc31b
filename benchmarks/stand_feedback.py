"""How much feedback does standing take, and how much has a policy learned?

    python benchmarks/stand_feedback.py --gains 0,4,8,12,16,24 --checkpoints runs/stand/checkpoints/last.pt

1. Scripted policies ``action = -k * joint_pos_rel`` (action units per rad, every joint, clipped as the env
   clips) drive one G1 at the zero command on flat ground (the stand preset, no reset noise) for up to
   ``--seconds``; prints the steps it stayed up and its final pelvis height for each gain ``k``.
   With ``--noise``, the same gains under Gaussian action noise of each std (what PPO's exploration adds to
   the mean action): ``--robots`` G1s each (seeded draws), how many stay up and the mean steps to a fall.
2. For each checkpoint, the policy's mean action's Jacobian diagonal with respect to ``joint_pos_rel`` at
   the nominal stand (its learned position-feedback gain per joint, action units per rad), for the
   sagittal leg joints (hip pitch, knee, ankle pitch) and the mean over all 29.
"""

from __future__ import annotations

import argparse

import torch

from glad_rl.envs import make_env
from glad_rl.envs.observations import PROPRIO_LAYOUT
from glad_rl.envs.robots.g1 import JOINT_NAMES

_NAMES = [name for name, _, _ in PROPRIO_LAYOUT]
_START = sum(size for _, size, _ in PROPRIO_LAYOUT[:_NAMES.index("joint_pos_rel")])
JOINT_POS = slice(_START, _START + len(JOINT_NAMES))  # joint_pos_rel in the actor proprio
SAGITTAL = [i for i, n in enumerate(JOINT_NAMES) if any(k in n for k in ("hip_pitch", "knee", "ankle_pitch"))]


def stand_env(seconds: float):
    return make_env(num_envs=1, terrain="flat", seed=0, preset="stand", init_joint_noise=0.0,
                    episode_length_s=seconds + 1, nthread=1)


def steps_up(env, gain: float, steps: int) -> tuple[int, float]:
    """(steps before the episode ended, or ``steps``; pelvis height at the end, m) under ``-gain * dq``."""
    td = env.reset()
    for t in range(steps):
        td.set("action", (-gain * td["proprio"][:, JOINT_POS]).clamp(-3.0, 3.0))
        td = env.step(td)
        if td["next", "done"].any():
            return t + 1, float(td["next", "base_pos_w"][0, 2])
        td = td["next"]
    return steps, float(td["base_pos_w"][0, 2])


def noisy_stand(env, gain: float, sigma: float, steps: int, gen: torch.Generator) -> tuple[int, float]:
    """(robots up after ``steps``, mean steps to their first fall) under ``-gain * dq + sigma * N(0, 1)``."""
    td = env.reset()
    n = env.num_envs
    up = torch.ones(n, dtype=torch.bool)
    first_fall = torch.full((n,), steps)
    for t in range(steps):
        noise = sigma * torch.randn(n, len(JOINT_NAMES), generator=gen)
        td.set("action", (-gain * td["proprio"][:, JOINT_POS] + noise).clamp(-3.0, 3.0))
        td = env.step(td)
        done = td["next", "done"].reshape(n)
        first_fall[done & up] = t + 1
        up &= ~done
        td = td["next"]
    return int(up.sum()), float(first_fall.float().mean())


def learned_gains(checkpoint: str, env) -> torch.Tensor:
    """(29,) diagonal of d(mean action)/d(joint_pos_rel) at the nominal stand, action units per rad."""
    from glad_rl.training.trained_policy import load_policy

    policy = load_policy(checkpoint)
    policy.eval()
    td0 = env.reset()

    def mean_action(joint_pos_rel):
        td = td0.clone()
        proprio = td["proprio"].clone()
        proprio[0, JOINT_POS] = joint_pos_rel
        td.set("proprio", proprio)
        return policy(td)["loc"][0]

    jac = torch.autograd.functional.jacobian(mean_action, torch.zeros(len(JOINT_NAMES)))
    return torch.diagonal(jac).detach()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--gains", default="0,4,8,12,16,24,32", help="comma-separated k (action units per rad)")
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--checkpoints", nargs="*", default=[])
    p.add_argument("--noise", default="", help="comma-separated action-noise stds (policy units)")
    p.add_argument("--robots", type=int, default=16, help="robots per noise level")
    args = p.parse_args()
    torch.set_num_threads(1)
    env = stand_env(args.seconds)
    steps = round(args.seconds / env.dt)
    gains = [float(g) for g in args.gains.split(",")]
    print(f"scripted a = -k * joint_pos_rel, up to {steps} steps ({args.seconds:g} s):")
    for k in gains:
        up, z = steps_up(env, k, steps)
        print(f"  k {k:5.1f}: up {up:4d} steps, pelvis {z:.3f} m")
    if args.noise:
        env.close()
        env = make_env(num_envs=args.robots, terrain="flat", seed=0, preset="stand", init_joint_noise=0.0,
                       episode_length_s=args.seconds + 1, nthread=1)
        gen = torch.Generator().manual_seed(0)
        print(f"with action noise, {args.robots} robots, {steps} steps:")
        for k in gains:
            for sigma in (float(x) for x in args.noise.split(",")):
                up, mean_steps = noisy_stand(env, k, sigma, steps, gen)
                print(f"  k {k:5.1f}, noise std {sigma:.2f}: {up:2d}/{args.robots} up, "
                      f"mean steps to the first fall {mean_steps:.0f}")
    names = [JOINT_NAMES[i].replace("_joint", "") for i in SAGITTAL]
    for ckpt in args.checkpoints:
        g = learned_gains(ckpt, env)
        legs = ", ".join(f"{n} {-float(g[i]):.2f}" for n, i in zip(names, SAGITTAL, strict=True))
        print(f"{ckpt}: learned k (= -gain) {legs}; mean over 29 joints {-float(g.mean()):.2f}")
    env.close()


if __name__ == "__main__":
    main()
