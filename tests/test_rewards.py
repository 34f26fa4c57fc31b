"""Reward terms, env presets and standing commands."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from glad_rl.envs import make_env
from glad_rl.envs.config import ENV_PRESETS, REWARD_PARAMS, RewardConfig, make_config
from glad_rl.envs.rewards import TERMS, RewardInputs, compute_reward_terms, posture_std_walking
from glad_rl.envs.robots import g1


def test_every_weight_field_has_a_term_and_only_nonzero_weights_are_computed():
    weights = {f.name for f in dataclasses.fields(RewardConfig)} - REWARD_PARAMS
    assert weights == set(TERMS)
    cfg = RewardConfig(alive=0.0, posture=1.0)
    assert "alive" not in cfg.weights() and cfg.weights()["posture"] == 1.0


def _inputs(n=4, **kw):
    z = torch.zeros
    stand = torch.as_tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    std = torch.tensor(posture_std_walking(g1.JOINT_NAMES, RewardConfig().posture_std_walking))
    base = dict(lin_vel_b=z(n, 3), ang_vel_b=z(n, 3), gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1),
                command=z(n, 3), joint_pos=stand.repeat(n, 1), joint_limits_low=stand - 1,
                joint_limits_high=stand + 1, joint_pos_stand=stand, posture_std_walking=std, torques=z(n, 29),
                action=z(n, 29), prev_action=z(n, 29), feet_contact=torch.ones(n, 2, dtype=torch.bool),
                touchdown=torch.zeros(n, 2, dtype=torch.bool), air_time=z(n, 2), feet_vel_w=z(n, 2, 3),
                foot_height=z(n, 2), swing_peak=z(n, 2), undesired_count=z(n),
                terminated=torch.zeros(n, dtype=torch.bool))
    return RewardInputs(**{**base, **kw})


def test_walk_terms_at_the_stand_pose_and_away_from_it():
    cfg = make_config(1, preset="walk").rewards
    x = _inputs()
    terms = compute_reward_terms(x, cfg)
    assert set(terms) == set(cfg.weights())
    for name in ("upright", "posture"):
        torch.testing.assert_close(terms[name], torch.ones(4))
    q = x.joint_pos.clone()
    q[:, g1.JOINT_NAMES.index("left_knee_joint")] += 0.35  # one walking std on one of 29 joints
    moving = torch.tensor([[1.0, 0.0, 0.0]]).repeat(4, 1)
    walking = compute_reward_terms(_inputs(joint_pos=q, command=moving), cfg)["posture"]
    standing = compute_reward_terms(_inputs(joint_pos=q), cfg)["posture"]
    torch.testing.assert_close(walking, torch.full((4,), torch.exp(torch.tensor(-1 / 29)).item()))
    assert (standing < walking).all()  # the standing std (0.05 rad) is much tighter


def test_foot_terms_charge_only_a_robot_asked_to_move():
    cfg = make_config(1, preset="walk").rewards
    feet = dict(foot_height=torch.full((2, 2), 0.02), feet_vel_w=torch.ones(2, 2, 3),
                touchdown=torch.ones(2, 2, dtype=torch.bool), swing_peak=torch.full((2, 2), 0.04))
    cmd = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    terms = compute_reward_terms(_inputs(n=2, command=cmd, **feet), cfg)
    speed = 2 ** 0.5
    torch.testing.assert_close(terms["foot_clearance"], torch.tensor([2 * 0.08**2 * speed, 0.0]))
    torch.testing.assert_close(terms["foot_swing_height"], torch.tensor([2 * 0.06**2, 0.0]))


def test_posture_std_table_must_cover_every_joint():
    with pytest.raises(ValueError, match="left_hip_pitch_joint"):
        posture_std_walking(g1.JOINT_NAMES, (("knee", 0.3),))
    with pytest.raises(ValueError, match="must be > 0"):
        posture_std_walking(("knee",), (("knee", 0.0),))


def test_presets_apply_before_overrides_and_are_recorded():
    cfg = make_config(1, preset="walk", alive=0.5)
    assert cfg.preset == "walk" and cfg.rewards.alive == 0.5 and cfg.rewards.termination == 0.0
    assert cfg.commands.standing_fraction == ENV_PRESETS["walk"]["standing_fraction"]
    assert "flat" in cfg.layout_types and make_config(1).preset == "paper"
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        make_config(1, preset="fast")


def test_standing_commands_are_zero_including_the_yaw_rate():
    env = make_env(num_envs=64, terrain="flat", seed=3, standing_fraction=0.5, preset="walk")
    env.reset()
    stand = env.commands.standing
    assert 15 < int(stand.sum()) < 49
    assert (env.commands.command[stand] == 0).all()
    assert (env.commands.command[~stand, 0] > 0).all()
    with pytest.raises(ValueError, match="standing_fraction"):
        make_env(num_envs=1, terrain="flat", standing_fraction=1.5)


def test_walk_preset_env_reports_its_terms():
    env = make_env(num_envs=2, terrain="flat", seed=0, preset="walk")
    td = env.reset()
    td["action"] = torch.zeros(2, 29)
    out = env.step(td)["next"]
    assert set(out["reward_terms"].keys()) == set(env.cfg.rewards.weights())
    total = sum(v for v in out["reward_terms"].values())
    torch.testing.assert_close(total, out["reward"])
