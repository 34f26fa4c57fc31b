"""Host reads per env step of a training rollout, by path: each is a host sync on a GPU.

    python benchmarks/host_syncs.py --num-envs 16 --out runs/host_syncs

Counts, during one 24-step rollout of the GLAD policy on flat ground (after one warm-up rollout), the
tensor -> Python reads (``bool``, ``item``, ``tolist``, ``int``, ``float``, ``nonzero``) and where they
come from, for three paths: torchrl's ``Collector`` with torchrl's generic ``step_and_maybe_reset`` and
the per-step action check (the path before the fused reset), the ``Collector`` with the env's fused
reset, and the lean collector with the fused reset. Runs on the CPU backend, with the GPU's reset mode
(``branch_free_reset``), so it needs no GPU; the CPU backend's own numpy hand-off of the physics state is
not a read of a device value and is not counted. On a GPU, ``benchmarks/ppo_iteration.py`` counts the
real syncs with ``torch.cuda.set_sync_debug_mode``.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import traceback
from pathlib import Path

import torch
from tensordict.nn import ProbabilisticTensorDictSequential
from torchrl.envs import EnvBase

from glad_rl.collectors import RolloutCollector, TorchRLRollouts
from glad_rl.envs import make_env
from glad_rl.training.build import g1_actor_critic
from glad_rl.training.normalizer import RunningObsNorm

READS = ("__bool__", "item", "tolist", "__int__", "__float__", "nonzero")
PATHS = {"torchrl Collector + generic reset + action check": ("torchrl", True),
         "torchrl Collector + fused reset": ("torchrl", False),
         "lean collector + fused reset": ("lean", False)}


class ReadCounter:
    """Patches the tensor read methods; counts calls (and their caller ``file:line``) while ``on``."""

    def __init__(self):
        self.on = False
        self.sites: collections.Counter[str] = collections.Counter()
        self._orig = {name: getattr(torch.Tensor, name) for name in READS}
        for name, orig in self._orig.items():
            setattr(torch.Tensor, name, self._wrap(name, orig))

    def _wrap(self, name, orig):
        def read(tensor, *args, **kwargs):
            if self.on:
                frame = traceback.extract_stack(limit=2)[0]
                where = frame.filename.split("site-packages/")[-1].split("/glad_rl/")[-1]
                self.sites[f"{name} {where}:{frame.lineno}"] += 1
            return orig(tensor, *args, **kwargs)
        return read

    def restore(self):
        for name, orig in self._orig.items():
            setattr(torch.Tensor, name, orig)


def count(path: str, num_envs: int, steps: int, counter: ReadCounter) -> dict:
    collector_name, generic = PATHS[path]
    env = make_env(num_envs=num_envs, terrain="flat", seed=0, episode_length_s=0.5, check_action=generic)
    env.branch_free_reset = True  # the GPU's mode
    if generic:
        env.step_and_maybe_reset = functools.partial(EnvBase.step_and_maybe_reset, env)
    norm = RunningObsNorm(["proprio"], ["proprio_normalized"], [(96,)])
    actor, _ = g1_actor_critic("glad", proprio_key="proprio_normalized")
    policy = ProbabilisticTensorDictSequential(norm, *actor.module, return_composite=False)
    collector = (RolloutCollector(env, policy, steps) if collector_name == "lean"
                 else TorchRLRollouts(env, policy, steps))
    collector.rollout()
    counter.sites.clear()
    counter.on = True
    collector.rollout()
    counter.on = False
    env.close()
    sites = {k: v / steps for k, v in counter.sites.most_common()}
    return {"path": path, "reads_per_step": sum(sites.values()), "sites_per_step": sites}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=24)
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    counter = ReadCounter()
    try:
        results = [count(path, args.num_envs, args.steps, counter) for path in PATHS]
    finally:
        counter.restore()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "host_syncs.json").write_text(json.dumps(results, indent=2))
    for r in results:
        print(f"{r['reads_per_step']:5.2f} reads/step  {r['path']}")
        for site, n in r["sites_per_step"].items():
            print(f"        {n:5.2f}  {site}")


if __name__ == "__main__":
    main()
