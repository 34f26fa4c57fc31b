"""examples/glad_with_torchrl_trainer.py: torchrl's own PPOTrainer trains GLAD on the G1 env (runs end to end;
its hooks keep PPO's ratio == 1 contract)."""

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.objectives.value import GAE

from glad_rl.modules import TerrainEncoder

SCRIPT = Path(__file__).resolve().parents[1] / "examples" / "glad_with_torchrl_trainer.py"

pytestmark = pytest.mark.slow


def test_glad_hooks_make_the_trainers_loss_replay_the_rollout(load_script, one_torch_thread):
    example = load_script("examples/glad_with_torchrl_trainer.py")
    trainer = example.make_trainer(example.parse_args(["--num-envs", "2", "--steps-per-env", "8"]))
    loss = trainer.loss_module
    batch = next(iter(trainer.collector))
    trainer.collector.shutdown()
    with torch.no_grad():
        GAE(gamma=0.99, lmbda=0.95, value_network=loss.critic_network)(batch)
    hooks = example.GLADHooks(loss.actor_network)
    hooks.enter_replay()
    try:
        with torch.no_grad():
            out = loss(batch.reshape(-1))
    finally:
        hooks.leave_replay()
    assert abs(out["kl_approx"].item()) < 1e-6 and out["clip_fraction"].item() == 0.0
    encoders = [m for m in loss.actor_network.modules() if isinstance(m, TerrainEncoder)]
    assert encoders and not any(enc.replay_noise for enc in encoders)  # the collector draws fresh noise


def test_example_script_trains_with_torchrls_ppo_trainer():
    # One torch thread: on the shared 2-core CI machine spinning intra-op threads make it ~3x slower.
    args = ["--iterations", "2", "--num-envs", "2", "--steps-per-env", "8", "--epochs", "1"]
    out = subprocess.run([sys.executable, str(SCRIPT), *args], check=True, timeout=600, capture_output=True,
                         text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}).stdout
    lines = out.splitlines()
    assert [re.match(r"iteration=(\d+) ", line).group(1) for line in lines] == ["0", "1"]
    for name in ("loss_objective", "loss_critic", "loss_entropy", "kl_approx"):
        assert math.isfinite(float(re.search(rf"\b{name}=(\S+)", lines[-1]).group(1))), name
