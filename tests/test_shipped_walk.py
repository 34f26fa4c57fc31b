"""The shipped stage-1 flat walking policy (``checkpoints/glad_s1_flat.pt``): its provenance and quality
check, and its ONNX export walking a plain MuJoCo G1 through the deployment runner."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from glad_rl.deploy.rehearsal import rehearse
from glad_rl.training import load_checkpoint, load_policy

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "glad_s1_flat.pt"
#: The shipping bar: at 1.0 m/s a tracking error of at most 0.2 m/s and at most 2 % falls (eval_walk), and
#: at least 3.5 m along x in 5 s from standing on plain MuJoCo.
MAX_TRACKING_ERROR, MAX_FALL_RATE, MIN_DISTANCE_5S = 0.2, 0.02, 3.5


def test_shipped_walk_policy_is_stripped_and_carries_its_chains_and_walk_check():
    state = load_checkpoint(SHIPPED)
    assert state["optimizer"]["state"] == {} and SHIPPED.stat().st_size <= 8 * 2**20
    assert state["env_config"]["preset"] == "walk" and state["encoder"] == "glad" and state["stage"] == 1
    meta = json.loads(SHIPPED.with_suffix(".json").read_text())
    assert meta["iterations"] == state["iteration"] == meta["chains"][-1]["iterations"]
    assert meta["chains"][-1]["init_from"] and meta["total"]["iterations"] > meta["iterations"]
    at_1 = next(r for r in meta["walk_check"]["results"] if r["command_vx"] == 1.0)["metrics"]
    assert at_1["tracking_error"] <= MAX_TRACKING_ERROR and at_1["fall_rate"] <= MAX_FALL_RATE
    load_policy(SHIPPED)


def test_exported_walk_policy_covers_the_shipping_distance_in_five_seconds(shipped_walk_export):
    """Deterministic (the ONNX actor's mean action, MuJoCo's own PD, no noise): twice the same path."""
    walked = rehearse(shipped_walk_export.onnx_path, command=(1.0, 0.0, 0.0), seconds=5.0)
    assert not walked.fell and walked.distance_x >= MIN_DISTANCE_5S
    again = rehearse(shipped_walk_export.onnx_path, command=(1.0, 0.0, 0.0), seconds=1.0)
    np.testing.assert_array_equal(again.base_xy, walked.base_xy[:len(again.base_xy)])


def test_exported_walk_policy_stands_at_the_zero_command(shipped_walk_export):
    stood = rehearse(shipped_walk_export.onnx_path, command=(0.0, 0.0, 0.0), seconds=5.0)
    assert not stood.fell
    assert np.linalg.norm(stood.base_xy[-1] - stood.base_xy[0]) < 0.2


def test_the_bridges_command_slew_keeps_the_start_of_a_walk_gentler(shipped_walk_export):
    """From standing to 1.0 m/s: the whole command at once against the bridge's slew (0.5 m/s per s, so
    0.5 m/s after 1 s): less distance in the first second, a slower fastest joint, |dq| per period and
    joint in the sidecar's order."""
    step = rehearse(shipped_walk_export.onnx_path, command=(1.0, 0.0, 0.0), seconds=1.0)
    slewed = rehearse(shipped_walk_export.onnx_path, command=(1.0, 0.0, 0.0), seconds=1.0,
                      command_slew=(0.5, 0.5, 1.0))
    assert step.joint_speed.shape == slewed.joint_speed.shape == (50, len(step.joint_names))
    assert step.joint_names == tuple(shipped_walk_export.metadata["joint_names"]) and step.dt == 0.02
    assert not slewed.fell and slewed.distance_x < step.distance_x
    assert slewed.joint_speed.max() < step.joint_speed.max()


def test_the_rehearse_command_names_the_fastest_joint(shipped_walk_export, load_script, capsys):
    rehearse_command = load_script("recipes/rehearse_policy.py").main
    assert rehearse_command(["--policy", str(shipped_walk_export.onnx_path), "--seconds", "1",
                             "--command", "1,0,0", "--command-slew", "0.5,0.5,1"]) == 0
    out = capsys.readouterr().out
    assert "stayed up for 1.0 s" in out and "fastest joint " in out
    assert "periods above the G1 bridge's 10 rad/s" in out
    with pytest.raises(SystemExit) as exit_info:
        rehearse_command(["--policy", str(shipped_walk_export.onnx_path), "--command-slew", "0,1,1"])
    assert exit_info.value.code == 2
    assert "--command-slew must be three comma-separated rates > 0, got '0,1,1'" in capsys.readouterr().err


@pytest.mark.parametrize("slew", [(0.5, 0.0, 1.0), (0.5, 1.0)])
def test_rehearse_refuses_a_slew_that_is_not_three_positive_rates(shipped_walk_export, slew):
    with pytest.raises(ValueError, match="command_slew must be three rates > 0"):
        rehearse(shipped_walk_export.onnx_path, seconds=0.1, command_slew=slew)


@pytest.mark.parametrize("slewed", [True, False])
def test_the_bridge_law_walks_the_shipped_walker_only_with_its_command_slew(shipped_walk_export, slewed):
    """The bridge's control law against the simulated G1 in lock step (no DDS, no clock: deterministic) at
    1.0 m/s: with the default slew it walks 8 s under Unitree's 10 rad/s bound (its peak is 9.1); with the
    command at once an ankle passes the bound and the robot is damped."""
    import math

    from glad_rl.deploy import PolicyRunner
    from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig
    from glad_rl.deploy.g1_sim import SimulatedG1, lockstep

    config = SafetyConfig() if slewed else SafetyConfig(command_slew=(math.inf,) * 3)
    controller = G1Controller(PolicyRunner(shipped_walk_export.onnx_path), config, command=(1.0, 0.0, 0.0),
                              auto_advance=True)
    sim = SimulatedG1()
    steps = lockstep(controller, sim, seconds=config.ramp_s + 8.0)
    if slewed:
        assert controller.phase == "policy", controller.reason
        assert max(s.max_joint_speed for s in steps if s.phase == "policy") < config.max_joint_vel
        assert sim.data.qpos[0] - sim.spawn_qpos[0] > 5.0  # 2 s of ramp to 1.0 m/s, then 6 s at it
    else:
        assert controller.phase == "damping" and "joint speed" in controller.reason
