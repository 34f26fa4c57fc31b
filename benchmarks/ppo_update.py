"""Time the PPO update alone (GAE + epochs x minibatches of ClipPPOLoss, Adam, adaptive lr) on a synthetic
rollout, fp32 against bf16 encoders (and optionally compiled networks). No physics: needs neither MuJoCo
nor warp, so it runs on a GPU machine with torch, torchrl and tensordict only.

    python benchmarks/ppo_update.py --device cuda --num-envs 4096 --variants fp32,amp,amp+compile --out DIR

The rollout (num_envs x 24 steps) holds random observations of the env's shapes and the policy's own
actions, log-probs and Gumbel draws (one no-grad policy pass, as a collector would), so the update is
exactly the trainer's (``PPOTrainer.update``, 5 epochs x 4 minibatches by default). Per variant: one
warm-up update, then the median of ``--repeats`` timed updates (synchronised), and the first
minibatch's ``|ratio - 1|``. JSON to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.training import PPOConfig, TrainConfig, build_trainer

MAP = (33, 21, 3)


class ShapeOnlyEnv(EnvBase):
    """The G1 env's observation and action specs, nothing else (the trainer is built on it, never run)."""

    def __init__(self, num_envs: int, device: torch.device):
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        n = num_envs
        self.observation_spec = Composite(
            proprio=Unbounded((n, 96), device=device), height_map=Unbounded((n, *MAP), device=device),
            critic_proprio=Unbounded((n, 99), device=device),
            critic_height_map=Unbounded((n, *MAP), device=device), shape=(n,), device=device)
        self.action_spec = Bounded(-3.0, 3.0, shape=(n, 29), device=device)
        self.reward_spec = Unbounded((n, 1), device=device)

    def _reset(self, tensordict=None):
        raise RuntimeError("ShapeOnlyEnv is not meant to run")

    def _step(self, tensordict):
        raise RuntimeError("ShapeOnlyEnv is not meant to run")

    def _set_seed(self, seed):
        """Nothing here draws random numbers."""


def synthetic_rollout(trainer, num_envs: int, steps: int, device: torch.device) -> TensorDict:
    """(num_envs, steps) rollout: random observations, the policy's actions / log-probs / noise."""
    gen = torch.Generator(device=device).manual_seed(0)

    def obs():
        return {"proprio": torch.randn(num_envs, steps, 96, device=device, generator=gen),
                "height_map": torch.randn(num_envs, steps, *MAP, device=device, generator=gen) * 0.1,
                "critic_proprio": torch.randn(num_envs, steps, 99, device=device, generator=gen),
                "critic_height_map": torch.randn(num_envs, steps, *MAP, device=device, generator=gen) * 0.1}

    done = torch.rand(num_envs, steps, 1, device=device, generator=gen) < 0.02
    nxt = {k: v for k, v in obs().items() if k.startswith("critic")}
    nxt.update(reward=torch.randn(num_envs, steps, 1, device=device, generator=gen) * 0.05, done=done,
               terminated=done, truncated=torch.zeros_like(done))
    batch = TensorDict({**obs(), "next": TensorDict(nxt, [num_envs, steps])}, [num_envs, steps],
                       device=device)
    flat = batch.reshape(-1)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        parts = [trainer.policy(chunk) for chunk in flat.split(num_envs)]
    return torch.cat(parts).reshape(num_envs, steps)


def first_ratio_error(trainer, batch) -> float:
    with torch.no_grad():
        trainer.gae(batch)
        out = trainer.compute_loss(batch.reshape(-1)[: batch.numel() // trainer.cfg.ppo.minibatches])
    return abs(float(out["max_ratio"]) - 1)


def bench(variant: str, args, device: torch.device) -> dict:
    knobs = {"amp": "amp" in variant.split("+"), "compile": "compile" in variant.split("+")}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = TrainConfig(device=str(device), num_envs=args.num_envs, out=tmp, terrain="flat",
                          ppo=PPOConfig(steps_per_env=args.steps_per_env, collector="lean", **knobs))
        trainer = build_trainer(cfg, env=ShapeOnlyEnv(args.num_envs, device), logger=None)
        trainer.policy.train()
        trainer.value_net.train()
        batch = synthetic_rollout(trainer, args.num_envs, args.steps_per_env, device)
        ratio = first_ratio_error(trainer, batch.clone())

        def update():
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            t0 = time.perf_counter()
            trainer.update(batch.clone())
            if device.type == "cuda":
                torch.cuda.synchronize(device)
            return time.perf_counter() - t0

        warmup_s = update()
        times = [update() for _ in range(args.repeats)]
    return {"variant": variant, "update_s": statistics.median(times), "update_times_s": times,
            "warmup_s": warmup_s, "first_minibatch_ratio_error": ratio}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--steps-per-env", type=int, default=24)
    p.add_argument("--variants", default="fp32,amp", help="comma list of fp32, amp, compile, amp+compile")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    results = []
    for variant in args.variants.split(","):
        results.append(bench(variant, args, device))
        r = results[-1]
        print(f"{variant:<14} update {r['update_s']:.3f} s (warm-up {r['warmup_s']:.1f} s), "
              f"first-minibatch |ratio - 1| {r['first_minibatch_ratio_error']:.2e}", flush=True)
        card = torch.cuda.get_device_name(device) if device.type == "cuda" else platform.processor() or "cpu"
        meta = {"device": card, "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M"),
                "args": {k: str(v) for k, v in vars(args).items()}}
        (args.out / "ppo_update.json").write_text(json.dumps({"meta": meta, "results": results}, indent=2))


if __name__ == "__main__":
    main()
