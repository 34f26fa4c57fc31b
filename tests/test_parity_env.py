"""The G1 env on the warp backend (warp's CPU device) against the CPU backend: same seed, same actions.

Both envs share every line of env code; only the physics differs. Two regimes (measured on 4 envs,
stage 2, actions ~ N(0, 0.3), seed 0):

- flat ground (a plane): both backends generate the same contacts, so the only difference is
  float32 vs float64 arithmetic. Over the first 10 policy steps: proprio within 3.4e-4 (joint
  velocities, rad/s, dominate), height map within 6e-7 m, reward within 3e-6. Bounds: 10x that.
  Later (step ~15) a contact that float32 and float64 activate one substep apart makes a joint
  velocity jump by ~0.7 rad/s, so the tight check stops at 10 steps.
- stage-2 terrain (a height field): MuJoCo-Warp keeps at most 4 contacts per convex-geom/hfield
  pair where C MuJoCo keeps every prism contact, so the contact forces differ from the first
  substep and the motion drifts apart (height map by 4e-3 m after one step, ~0.6 m after 20 under
  random actions). What holds is the env logic on top: identical reset observations, the same done
  flags over 20 steps, rewards within 7e-3 (bound 5e-2) and a one-step map within 4e-3 m (2e-2).
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from glad_rl.envs import make_env

pytestmark = pytest.mark.slow

N = 4
OBS_KEYS = ("proprio", "height_map", "critic_proprio", "critic_height_map")


def _pair(terrain):
    return {b: make_env(backend=b, num_envs=N, stage=2, terrain=terrain, device="cpu", seed=0)
            for b in ("cpu", "warp")}


@pytest.fixture(scope="module")
def flat_envs():
    return _pair("flat")


@pytest.fixture(scope="module")
def stage2_envs():
    return _pair(None)


def _rollout(envs, steps: int):
    """Step both envs with the same seeded random actions; yields (cpu "next", warp "next") per step."""
    tds = {b: e.reset() for b, e in envs.items()}
    yield tds["cpu"], tds["warp"]
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        action = 0.3 * torch.randn(N, 29, generator=gen)
        nxt = {}
        for b, env in envs.items():
            td = tds[b].clone()
            td["action"] = action
            out, tds[b] = env.step_and_maybe_reset(td)
            nxt[b] = out["next"]
        yield nxt["cpu"], nxt["warp"]


def _err(a, b, key) -> float:
    return (a[key].float() - b[key].float()).abs().max().item()


def test_flat_parity_obs_reward_done(flat_envs):
    for k, (c, w) in enumerate(_rollout(flat_envs, 10)):
        assert _err(c, w, "proprio") < 3.4e-3, f"step {k}"
        assert _err(c, w, "critic_proprio") < 3.4e-3, f"step {k}"
        assert _err(c, w, "height_map") < 6e-6 and _err(c, w, "critic_height_map") < 6e-6, f"step {k}"
        if k:
            assert _err(c, w, "reward") < 3e-5, f"step {k}"
            assert torch.equal(c["done"], w["done"]) and torch.equal(c["terminated"], w["terminated"])


def test_stage2_terrain_parity(stage2_envs):
    for k, (c, w) in enumerate(_rollout(stage2_envs, 20)):
        if k == 0:  # after reset: the same state, so the same observations up to float32 rounding
            for key in OBS_KEYS:
                assert _err(c, w, key) < 1e-4, key
            continue
        assert torch.equal(c["done"], w["done"]), f"step {k}"
        assert _err(c, w, "reward") < 5e-2, f"step {k}"
        if k == 1:
            assert _err(c, w, "height_map") < 2e-2 and _err(c, w, "critic_height_map") < 2e-2


def test_check_env_specs_warp(stage2_envs):
    check_env_specs(stage2_envs["warp"], seed=0)
