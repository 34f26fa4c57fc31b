"""examples/glad_in_your_pipeline.py: GLAD inside a foreign TorchRL PPO pipeline (runs end to end, keeps
PPO's ratio == 1 contract, the foreign env passes torchrl's spec check)."""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from glad_rl.modules import replay_gumbel_noise

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "glad_in_your_pipeline.py"


@pytest.fixture(scope="module")
def example(load_script):
    return load_script("examples/glad_in_your_pipeline.py")


def test_foreign_env_passes_check_env_specs(example):
    env = example.BumpyCorridorEnv(num_envs=3, seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td[example.SCAN_KEY].shape == (3, 17, 11, 3) and td[example.OBS_KEY].shape == (3, 3)


def test_glad_replays_its_draws_in_the_foreign_pipeline(example):
    """Inside replay_gumbel_noise the loss's re-run of the actor gives the rollout's action distribution
    (so PPO's first importance ratio is 1); outside it, fresh Gumbel draws pick other features.

    Compared on the distribution's parameters: recomputing a TanhNormal log-prob from the squashed action
    adds float32 atanh rounding near the bounds (~1e-5) that has nothing to do with GLAD."""
    env = example.make_env(num_envs=4, seed=0)
    actor, _ = example.make_ppo_models(env, seed=0)
    with torch.random.fork_rng(devices=[]), torch.no_grad():
        torch.manual_seed(0)  # the action samples
        batch = env.rollout(6, actor, break_when_any_done=False).reshape(-1)

    def max_param_error():
        with torch.no_grad():
            params = actor.get_dist_params(batch.exclude("loc", "scale"))
        return max((params[k] - batch[k]).abs().max().item() for k in ("loc", "scale"))

    with replay_gumbel_noise(actor):
        assert max_param_error() < 1e-5
    assert max_param_error() > 1e-4


def test_example_script_runs_end_to_end():
    # One torch thread: on the shared 2-core CI machine spinning intra-op threads make it ~3x slower.
    out = subprocess.run([sys.executable, str(SCRIPT), "--iterations", "2"], check=True, timeout=300,
                         capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
    lines = [line for line in out.splitlines() if line.startswith("iteration=")]
    assert lines == out.splitlines() and "\x1b[" not in out  # nothing else, no raw colour codes
    assert [re.search(r"iteration=(\d+)", line).group(1) for line in lines] == ["0", "1"]
    for name in ("loss_objective", "loss_critic", "reward_per_step", "eval_reward_per_step"):
        value = float(re.search(rf"{name}=(\S+)", lines[-1]).group(1))
        assert math.isfinite(value), name
    assert "nan" not in out.lower()  # episode_reward appears only once an episode has ended
