"""On-device rollout collection for batched envs, behind one small interface (``rollout()``, ``reset()``).

- :class:`TorchRLRollouts`: torchrl's own ``Collector`` (one batch = one rollout), the trainer's
  default: library code, and its overhead per step is small against the env step (measured in
  ``docs/BENCHMARKS.md``, "Collector").
- :class:`RolloutCollector`: the lean alternative, ``env.step_and_maybe_reset`` in a loop writing
  into one preallocated ``(num_envs, T)`` TensorDict; it can drop keys PPO does not need
  (``("next", "height_map")``: GAE needs the next step's critic inputs, not the actor's), and over the
  env's fused reset it reads nothing back to the host per step (torchrl's ``Collector`` reads its
  trajectory ids once a step). Selected with ``PPOConfig.collector = "lean"``; bit-identical data (tested).

Both keep the rollout on the env's device: no copy to the host per step.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.collectors import COLLECTORS


class RolloutCollector:
    """Collects ``steps_per_env`` policy steps of every env into a ``(num_envs, steps_per_env)`` TensorDict.

    Args:
        env: a batched torchrl env, ``batch_size=[num_envs]``.
        policy: reads the env's observations, writes ``"action"`` (and its log-prob).
        steps_per_env: rollout length T (legged_gym: 24).
        exclude_keys: keys not stored (e.g. ``("next", "height_map")``: PPO needs the next
            step's critic inputs for GAE, not the actor's), which cuts rollout memory.
    """

    def __init__(self, env: EnvBase, policy: TensorDictModuleBase, steps_per_env: int,
                 exclude_keys: Sequence[NestedKey] = ()):
        if steps_per_env < 1:
            raise ValueError(f"steps_per_env must be >= 1, got {steps_per_env}")
        if len(env.batch_size) != 1:
            raise ValueError(f"expected an env with batch_size [num_envs], got {list(env.batch_size)}")
        self.env, self.policy, self.steps_per_env = env, policy, steps_per_env
        self.exclude_keys = list(exclude_keys)
        self._root: TensorDictBase | None = None  # observation the next step starts from
        self._buffer: TensorDictBase | None = None

    def reset(self) -> None:
        """Reset every env; the next :meth:`rollout` starts fresh episodes."""
        self._root = self.env.reset()

    @torch.no_grad()
    def rollout(self) -> TensorDictBase:
        """One rollout, (num_envs, steps_per_env); the returned TensorDict is reused by the next call."""
        if self._root is None:
            self.reset()
        with set_exploration_type(ExplorationType.RANDOM):
            for t in range(self.steps_per_env):
                step = self.policy(self._root)
                step, self._root = self.env.step_and_maybe_reset(step)
                step = step.exclude(*self.exclude_keys) if self.exclude_keys else step
                if self._buffer is None:
                    # Allocated once from the first step's layout; every later step writes in place.
                    self._buffer = step.unsqueeze(1).expand(*step.batch_size, self.steps_per_env).clone()
                self._buffer[:, t] = step
        return self._buffer

    @property
    def root(self) -> TensorDictBase | None:
        """The observation the next rollout starts from (None before the first reset)."""
        return self._root


class TorchRLRollouts:
    """torchrl's ``Collector`` as ``rollout()`` / ``reset()``: one ``(num_envs, T)`` batch per call."""

    def __init__(self, env: EnvBase, policy: TensorDictModuleBase, steps_per_env: int):
        if steps_per_env < 1:
            raise ValueError(f"steps_per_env must be >= 1, got {steps_per_env}")
        self.collector = make_torchrl_collector(env, policy, steps_per_env)
        self._iter = iter(self.collector)

    def reset(self) -> None:
        """Reset every env; the next :meth:`rollout` starts fresh episodes."""
        self.collector.reset()

    def rollout(self) -> TensorDictBase:
        return next(self._iter)

    def shutdown(self) -> None:
        self.collector.shutdown()


def make_torchrl_collector(env: EnvBase, policy: TensorDictModuleBase, steps_per_env: int,
                           total_frames: int = -1) -> Collector:
    """torchrl's own single-process collector over the same env/policy (one batch = one rollout)."""
    return Collector(env, policy, frames_per_batch=env.batch_size.numel() * steps_per_env,
                     total_frames=total_frames, device=env.device,
                     exploration_type=ExplorationType.RANDOM,
                     # The policy is feed-forward: it needs no InitTracker or other policy transforms.
                     auto_register_policy_transforms=False)


def make_collector(name: str, env: EnvBase, policy: TensorDictModuleBase, steps_per_env: int,
                   exclude_keys: Sequence[NestedKey] = ()) -> RolloutCollector | TorchRLRollouts:
    """The collector called ``name`` (one of :data:`COLLECTORS`): ``"torchrl"`` is :class:`TorchRLRollouts`
    (which stores every key), ``"lean"`` a :class:`RolloutCollector` that does not store ``exclude_keys``."""
    if name not in COLLECTORS:
        raise ValueError(f"unknown collector {name!r}; choose one of {COLLECTORS}")
    if name == "lean":
        return RolloutCollector(env, policy, steps_per_env, exclude_keys=exclude_keys)
    return TorchRLRollouts(env, policy, steps_per_env)
