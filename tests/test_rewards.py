"""Reward terms and env presets."""

from __future__ import annotations

import math

import pytest
import torch

from glad_rl.envs import make_env
from glad_rl.envs.config import RewardConfig, make_config
from glad_rl.envs.rewards import (
    RewardInputs,
    RewardTerm,
    compute_reward_terms,
    per_joint_std,
    swing_peak_update,
)
from glad_rl.envs.robots import g1


def test_every_field_is_a_term_owning_its_parameters_and_only_nonzero_weights_are_computed():
    terms = RewardConfig().terms()
    assert terms and all(isinstance(term, RewardTerm) for term in terms.values())
    cfg = make_config(1, alive=0.0, posture=1.0)
    assert "alive" not in cfg.rewards.weights() and cfg.rewards.weights()["posture"] == 1.0
    walk = make_config(1, "walk", **{"foot_clearance.target_height": 0.2})
    assert walk.rewards.foot_clearance.target_height == 0.2
    assert walk.rewards.foot_swing_height.target_height == 0.1


def _inputs(n=4, **kw):
    z = torch.zeros
    stand = torch.as_tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    base = dict(lin_vel_b=z(n, 3), ang_vel_b=z(n, 3), gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1),
                torso_gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1), torso_ang_vel_w=z(n, 3),
                angular_momentum=z(n, 3), command=z(n, 3), joint_pos=stand.repeat(n, 1), joint_vel=z(n, 29),
                joint_range=torch.stack((stand - 1, stand + 1), -1), joint_pos_stand=stand, torques=z(n, 29),
                action=z(n, 29), prev_action=z(n, 29), feet_contact=torch.ones(n, 2, dtype=torch.bool),
                touchdown=torch.zeros(n, 2, dtype=torch.bool), air_time=z(n, 2), feet_vel_w=z(n, 2, 3),
                feet_force=z(n, 2, 3), foot_height=z(n, 2), swing_peak=z(n, 2), self_contact_force=z(n),
                undesired_count=z(n), terminated=torch.zeros(n, dtype=torch.bool))
    return RewardInputs(**{**base, **kw})


def _walk_terms(**kw):
    return compute_reward_terms(_inputs(n=kw.pop("n", 2), **kw), make_config(1, preset="walk").rewards)


def _exp(v):
    return math.exp(v)


def test_mjlab_tracking_kernels_include_the_off_axis_velocities():
    t = torch.tensor
    terms = _walk_terms(n=2, command=t([[1.0, 0.0, 0.5], [0.0, 0.0, 0.0]]),
                        lin_vel_b=t([[0.5, 0.2, 0.1], [0.0, 0.0, 0.0]]),
                        ang_vel_b=t([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]]))
    # (1 - 0.5)^2 + 0.2^2 + 0.1^2 = 0.30 over sigma 0.25; (0.5 - 0.3)^2 + 0.1^2 + 0.2^2 = 0.09 over 0.5;
    # the second robot tracks its zero command exactly.
    torch.testing.assert_close(terms["track_lin_vel"], torch.tensor([_exp(-1.2), 1.0]))
    torch.testing.assert_close(terms["track_ang_vel"], torch.tensor([_exp(-0.18), 1.0]))
    assert "track_lin_vel_xy" not in terms and "lin_vel_z" not in terms and "ang_vel_xy" not in terms


def test_upright_body_rates_and_angular_momentum_read_the_torso_and_the_whole_robot():
    t = torch.tensor
    terms = _walk_terms(n=1, torso_gravity_b=t([[0.6, 0.0, -0.8]]), gravity_b=t([[0.0, 0.0, -1.0]]),
                        torso_ang_vel_w=t([[0.3, -0.4, 2.0]]), angular_momentum=t([[1.0, 2.0, 2.0]]))
    torch.testing.assert_close(terms["upright"], torch.tensor([_exp(-0.36 / 0.2)]))
    torch.testing.assert_close(terms["body_ang_vel"], torch.tensor([0.25]))  # 0.3^2 + 0.4^2, not the yaw
    torch.testing.assert_close(terms["angular_momentum"], torch.tensor([9.0]))


