"""The G1 env on the warp backend (warp's CPU device) against the CPU backend: same seed, same actions.

Both envs share every line of env code; only the physics differs: float32 (warp) against float64 (C
MuJoCo), and on height fields the contact sets. What that gives (``benchmarks/backend_parity.py`` measures
it; docs/ARCHITECTURE.md, "Parity", has the numbers):

- flat ground, one policy step from one state: proprio within ~1e-4, map within ~1e-7 m, under every
  stage-2 randomisation alone and all together. Bound: 1e-3.
- flat ground, free running: as tight until a contact starts that float32 and float64 resolve
  differently: a capsule end tens of nanometres above the plane touches in one backend only, and the
  impact makes a joint velocity jump by up to ~0.1 rad/s in that env; the runs part from there. The
  standing G1's feet graze the plane often under random actions (about once per 100 env-steps here).
  So the per-randomisation tests restore one state into both backends after every step and allow one
  grazing step among their 40 env-steps; the free-running test checks the first 10 steps of a seed whose
  robots do not graze in that window.
- height fields: MuJoCo-Warp keeps at most 4 contacts per convex-geom/hfield pair where C MuJoCo keeps
  every prism contact, so contact forces differ from the first substep. Bounded below for robots
  standing on the stage-1 layout, and, under random actions on the stage-2 layout, the env logic:
  identical reset observations, the same done flags, rewards within 5e-2.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from glad_rl.envs import make_env

pytestmark = pytest.mark.slow

N = 4
OBS_KEYS = ("proprio", "height_map", "critic_proprio", "critic_height_map")
SWITCHES = ("friction", "torso_mass", "pushes", "obs_noise", "map_drift")
STEP_TOL = 1e-3  # one policy step from one state, any output (rad, rad/s, m, m/s, reward)
GRAZE_TOL = 0.1  # the one step allowed a grazing contact (measured jumps 7e-3 to 9e-2)


def _pair(terrain, stage=2):
    return {b: make_env(backend=b, num_envs=N, stage=stage, terrain=terrain, device="cpu", seed=0)
            for b in ("cpu", "warp")}


@pytest.fixture(scope="module")
def flat_envs():
    return _pair("flat")


@pytest.fixture(scope="module")
def stage2_envs():
    return _pair(None)


def _rollout(envs, steps: int, scale: float = 0.3):
    """Step all ``envs`` with the same seeded random actions (N(0, scale^2)); yields their "next"
    tensordicts by name, the reset outputs first."""
    tds = {b: e.reset() for b, e in envs.items()}
    yield tds
    gen = torch.Generator().manual_seed(0)
    for _ in range(steps):
        action = scale * torch.randn(N, 29, generator=gen)
        nxt = {}
        for b, env in envs.items():
            tds[b]["action"] = action
            out, tds[b] = env.step_and_maybe_reset(tds[b])
            nxt[b] = out["next"]
        yield nxt


def _err(a, b, key) -> float:
    return (a[key].float() - b[key].float()).abs().max().item()


def test_flat_parity_obs_reward_done(flat_envs):
    for k, out in enumerate(_rollout(flat_envs, 10)):
        c, w = out["cpu"], out["warp"]
        assert _err(c, w, "proprio") < 3.4e-3, f"step {k}"
        assert _err(c, w, "critic_proprio") < 3.4e-3, f"step {k}"
        assert _err(c, w, "height_map") < 6e-6 and _err(c, w, "critic_height_map") < 6e-6, f"step {k}"
        if k:
            assert _err(c, w, "reward") < 3e-5, f"step {k}"
            assert torch.equal(c["done"], w["done"]) and torch.equal(c["terminated"], w["terminated"])


def _step_errors(env, ref, out, ref_out) -> torch.Tensor:
    """(N,) worst |env - ref| per env over the observations, the reward and the backends' qpos/qvel."""
    per_key = [(out[k] - ref_out[k]).abs().flatten(1).amax(1) for k in (*OBS_KEYS, "reward")]
    per_key += [(getattr(env.backend, k) - getattr(ref.backend, k)).abs().amax(1) for k in ("qpos", "qvel")]
    return torch.stack(per_key).amax(0)


