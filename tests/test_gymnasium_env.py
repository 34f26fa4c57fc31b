"""Gymnasium face of the G1 env: check_env, parity with the native env, the vector form, torchrl's GymEnv."""

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from gymnasium.utils.passive_env_checker import data_shares_objects
from gymnasium.vector import AutoresetMode
from torchrl.data import Bounded, Unbounded
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

import glad_rl
from glad_rl.envs import make_env
from glad_rl.envs.gymnasium_env import G1TerrainGymEnv, G1TerrainVectorEnv

ENV_ID = glad_rl.ENV_ID
# Stage 2 (noise, drift, pushes every 0.1 s) so that every random draw is exercised; 0.2 s episodes so
# that truncation (10 steps) happens inside the rollouts.
KW = dict(stage=2, terrain="flat", push_interval_s=0.1, episode_length_s=0.2)
# What check_env may say about this env by design: unbounded observations (the native specs are
# Unbounded) and the action box [-3, 3] (the native action clip; not [-1, 1]).
ALLOWED_WARNINGS = ("minimum value is -infinity", "maximum value is infinity",
                    "recommend using a symmetric and normalized space")


def _actions(steps, shape, seed=0):
    gen = torch.Generator().manual_seed(seed)
    return [(0.5 * torch.randn(shape, generator=gen)).numpy() for _ in range(steps)]