def test_posture_has_mjlabs_three_regimes_by_total_command_speed():
    stand = torch.as_tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    q = stand.repeat(4, 1)
    q[:, g1.JOINT_NAMES.index("left_knee_joint")] += 0.35  # one walking std on one of 29 joints
    # |cmd_xy| + |yaw|: 0.04 (standing), 1.4 (walking), 1.6 and 1.5 (running: 1.2 m/s + 0.4 rad/s counts).
    cmd = torch.tensor([[0.04, 0.0, 0.0], [1.0, 0.0, 0.4], [1.2, 0.0, 0.4], [0.0, 0.0, 1.5]])
    got = _walk_terms(n=4, joint_pos=q, command=cmd)["posture"]
    want = [_exp(-(0.35 / 0.05) ** 2 / 29), _exp(-1 / 29), _exp(-(0.35 / 0.6) ** 2 / 29),
            _exp(-(0.35 / 0.6) ** 2 / 29)]
    torch.testing.assert_close(got, torch.tensor(want))
    torch.testing.assert_close(_walk_terms(n=1)["posture"], torch.ones(1))


def test_joint_limits_use_mjlabs_soft_limits():
    q = torch.zeros(1, 29)
    q[0, 0], q[0, 1], q[0, 2] = 0.95, -1.0, 0.85  # soft range [-0.9, 0.9] of [-1, 1]
    rng = torch.tensor([[-1.0, 1.0]]).repeat(29, 1)
    terms = _walk_terms(n=1, joint_pos=q, joint_range=rng, joint_pos_stand=torch.zeros(29))
    torch.testing.assert_close(terms["joint_limits"], torch.tensor([0.05 + 0.1]))
    paper = compute_reward_terms(_inputs(n=1, joint_pos=q, joint_range=rng), RewardConfig())
    torch.testing.assert_close(paper["joint_limits"], torch.tensor([0.0]))  # factor 1: the hard range


def test_joint_vel_limits_is_legged_gyms_dof_vel_limits_at_the_bridges_bound():
    """sum_j clip(|dq_j| - 10 * factor, 0, 1): 10.5 -> 0.5, -12 -> 1 (the clip), 10 and 3 -> 0; robot 1 all
    at 9.9 -> 0. With factor 0.9 (a 9 rad/s soft bound): 1 + 1 + 1 + 0 and 29 x 0.9."""
    dq = torch.zeros(2, 29)
    dq[0, :4] = torch.tensor([10.5, -12.0, 10.0, 3.0])
    dq[1] = 9.9
    on = RewardConfig().terms()["joint_vel_limits"]
    assert on.weight == 0.0 and "joint_vel_limits" not in make_config(1, "walk").rewards.weights()
    cfg = make_config(1, "walk", joint_vel_limits=-1.0)
    terms = compute_reward_terms(_inputs(n=2, joint_vel=dq), cfg.rewards)
    torch.testing.assert_close(terms["joint_vel_limits"], torch.tensor([1.5, 0.0]))
    cfg = make_config(1, "walk", joint_vel_limits=-1.0, **{"joint_vel_limits.soft_limit_factor": 0.9})
    terms = compute_reward_terms(_inputs(n=2, joint_vel=dq), cfg.rewards)
    torch.testing.assert_close(terms["joint_vel_limits"], torch.tensor([3.0, 29 * 0.9]))


def test_foot_terms_match_mjlabs_formulas_and_charge_only_a_robot_asked_to_move():
    cmd = torch.tensor([[1.0, 0.0, 0.0], [0.04, 0.0, 0.0]])  # moving; total speed under 0.05 (standing)
    vel = torch.tensor([[3.0, 4.0, 9.0], [0.0, 1.0, 0.0]]).repeat(2, 1, 1)  # |v_xy| 5 and 1
    contact = torch.tensor([[True, False]]).repeat(2, 1)
    force = torch.tensor([[0.0, 0.0, 300.0], [30.0, 40.0, 0.0]]).repeat(2, 1, 1)
    feet = dict(command=cmd, feet_vel_w=vel, foot_height=torch.tensor([[0.02, 0.15]]).repeat(2, 1),
                swing_peak=torch.tensor([[0.05, 0.12]]).repeat(2, 1), feet_contact=contact, feet_force=force,
                touchdown=torch.ones(2, 2, dtype=torch.bool))
    terms = _walk_terms(**feet)
    torch.testing.assert_close(terms["foot_clearance"], torch.tensor([0.08 * 5 + 0.05 * 1, 0.0]))
    torch.testing.assert_close(terms["foot_swing_height"], torch.tensor([0.5**2 + 0.2**2, 0.0]))
    torch.testing.assert_close(terms["feet_slip"], torch.tensor([25.0, 0.0]))  # the foot in contact only
    torch.testing.assert_close(terms["soft_landing"], torch.tensor([300.0 + 50.0, 0.0]))
    paper = compute_reward_terms(_inputs(n=2, **feet), RewardConfig())
    torch.testing.assert_close(paper["feet_slip"], torch.tensor([25.0, 25.0]))  # legged_gym's: not gated


