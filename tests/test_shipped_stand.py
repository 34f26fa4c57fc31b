"""The shipped CPU-trained stand policy (``checkpoints/g1_stand_cpu.pt``): its provenance, and its ONNX
export driving a plain MuJoCo G1 through the deployment runner, up for 5 s at the zero command, and up for
10 s on the map the simulated LiDAR perception builds (flat ground, and the start of the 70 cm gap)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from glad_rl.deploy.lidar.mid360 import Mid360Spec
from glad_rl.deploy.rehearsal import rehearse
from glad_rl.envs.terrain.real_courses import make_real_course
from glad_rl.training import load_checkpoint, load_policy
from glad_rl.training.flags import config_from_args, parse_args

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


def test_the_rehearse_command_says_it_stood_and_refuses_a_broken_model(exported, load_script, tmp_path,
                                                                       capsys):
    rehearse_command = load_script("recipes/rehearse_policy.py").main
    assert rehearse_command(["--policy", str(exported.onnx_path), "--seconds", "1"]) == 0
    said = f"{exported.onnx_path} on plain MuJoCo at command (0.0, 0.0, 0.0): stayed up for 1.0 s"
    assert capsys.readouterr().out.startswith(said)
    broken = tmp_path / "broken.onnx"
    broken.write_bytes(b"not an onnx model")
    broken.with_suffix(".json").write_text(exported.sidecar_path.read_text())
    with pytest.raises(SystemExit) as exit_info:
        rehearse_command(["--policy", str(broken)])
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1
    assert err.startswith(f"rehearse_policy.py: error: cannot load the ONNX model '{broken}': ")


def test_shipped_stand_policy_resumes_as_a_new_run_never_in_the_repository(tmp_path, load_script, monkeypatch,
                                                                         capsys):
    """The README's command from a repository's root: a shipped checkpoint is part of no run, so it
    resumes into a new runs/<its name> (said first), and the repository gains nothing else."""
    repo = tmp_path / "repo"
    (repo / "checkpoints").mkdir(parents=True)
    for path in (SHIPPED, SHIPPED.with_suffix(".json")):
        (repo / "checkpoints" / path.name).write_bytes(path.read_bytes())
    (repo / "README.md").write_text("a repository")
    monkeypatch.chdir(repo)
    argv = ["--resume", "checkpoints/g1_stand_cpu.pt", "--iterations", "481", "--no-progress"]
    assert load_script("recipes/ppo_glad.py").main(argv) == "done"
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "checkpoints/g1_stand_cpu.pt is not part of a run: resuming it as a new run in " \
                     "runs/g1_stand_cpu"
    assert sorted(p.name for p in repo.iterdir()) == ["README.md", "checkpoints", "runs"]
    assert sorted(p.name for p in (repo / "checkpoints").iterdir()) == ["g1_stand_cpu.json",
                                                                         "g1_stand_cpu.pt"]
    resumed = load_checkpoint(repo / "runs" / "g1_stand_cpu" / "checkpoints" / "last.pt")
    assert resumed["iteration"] == 481 and resumed["env_config"]["preset"] == "stand"
    again = config_from_args(parse_args(argv))[0]  # the same command again: another new run
    assert again.out == "runs/g1_stand_cpu_2" and again.resume == "checkpoints/g1_stand_cpu.pt"