@pytest.mark.parametrize("randomised", [*SWITCHES, "all"])
def test_flat_parity_per_randomisation(randomised):
    """Each stage-2 randomisation alone, and all of them, from one state per step (module docstring).

    A third env, the CPU backend with that randomisation switched off, shows it has an effect the parity
    check would catch: it misses the bound in at least 10 of the 40 env-steps. Pushes come every third
    step (``push_interval_s`` 0.06 s) so that 10 steps hold some.
    """
    on = set(SWITCHES) if randomised == "all" else {randomised}
    flags = {s: s in on for s in SWITCHES}
    ref = make_env("cpu", N, stage=2, terrain="flat", seed=0, push_interval_s=0.06, **flags)
    others = {"warp": make_env("warp", N, stage=2, terrain="flat", seed=0, push_interval_s=0.06, **flags),
              "off": make_env("cpu", N, stage=2, terrain="flat", seed=0, push_interval_s=0.06,
                              **{s: False for s in SWITCHES})}
    everyone = torch.ones(N, dtype=torch.bool)
    errors = {name: [] for name in others}
    for k, out in enumerate(_rollout({"ref": ref, **others}, 10)):
        if k == 0:
            for key in OBS_KEYS:
                assert _err(out["ref"], out["warp"], key) < 1e-4, f"reset {key}"
        else:
            for name, env in others.items():
                errors[name].append(_step_errors(env, ref, out[name], out["ref"]))
        for env in others.values():
            env.backend.set_state(everyone, ref.backend.qpos, ref.backend.qvel)
    warp, off = torch.stack(errors["warp"]), torch.stack(errors["off"])
    assert int((warp > STEP_TOL).sum()) <= 1 and warp.max() < GRAZE_TOL, f"warp vs cpu per env-step: {warp}"
    assert int((off > STEP_TOL).sum()) >= 10, f"{randomised} had no effect: {off}"


def test_stage1_layout_standing_parity():
    """Robots standing (zero action) on the stage-1 training layout: how far the contact sets move them.

    Measured (``benchmarks/backend_parity.py``, 16 robots, seeds 0-2) over 10 / 50 steps: base within
    2.1e-4 / 3.0e-3 m, joint positions within 8.1e-3 / 1.2e-2 rad, joint velocities within 1.5 / 3.1 rad/s
    (a single contact's onset), reward within 5.7e-4 / 7.4e-3. Bounds: about 3x the worst of those.
    """
    envs = _pair(None, stage=1)
    for k, out in enumerate(_rollout(envs, 50, scale=0.0)):
        c, w = out["cpu"], out["warp"]
        if k == 0:
            for key in OBS_KEYS:
                assert _err(c, w, key) < 1e-4, f"reset {key}"
            continue
        base, joint = _err(c, w, "base_pos_w"), (c["proprio"][:, 9:38] - w["proprio"][:, 9:38]).abs().max()
        base_tol, joint_tol, reward_tol = (6e-4, 2.5e-2, 2e-3) if k <= 10 else (1e-2, 4e-2, 2.5e-2)
        assert base < base_tol and joint < joint_tol, f"step {k}: base {base:.3g} m, joints {joint:.3g} rad"
        assert _err(c, w, "reward") < reward_tol, f"step {k}"
        assert _err(c, w, "proprio") < 10.0, f"step {k}"
        assert not c["done"].any() and not w["done"].any(), f"step {k}: a robot fell"


def test_stage2_terrain_parity(stage2_envs):
    for k, out in enumerate(_rollout(stage2_envs, 20)):
        c, w = out["cpu"], out["warp"]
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
