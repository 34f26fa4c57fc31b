"""The shipped CPU-trained stand policy (``checkpoints/g1_stand_cpu.pt``): its provenance, and its ONNX
export driving a plain MuJoCo G1 through the deployment runner, up for 5 s at the zero command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from glad_rl.deploy.rehearsal import rehearse
from glad_rl.training import load_checkpoint, load_policy

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
SHIPPED = CHECKPOINTS / "g1_stand_cpu.pt"


@pytest.fixture(scope="module")
def exported(shipped_stand_export):
    return shipped_stand_export


def test_shipped_stand_policy_is_stripped_and_says_how_it_was_trained():
    state = load_checkpoint(SHIPPED)
    assert state["optimizer"]["state"] == {} and SHIPPED.stat().st_size <= 8 * 2**20
    assert state["env_config"]["preset"] == "stand" and state["encoder"] == "glad"
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert meta["iterations"] == state["iteration"]
    for key in ("commit", "commands", "env_steps", "train_minutes", "machine", "stand_check"):
        assert key in meta, key
    assert meta["stand_check"]["passed"]
    load_policy(SHIPPED)


def test_exported_stand_policy_stays_up_five_seconds_on_plain_mujoco(exported):
    """Deterministic: the ONNX actor's mean action, MuJoCo's own PD, no noise; twice the same path."""
    first = rehearse(exported.onnx_path, command=(0.0, 0.0, 0.0), seconds=5.0)
    assert not first.fell and first.time_s == pytest.approx(5.0)
    again = rehearse(exported.onnx_path, command=(0.0, 0.0, 0.0), seconds=5.0)
    np.testing.assert_array_equal(first.base_xy, again.base_xy)


def test_shipped_stand_policy_resumes_training(tmp_path, load_script):
    out = tmp_path / "resumed"
    status = load_script("recipes/ppo_glad.py").main(
        ["--resume", str(SHIPPED), "--out", str(out), "--iterations", "481", "--no-progress"])
    assert status == "done"
    resumed = load_checkpoint(out / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 481 and resumed["env_config"]["preset"] == "stand"