def test_self_collisions_count_a_contact_over_the_force_threshold():
    terms = _walk_terms(n=3, self_contact_force=torch.tensor([0.0, 8.0, 12.0]))
    torch.testing.assert_close(terms["self_collisions"], torch.tensor([0.0, 0.0, 1.0]))


def test_swing_peak_grows_in_the_air_and_is_read_at_touchdown():
    peak = torch.zeros(1, 2)
    heights = [0.02, 0.09, 0.06, 0.01]
    contact = [False, False, False, True]
    read = []
    for h, c in zip(heights, contact, strict=True):
        c2 = torch.tensor([[c, True]])
        down = torch.tensor([[c, False]])
        peak, at = swing_peak_update(peak, torch.tensor([[h, 0.5]]), c2, down)
        read.append(at[0].tolist())
    assert read == [[0.0, 0.0]] * 3 + [[pytest.approx(0.09), 0.0]]  # the stance foot's 0.5 never counts
    assert peak.tolist() == [[0.0, 0.0]]


def test_posture_std_table_must_cover_every_joint():
    with pytest.raises(ValueError, match="^posture std table has no entry for joint 'left_hip_pitch_joint'$"):
        per_joint_std(g1.JOINT_NAMES, (("knee", 0.3),))
    with pytest.raises(ValueError, match="must be > 0"):
        per_joint_std(("knee",), (("knee", 0.0),))


def test_presets_apply_before_overrides_and_are_recorded():
    cfg = make_config(1, preset="walk", alive=0.5)
    assert cfg.preset == "walk" and cfg.rewards.alive.weight == 0.5 and cfg.rewards.termination.weight == 0.0
    assert cfg.commands.standing_fraction == 0.1
    assert "flat" in cfg.layout_types and make_config(1).preset == "paper"
    with pytest.raises(ValueError, match="unknown preset 'fast'"):
        make_config(1, preset="fast")


def test_walk_preset_env_reports_its_terms():
    env = make_env(num_envs=2, terrain="flat", seed=0, preset="walk")
    td = env.reset()
    td["action"] = torch.zeros(2, 29)
    out = env.step(td)["next"]
    assert set(out["reward_terms"].keys()) == set(env.cfg.rewards.weights())
    total = sum(v for v in out["reward_terms"].values())
    torch.testing.assert_close(total, out["reward"])


# -- the paper preset's legged_gym terms, each written from legged_gym's ``legged_robot.py`` ------------
# (``_reward_<name>``; unitree_rl_gym's G1 env for ``alive``), on inputs whose every component differs, so
# that a dropped axis, a sum turned into a mean or a sign flipped changes the number.
def _paper_terms(**kw):
    return compute_reward_terms(_inputs(n=kw.pop("n", 2), **kw), RewardConfig())


def test_legged_gym_velocity_tracking_kernels_read_only_their_own_axes():
    t = torch.tensor
    cmd, lin, ang = t([[1.0, -0.5, 0.3], [0.0, 0.0, 0.0]]), t([[0.6, -0.2, 0.4], [0.1, 0.2, 3.0]]), \
        t([[0.7, -0.3, -0.1], [5.0, 6.0, 0.5]])
    terms = _paper_terms(command=cmd, lin_vel_b=lin, ang_vel_b=ang)
    # tracking_lin_vel: exp(-sum((cmd_xy - v_xy)^2) / tracking_sigma), tracking_sigma 0.25; v_z ignored
    torch.testing.assert_close(terms["track_lin_vel_xy"],
                               t([_exp(-(0.4**2 + 0.3**2) / 0.25), _exp(-(0.1**2 + 0.2**2) / 0.25)]))
    # tracking_ang_vel: exp(-(cmd_yaw - w_z)^2 / tracking_sigma); w_xy ignored
    torch.testing.assert_close(terms["track_ang_vel_z"], t([_exp(-(0.4**2) / 0.25), _exp(-(0.5**2) / 0.25)]))
    torch.testing.assert_close(terms["lin_vel_z"], t([0.4**2, 3.0**2]))  # square(v_z)
    torch.testing.assert_close(terms["ang_vel_xy"], t([0.7**2 + 0.3**2, 25.0 + 36.0]))  # sum(square(w_xy))


