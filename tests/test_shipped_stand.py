"""The shipped CPU-trained stand policy (``checkpoints/g1_stand_cpu.pt``): its provenance, and its ONNX
export driving a plain MuJoCo G1 through the deployment runner, up for 5 s at the zero command, and up for
10 s on the map the simulated LiDAR perception builds (flat ground, and the start of the 70 cm gap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from glad_rl.deploy import export_policy
from glad_rl.deploy.lidar.mid360 import Mid360Spec
from glad_rl.deploy.rehearsal import rehearse
from glad_rl.envs.terrain.real_courses import make_real_course
from glad_rl.training import load_checkpoint, load_policy

CHECKPOINTS = Path(__file__).resolve().parents[1] / "checkpoints"
SHIPPED = CHECKPOINTS / "g1_stand_cpu.pt"


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export_policy(SHIPPED, tmp_path_factory.mktemp("stand") / "g1_stand_cpu.onnx")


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


#: A quarter of the Mid-360's point rate keeps these 10 s rehearsals near a second of CPU each.
SPARSE_LIDAR = {"spec": Mid360Spec(point_rate_hz=50_000), "seed": 0}


def test_exported_stand_policy_stays_up_ten_seconds_on_the_lidar_map(exported, one_torch_thread):
    """Deterministic (the same seed, the same path); most of the map is the sensor's blind zone, filled."""
    flat = rehearse(exported.onnx_path, command=(0.0, 0.0, 0.0), seconds=10.0, perception="lidar",
                    lidar=SPARSE_LIDAR)
    assert not flat.fell and flat.time_s == pytest.approx(10.0)
    assert 0.3 < flat.hole_fraction.mean() < 0.9
    again = rehearse(exported.onnx_path, command=(0.0, 0.0, 0.0), seconds=1.0, perception="lidar",
                     lidar=SPARSE_LIDAR)
    np.testing.assert_array_equal(again.base_xy, flat.base_xy[:len(again.base_xy)])
    gap = make_real_course("gap")
    start = rehearse(exported.onnx_path, command=(0.0, 0.0, 0.0), seconds=10.0, terrain=gap.grid,
                     spawn_xy=gap.spawn_pose[:2], perception="lidar", lidar=SPARSE_LIDAR)
    assert not start.fell and start.time_s == pytest.approx(10.0)


def test_shipped_stand_policy_resumes_training(tmp_path, load_script):
    out = tmp_path / "resumed"
    status = load_script("recipes/ppo_glad.py").main(
        ["--resume", str(SHIPPED), "--out", str(out), "--iterations", "481", "--no-progress"])
    assert status == "done"
    resumed = load_checkpoint(out / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 481 and resumed["env_config"]["preset"] == "stand"
