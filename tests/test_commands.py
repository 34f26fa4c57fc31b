"""Velocity commands: mjlab's command mix in the walk preset, the paper's elsewhere, a vx-range curriculum."""

from __future__ import annotations

import pytest
import torch

from glad_rl.envs import make_env
from glad_rl.envs.commands import FORWARD_MIN_VX, VelocityCommand
from glad_rl.envs.config import CommandConfig, make_config


def _resampled(cfg: CommandConfig, n: int = 20000, seed: int = 0) -> VelocityCommand:
    cmd = VelocityCommand(cfg, n, torch.device("cpu"))
    gen = torch.Generator().manual_seed(seed)
    cmd.resample(torch.ones(n, dtype=torch.bool), cmd.draw(gen))
    cmd.update(torch.zeros(n), 0.0, cmd.draw(gen))
    return cmd


def test_walk_preset_draws_mjlabs_shares_of_heading_forward_and_standing_commands():
    cfg = make_config(1, preset="walk").commands
    cmd = _resampled(cfg)
    vx, yaw = cmd.command[:, 0], cmd.command[:, 2]
    stand, control = cmd.standing, cmd.heading_control
    assert abs(stand.float().mean() - 0.1) < 0.01 and abs(control.float().mean() - 0.3) < 0.01
    assert (cmd.command[stand] == 0).all()
    free = ~stand & ~control  # yaw rate drawn, or 0 for a forward-only command
    forward = free & (yaw == 0)
    assert abs(forward.float().sum() / free.float().sum() - 0.2) < 0.02
    assert (vx[forward] >= FORWARD_MIN_VX).all() and yaw[free].abs().max() <= 0.5
    assert vx.max() <= 1.0 and (cmd.command[:, 1] == 0).all()  # the curriculum's start; vy = 0 (paper)
    interval = cmd.time_left
    assert interval.min() >= 3.0 and interval.max() <= 8.0 and abs(interval.mean() - 5.5) < 0.05


def test_paper_commands_are_all_heading_controlled_every_ten_seconds():
    cmd = _resampled(make_config(1).commands, n=1000)
    assert cmd.heading_control.all() and not cmd.standing.any()
    assert (cmd.time_left == 10.0).all() and cmd.command[:, 0].max() > 1.4


def test_lane_robots_stay_heading_controlled():
    cfg = CommandConfig(heading_fraction=0.0)
    cmd = VelocityCommand(cfg, 4, torch.device("cpu"))
    cmd.lane_heading = torch.tensor([0.5, float("nan"), 0.5, float("nan")])
    cmd.resample(torch.ones(4, dtype=torch.bool), cmd.draw(torch.Generator().manual_seed(0)))
    assert cmd.heading_control.tolist() == [True, False, True, False]
    assert cmd.heading[[0, 2]].tolist() == [0.5, 0.5]


@pytest.mark.parametrize("field, value", [("heading_fraction", 1.2), ("forward_fraction", -0.1),
                                          ("standing_fraction", 1.5), ("resample_s", (8.0, 3.0)),
                                          ("resample_s", 0.0), ("vx_start_max", 2.0)])
def test_bad_command_config_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        VelocityCommand(CommandConfig(**{field: value}), 1, torch.device("cpu"))


def _tracking_step(cmd: VelocityCommand, vx_actual: torch.Tensor, dt: float = 0.5) -> None:
    cmd.track(torch.stack((vx_actual, torch.zeros_like(vx_actual), torch.zeros_like(vx_actual)), -1), dt)


def test_vx_range_widens_only_when_the_top_speed_is_tracked_within_the_threshold():
    cfg = CommandConfig(vx_start_max=1.0, vx_widen_window_s=1.0)  # 2 steps of 0.5 s a window
    cmd = VelocityCommand(cfg, 3, torch.device("cpu"))
    cmd.command = torch.tensor([[1.0, 0.0, 0.0], [0.95, 0.0, 0.0], [0.3, 0.0, 0.0]])  # 2 in the top band
    # Errors 0.1 and 0.3 in the band: mean 0.2, not under 0.2; the slow robot's 0.3 is not counted.
    for _ in range(2):
        _tracking_step(cmd, torch.tensor([0.9, 0.65, 0.0]))
    assert cmd.vx_max.item() == pytest.approx(1.0)
    for _ in range(2):  # errors 0.1 and 0.25: mean 0.175
        _tracking_step(cmd, torch.tensor([0.9, 0.7, 0.0]))
    assert cmd.vx_max.item() == pytest.approx(1.1)
    cmd.command[:, 0] = torch.tensor([1.5, 1.5, 0.0])
    for _ in range(20):  # perfect tracking: widens a step a window, up to vx_range's 1.5
        _tracking_step(cmd, torch.tensor([1.5, 1.5, 0.0]))
    assert cmd.vx_max.item() == pytest.approx(1.5)


def test_vx_range_curriculum_draws_under_its_top_and_survives_a_state_round_trip():
    cfg = CommandConfig(vx_start_max=0.6)
    cmd = _resampled(cfg, n=2000)
    assert cmd.command[:, 0].max() <= 0.6
    cmd.vx_max = torch.tensor(0.9)
    other = VelocityCommand(cfg, 2000, torch.device("cpu"))
    other.load_state_dict(cmd.state_dict())
    assert other.vx_max.item() == pytest.approx(0.9)


def test_standing_commands_are_zero_including_the_yaw_rate():
    env = make_env(num_envs=64, terrain="flat", seed=3, standing_fraction=0.5, preset="walk")
    env.reset()
    stand = env.commands.standing
    assert 15 < int(stand.sum()) < 49
    assert (env.commands.command[stand] == 0).all()
    assert (env.commands.command[~stand, 0] > 0).all()
    with pytest.raises(ValueError, match="standing_fraction"):
        make_env(num_envs=1, terrain="flat", standing_fraction=1.5)