def test_legged_gym_orientation_torques_and_action_rate_are_sums_of_squares():
    t = torch.tensor
    gravity = t([[0.3, -0.4, -0.866], [0.0, 0.6, -0.8]])
    torques = torch.zeros(2, 29)
    torques[0, 0], torques[0, 28], torques[1, 5] = 3.0, -4.0, 10.0
    action, prev = torch.zeros(2, 29), torch.zeros(2, 29)
    action[0, 3], prev[0, 3], prev[1, 28] = 0.5, -0.25, 2.0
    terms = _paper_terms(gravity_b=gravity, torques=torques, action=action, prev_action=prev)
    torch.testing.assert_close(terms["orientation"], t([0.09 + 0.16, 0.36]))  # sum(square(g_xy))
    torch.testing.assert_close(terms["torques"], t([9.0 + 16.0, 100.0]))  # sum(square(tau))
    torch.testing.assert_close(terms["action_rate"], t([0.75**2, 4.0]))  # sum(square(a_prev - a))


def test_legged_gym_feet_air_time_pays_at_first_contact_while_commanded_to_move():
    """sum_feet (air_time - target) * first_contact, times (|cmd_xy| > 0.1): a long step earns, a short
    one costs, and a command of exactly 0.1 m/s (or a yaw-only one) earns nothing."""
    t = torch.tensor
    cmd = t([[0.0, 0.5, 0.0], [0.3, -0.4, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0]])
    air = t([[0.7, 0.9], [0.1, 0.6], [0.9, 0.9], [0.9, 0.9]])
    touchdown = t([[True, False], [True, True], [True, True], [True, True]])
    terms = _paper_terms(n=4, command=cmd, air_time=air, touchdown=touchdown)
    torch.testing.assert_close(terms["feet_air_time"], t([0.7 - 0.4, (0.1 - 0.4) + (0.6 - 0.4), 0.0, 0.0]))


def test_legged_gym_collision_termination_and_the_unitree_alive_bonus():
    """``collision``: the count of penalised contacts; ``termination``: 1 on a fall (a time-out is not one:
    the env never sets ``terminated`` for it); ``alive``: unitree_rl_gym's 1 per step, here paid only on
    steps that do not end in a fall (unitree_rl_gym pays it on that step too)."""
    t = torch.tensor
    fell = t([False, True, False])
    terms = _paper_terms(n=3, undesired_count=t([0.0, 2.0, 3.0]), terminated=fell)
    torch.testing.assert_close(terms["undesired_contacts"], t([0.0, 2.0, 3.0]))
    torch.testing.assert_close(terms["termination"], t([0.0, 1.0, 0.0]))
    torch.testing.assert_close(terms["alive"], t([1.0, 0.0, 1.0]))


def test_paper_preset_weights_and_signs_follow_legged_gym_and_unitree_rl_gym():
    """legged_gym's ``LeggedRobotCfg.rewards.scales`` (tracking 1.0 / 0.5, lin_vel_z -2.0, ang_vel_xy -0.05,
    torques -1e-5, feet_air_time 1.0, collision -1.0, action_rate -0.01) with unitree_rl_gym's G1 changes
    (orientation -1.0, dof_pos_limits -5.0; alive 0.15 and contact_no_vel -0.2, here ``feet_slip``) and this
    suite's fall penalty -200: every penalty negative, every bonus positive, and nothing else on."""
    assert RewardConfig().weights() == {
        "track_lin_vel_xy": 1.0, "track_ang_vel_z": 0.5, "lin_vel_z": -2.0, "ang_vel_xy": -0.05,
        "orientation": -1.0, "joint_limits": -5.0, "torques": -1e-5, "action_rate": -0.01,
        "feet_air_time": 1.0, "feet_slip": -0.2, "undesired_contacts": -1.0, "termination": -200.0,
        "alive": 0.15}
    cfg = RewardConfig()
    assert (cfg.track_lin_vel_xy.sigma, cfg.track_ang_vel_z.sigma, cfg.feet_air_time.target_s) == (0.25, 0.25,
                                                                                                     0.4)


