"""The remote's bytes and the stick command, on hand-packed ``wireless_remote`` values (unitree_rl_gym's
layout: key word at 2, lx 4, rx 8, ry 12, ly 20, little-endian)."""

from __future__ import annotations

import math
import re
import struct

import numpy as np
import pytest

from glad_rl.deploy.g1_remote import BUTTONS, StickCommand, check_trained_range, encode_remote, remote_sticks


def _packed(keys=0, lx=0.0, rx=0.0, ry=0.0, ly=0.0) -> bytes:
    data = bytearray(40)
    data[2:4] = struct.pack("<H", keys)
    data[4:8], data[8:12], data[12:16] = struct.pack("<f", lx), struct.pack("<f", rx), struct.pack("<f", ry)
    data[20:24] = struct.pack("<f", ly)
    return bytes(data)


def test_sticks_are_read_at_unitree_rl_gyms_offsets():
    got = remote_sticks(_packed(lx=0.25, rx=-0.5, ry=0.75, ly=-1.0))
    assert got == {"lx": 0.25, "rx": -0.5, "ry": 0.75, "ly": -1.0}


def test_encode_remote_writes_the_same_bytes_as_a_hand_packed_one():
    assert encode_remote(BUTTONS["A"] | BUTTONS["start"], ly=0.5, rx=0.125).tobytes() == _packed(
        keys=(1 << 8) | (1 << 2), ly=0.5, rx=0.125
    )
    assert encode_remote().tobytes() == bytes(40)


def test_encode_remote_refuses_an_unknown_stick():
    with pytest.raises(ValueError, match="unknown stick.*'lz'"):
        encode_remote(lz=0.3)


def test_stick_command_is_ly_minus_lx_minus_rx_times_the_maxima():
    sticks = StickCommand(max_vx=1.2, max_vy=0.4, max_yaw_rate=0.8, deadzone=0.05)
    # (ly, -lx, -rx) = (0.5, -0.25, 0.5) -> (0.6 m/s, -0.1 m/s, 0.4 rad/s)
    got = sticks({"lx": 0.25, "rx": -0.5, "ry": 0.9, "ly": 0.5})
    np.testing.assert_allclose(got, [0.6, -0.1, 0.4], rtol=1e-6)


def test_stick_command_defaults_forward_only_no_vy_deadzone_and_clip():
    sticks = StickCommand()  # max_vx 1.0, max_vy 0, yaw 0.5, deadzone 0.05
    assert sticks({"lx": 0.0, "rx": 0.0, "ry": 0.0, "ly": -0.8}).tolist() == [0.0, 0.0, 0.0]  # no backward
    assert sticks({"lx": 1.0, "rx": 0.0, "ry": 0.0, "ly": 0.0}).tolist() == [0.0, 0.0, 0.0]  # vy 0
    assert sticks({"lx": 0.0, "rx": 0.04, "ry": 0.0, "ly": 0.049}).tolist() == [0.0, 0.0, 0.0]  # deadzone
    got = sticks({"lx": 0.0, "rx": -3.0, "ry": 0.0, "ly": 2.0})  # out of [-1, 1]: clipped
    np.testing.assert_allclose(got, [1.0, 0.0, 0.5])


def test_a_non_finite_stick_is_an_error_naming_it():
    with pytest.raises(ValueError, match=r"remote stick rx is not finite \(nan\)"):
        StickCommand()({"lx": 0.0, "rx": math.nan, "ry": 0.0, "ly": 0.5})


@pytest.mark.parametrize("bad", [{"max_vx": -1.0}, {"max_yaw_rate": math.inf}, {"deadzone": 1.0}])
def test_bad_limits_are_refused(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        StickCommand(**bad)


_META = {"env_config": {"commands": {"vx_range": [0.0, 1.5], "yaw_rate_limit": 0.5}}}


def test_commands_within_the_trained_range_pass():
    check_trained_range(_META, (0.0, 1.5), 0.5)
    check_trained_range({"version": 1}, (0.0, 9.0), 9.0, vy=1.0)  # an old sidecar: nothing to check against


@pytest.mark.parametrize(
    ("vx", "yaw", "vy", "match"),
    [
        ((0.0, 2.0), 0.5, 0.0, r"vx up to 2.0 .* outside the trained vx range \[0.0, 1.5\]"),
        ((-0.5, -0.5), 0.0, 0.0, r"outside the trained vx range"),
        ((0.0, 1.0), 0.8, 0.0, r"yaw rate 0.8 rad/s is above the trained limit 0.5"),
        ((0.5, 0.5), 0.0, 0.3, r"vy 0.3 m/s: the policy was trained with vy = 0"),
    ],
)
def test_commands_beyond_the_trained_range_are_refused(vx, yaw, vy, match):
    with pytest.raises(ValueError, match=match):
        check_trained_range(_META, vx, yaw, vy)


@pytest.mark.parametrize(
    ("flags", "match"),
    [
        (["--command", "2,0,0"], "vx up to 2.0 .* outside the trained vx range"),
        (["--sticks", "--max-vx", "1.6"], "vx up to 1.6 .* outside the trained vx range"),
        (["--sticks", "--max-yaw-rate", "0.9"], "yaw rate 0.9 rad/s is above the trained limit"),
        (["--command", "1,nan,0"], "--command must be three finite"),
        (["--command-slew", "0.5,0,1"], "--command-slew must be three comma-separated rates > 0"),
        (["--command-slew", "0.5,1"], "--command-slew must be three .* got '0.5,1'"),
    ],
)
def test_deploy_g1_refuses_commands_the_policy_was_not_trained_on(
    flags, match, shipped_stand_export, load_script, capsys
):
    pytest.importorskip("cyclonedds", reason="the g1 extra (Cyclone DDS 0.10.2) is not installed")
    recipe = load_script("recipes/deploy_g1.py")
    with pytest.raises(SystemExit) as exit_info:
        recipe.main(["--policy", str(shipped_stand_export.onnx_path), "--sim", *flags])
    assert exit_info.value.code == 2
    assert re.search(match, capsys.readouterr().err)