def test_registered_and_check_env_passes():
    env = gymnasium.make(ENV_ID, **KW)
    assert isinstance(env.unwrapped, G1TerrainGymEnv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    unexpected = [str(w.message) for w in caught if not any(a in str(w.message) for a in ALLOWED_WARNINGS)]
    assert not unexpected
    env.close()


def test_spaces_are_the_native_specs():
    env = gymnasium.make(ENV_ID, terrain="flat").unwrapped
    native = env.env
    assert set(env.observation_space.spaces) == {"proprio", "height_map"}
    for key, shape in (("proprio", (96,)), ("height_map", (33, 21, 3))):
        space, spec = env.observation_space[key], native.observation_spec[key][0]
        assert space.shape == tuple(spec.shape) == shape and space.dtype == np.float32
        assert np.isinf(space.low).all() and np.isinf(space.high).all()
    low, high = native.action_spec.space.low[0].numpy(), native.action_spec.space.high[0].numpy()
    assert env.action_space.shape == (29,) and env.action_space.dtype == np.float32
    assert np.array_equal(env.action_space.low, low) and np.array_equal(env.action_space.high, high)
    assert np.all(env.action_space.high == native.cfg.action_clip)


def test_seeded_rollout_equals_native_rollout():
    """gymnasium reset(seed) + step == native set_seed + reset + step, bit for bit, across a truncation."""
    gym_env = gymnasium.make(ENV_ID, **KW)
    native = make_env(num_envs=1, **KW)
    obs, info = gym_env.reset(seed=7)
    native.set_seed(7)
    td = native.reset()
    ends = 0
    for a in _actions(25, (29,)):
        for key in ("proprio", "height_map"):
            assert np.array_equal(obs[key], td[key][0].numpy())
        assert np.array_equal(info["critic_proprio"], td["critic_proprio"][0].numpy())
        obs, reward, terminated, truncated, info = gym_env.step(a)
        td["action"] = torch.as_tensor(a)[None]
        nxt = native.step(td)["next"]
        assert reward == nxt["reward"].item() and isinstance(reward, float)
        assert (terminated, truncated) == (nxt["terminated"].item(), nxt["truncated"].item())
        terms = {k: v.item() for k, v in nxt["reward_terms"].items()}
        assert info["reward_terms"] == terms
        assert sum(terms.values()) == pytest.approx(reward, abs=1e-6)
        td = nxt
        if terminated or truncated:
            ends += 1
            obs, info = gym_env.reset()
            td = native.reset()
    assert ends == 2  # two truncations at 10 steps each
    gym_env.close()


def test_reset_options_and_bad_input():
    env = gymnasium.make(ENV_ID, seed=0, layout_types=("stairs_up", "slopes"), layout_tile_size=4.0,
                         layout_resolution=0.05).unwrapped
    _, info = env.reset(seed=0, options={"terrain_level": 7})
    assert info["terrain_level"] == 7
    _, info = env.reset()
    assert info["terrain_level"] == 7  # kept until changed
    with pytest.raises(ValueError, match="bogus"):
        env.reset(options={"bogus": 1})
    with pytest.raises(ValueError, match=r"\(28,\)"):
        env.step(np.zeros(28, np.float32))
    with pytest.raises(TypeError, match="frameskip"):  # Python's convention, relied on by torchrl's GymEnv
        gymnasium.make(ENV_ID, terrain="flat", frameskip=2)


def test_step_after_the_episode_ended_warns_until_reset():
    env = gymnasium.make(ENV_ID, terrain="flat", episode_length_s=0.04)  # truncated after 2 steps
    action = np.zeros(29, np.float32)

    def reset_warnings(steps):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            flags = [env.step(action)[3] for _ in range(steps)]
        return flags, [str(w.message) for w in caught if "call reset()" in str(w.message)]

    env.reset(seed=0)
    assert reset_warnings(2) == ([False, True], [])
    flags, said = reset_warnings(1)
    assert len(said) == 1 and "terminated or truncated" in said[0]
    env.reset()
    assert reset_warnings(1)[1] == []
    env.close()


def test_torchrl_gymenv_round_trip_matches_native_specs():
    env = GymEnv(ENV_ID, terrain="flat")
    native = make_env(num_envs=1, terrain="flat")
    assert set(env.observation_spec.keys()) == {"proprio", "height_map"}
    for key in ("proprio", "height_map"):
        ours, theirs = env.observation_spec[key], native.observation_spec[key][0]
        assert isinstance(ours, Unbounded) and isinstance(theirs, Unbounded)
        assert ours.shape == theirs.shape and ours.dtype == theirs.dtype
    act, native_act = env.action_spec, native.action_spec[0]
    assert isinstance(act, Bounded) and act.shape == native_act.shape and act.dtype == native_act.dtype
    assert torch.equal(act.space.low, native_act.space.low)
    assert torch.equal(act.space.high, native_act.space.high)
    assert env.reward_spec.shape == native.reward_spec[0].shape and env.reward_spec.dtype == torch.float32
    for key in ("done", "terminated", "truncated"):
        assert env.done_spec[key].shape == native.done_spec[key][0].shape
        assert env.done_spec[key].dtype == native.done_spec[key].dtype == torch.bool
    check_env_specs(env, seed=0)


def test_make_by_module_id_without_importing_glad_rl():
    code = ("import sys, gymnasium\n"
            "env = gymnasium.make('glad_rl:glad_rl/G1Terrain-v0', terrain='flat')\n"
            "obs, _ = env.reset(seed=0)\n"
            "assert obs['height_map'].shape == (33, 21, 3)\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)


def _native_same_step_rollout(native, actions, seed):
    """Native torchrl loop with auto-reset (what the collectors run): per step (obs, final step td)."""
    native.set_seed(seed)
    td = native.reset()
    outs = []
    for a in actions:
        td["action"] = torch.as_tensor(a)
        out, td = native.step_and_maybe_reset(td)
        outs.append((td.clone(), out["next"].clone()))
    return outs


def test_vector_same_step_equals_native_autoreset_rollout():
    venv = gymnasium.make_vec(ENV_ID, num_envs=3, **KW)
    assert isinstance(venv.unwrapped, G1TerrainVectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert venv.observation_space["height_map"].shape == (3, 33, 21, 3)
    actions = _actions(12, (3, 29))
    native = _native_same_step_rollout(make_env(num_envs=3, **KW), actions, seed=5)
    obs, info = venv.reset(seed=5)
    previous = [(obs, info)]
    for a, (td, step) in zip(actions, native, strict=True):
        obs, reward, terminated, truncated, info = venv.step(a)
        for key in ("proprio", "height_map"):
            assert np.array_equal(obs[key], td[key].numpy())
        assert np.array_equal(reward, step["reward"][:, 0].numpy())
        assert np.array_equal(terminated, step["terminated"][:, 0].numpy())
        assert np.array_equal(truncated, step["truncated"][:, 0].numpy())
        assert np.array_equal(info["reward_terms"]["alive"], td["reward_terms", "alive"][:, 0].numpy())
        assert info["_reward_terms"].all() and info["reward_terms"]["_alive"].all()
        assert info["terrain_level"].shape == (3,) and info["fell"].shape == (3,)
        done = terminated | truncated
        if done.any():
            assert np.array_equal(info["_final_obs"], done)
            for i in np.flatnonzero(done):
                assert np.array_equal(info["final_obs"][i]["proprio"], step["proprio"][i].numpy())
            assert np.array_equal(info["final_info"]["reward_terms"]["alive"][done],
                                  step["reward_terms", "alive"][done, 0].numpy())
            assert np.array_equal(info["final_info"]["_fell"], done)
        else:
            assert "final_obs" not in info
        for old_obs, old_info in previous:
            assert not data_shares_objects(obs, old_obs) and not data_shares_objects(info, old_info)
        previous.append((obs, info))
    assert sum("final_obs" in i for _, i in previous) == 1  # all three truncate together at step 10
    venv.close()


def test_vector_disabled_mode_partial_reset_matches_native():
    venv = gymnasium.make_vec(ENV_ID, num_envs=3, autoreset_mode="Disabled", **KW)
    native = make_env(num_envs=3, **KW)
    venv.reset(seed=3)
    native.set_seed(3)
    td = native.reset()
    for a in _actions(11, (3, 29)):
        obs, _, _, truncated, _ = venv.step(a)
        td["action"] = torch.as_tensor(a)
        td = native.step(td)["next"]
    assert truncated.all()  # not reset by step in this mode
    mask = np.array([True, False, True])
    obs, info = venv.reset(options={"reset_mask": mask})
    td["_reset"] = torch.as_tensor(mask)[:, None]
    td = native.reset(td.exclude("action"))
    assert np.array_equal(obs["proprio"], td["proprio"].numpy())
    assert np.array_equal(info["episode_distance"][mask], np.zeros(2, np.float32))
    assert info["episode_distance"][1] > 0
    with pytest.raises(ValueError, match=r"\(3,\) bool"):
        venv.reset(options={"reset_mask": np.ones(2, bool)})
    with pytest.raises(ValueError, match="NextStep"):
        G1TerrainVectorEnv(native, autoreset_mode=AutoresetMode.NEXT_STEP)
    with pytest.raises(ValueError, match="num_envs=3"):
        G1TerrainGymEnv(native)


def test_vector_works_under_gymnasium_vector_wrappers():
    venv = gymnasium.wrappers.vector.RecordEpisodeStatistics(
        gymnasium.make_vec(ENV_ID, num_envs=2, terrain="flat", episode_length_s=0.1))
    venv.reset(seed=0)
    for a in _actions(5, (2, 29)):
        _, reward, _, truncated, info = venv.step(a)
    assert truncated.all() and info["_episode"].all()
    assert np.array_equal(info["episode"]["l"], np.array([5, 5]))


def test_unusable_device_is_refused_in_one_line(monkeypatch):
    """``device="cuda"`` where torch sees no CUDA device: a ValueError naming the device, not torch's
    bare AssertionError from inside the env build."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    for make in (lambda **kw: gymnasium.make(ENV_ID, terrain="flat", **kw),
                 lambda **kw: gymnasium.make_vec(ENV_ID, num_envs=2, terrain="flat", **kw)):
        with pytest.raises(ValueError, match=r"^device 'cuda': torch sees no CUDA device here; pass "
                                             r"device='cpu'$"):
            make(device="cuda")
        with pytest.raises(ValueError, match="device 'gpu' is not a torch device"):
            make(device="gpu")