def test_mjlabs_command_gates_are_strict_at_their_thresholds():
    """mjlab: a term is on where ``|cmd_xy| + |yaw| > command_threshold`` and the posture std is the
    standing one where the total speed is ``< walking_threshold``: exactly 0.05 is moving, and walking."""
    stand = torch.as_tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    q = stand.repeat(2, 1)
    q[:, g1.JOINT_NAMES.index("left_knee_joint")] += 0.35
    cmd = torch.tensor([[0.05, 0.0, 0.0], [0.0, 0.0, 0.05]])
    vel = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]]]).repeat(2, 1, 1)
    terms = _walk_terms(command=cmd, joint_pos=q, feet_vel_w=vel, foot_height=torch.zeros(2, 2),
                        feet_contact=torch.zeros(2, 2, dtype=torch.bool))
    torch.testing.assert_close(terms["foot_clearance"], torch.tensor([0.0, 0.0]))  # 0.05 is not > 0.05
    torch.testing.assert_close(terms["posture"], torch.full((2,), _exp(-1 / 29)))  # the walking knee std
    moving = _walk_terms(command=cmd * 1.01, feet_vel_w=vel, foot_height=torch.zeros(2, 2))
    torch.testing.assert_close(moving["foot_clearance"], torch.tensor([0.1 * 5, 0.1 * 5]))


def test_self_collisions_threshold_is_strict_and_a_term_without_a_formula_names_itself():
    terms = _walk_terms(n=2, self_contact_force=torch.tensor([10.0, 10.01]))
    torch.testing.assert_close(terms["self_collisions"], torch.tensor([0.0, 1.0]))
    with pytest.raises(NotImplementedError, match=r"^RewardTerm must define its formula \(__call__\)$"):
        RewardTerm()(_inputs(n=1))
    with pytest.raises(ValueError, match=r"^posture std of joint 'knee' must be > 0, got -0.1$"):
        per_joint_std(("knee",), (("knee", -0.1),))


def test_joint_limits_about_an_off_centre_range():
    """legged_gym ``dof_pos_limits``: -(q - low).clip(max=0) + (q - high).clip(min=0), with joint 0 on a
    range [0, 2] rad whose middle is not 0 and the others on [-1, 1] (mjlab's soft range at factor 0.5:
    [0.5, 1.5] and [-0.5, 0.5])."""
    q = torch.zeros(2, 29)
    q[0, 0], q[0, 1], q[1, 0] = 2.5, -1.2, 1.0
    rng = torch.tensor([[-1.0, 1.0]]).repeat(29, 1)
    rng[0] = torch.tensor([0.0, 2.0])
    paper = compute_reward_terms(_inputs(n=2, joint_pos=q, joint_range=rng), RewardConfig())
    torch.testing.assert_close(paper["joint_limits"], torch.tensor([0.5 + 0.2, 0.0]))
    soft = make_config(1, **{"joint_limits.soft_limit_factor": 0.5}).rewards
    q[1, 0] = 1.6
    half = compute_reward_terms(_inputs(n=2, joint_pos=q, joint_range=rng), soft)
    torch.testing.assert_close(half["joint_limits"], torch.tensor([(2.5 - 1.5) + (1.2 - 0.5), 1.6 - 1.5]))


def test_touchdown_terms_charge_only_the_feet_that_touch_down():
    """mjlab's ``feet_swing_height`` and ``soft_landing`` sum over first contacts only: a foot in the air
    costs nothing, whatever its peak or force."""
    from glad_rl.envs.rewards import RewardFunction

    feet = dict(command=torch.tensor([[1.0, 0.0, 0.0]]), swing_peak=torch.tensor([[0.05, 0.3]]),
                feet_force=torch.tensor([[[0.0, 0.0, 200.0], [0.0, 0.0, 900.0]]]),
                touchdown=torch.tensor([[True, False]]))
    terms = RewardFunction(make_config(1, preset="walk").rewards, g1.JOINT_NAMES)(_inputs(n=1, **feet))
    torch.testing.assert_close(terms["foot_swing_height"], torch.tensor([0.5**2]))
    torch.testing.assert_close(terms["soft_landing"], torch.tensor([200.0]))
