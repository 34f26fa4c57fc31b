"""The env's observations and rewards against quantities built here from the MuJoCo state alone.

The reference vectors read ``backend.qpos`` / ``qvel`` and the MuJoCo model, with MuJoCo's own quaternion
to matrix conversion (``mujoco.mju_quat2Mat``) and its conventions for a free joint (linear velocity in
the world frame, angular velocity in the body frame); nothing here calls the env's observation or rotation
helpers. One env (3 robots on flat ground, a fixed command) serves the module.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from glad_rl.envs import make_env
from glad_rl.envs.config import RewardConfig, make_config
from glad_rl.envs.observations import critic_base_velocities
from glad_rl.envs.robots import g1

N = 3
COMMAND = (0.5, -0.2, 0.3)  # vx m/s, vy m/s, yaw rate rad/s
DT = 0.02  # policy step: 4 ms x 5 substeps (docs/ARCHITECTURE.md)


@pytest.fixture(scope="module")
def env():
    env = make_env(num_envs=N, terrain="flat", seed=0, fixed_command=COMMAND)
    yield env
    env.close()


def _actions(seed: int) -> torch.Tensor:
    return 0.5 * torch.randn(N, g1.NUM_JOINTS, generator=torch.Generator().manual_seed(seed))


def _base_frame(env):
    """(R (N, 3, 3) base-to-world rotation, v_world (N, 3), w_body (N, 3)) from the backend's state."""
    qpos, qvel = env.backend.qpos.double().numpy(), env.backend.qvel.double().numpy()
    rot = np.empty((N, 9))
    for i in range(N):
        mujoco.mju_quat2Mat(rot[i], qpos[i, 3:7])
    return rot.reshape(N, 3, 3), qvel[:, 0:3], qvel[:, 3:6]


def _reference_observation(env, prev_action: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """(actor proprio (N, 96), critic proprio (N, 99)): base angular velocity (body frame), gravity in the
    base frame R^T (0, 0, -1), the command, joint angles minus the stand pose, joint velocities, the previous
    action; the critic's adds the base linear velocity R^T v_world in front."""
    rot, v_world, w_body = _base_frame(env)
    qpos, qvel = env.backend.qpos.double().numpy(), env.backend.qvel.double().numpy()
    gravity_b = np.einsum("nji,j->ni", rot, np.array([0.0, 0.0, -1.0]))
    actor = np.concatenate([w_body, gravity_b, np.tile(COMMAND, (N, 1)), qpos[:, 7:] - g1.STAND_JOINT_POS,
                            qvel[:, 6:], prev_action.double().numpy()], axis=-1)
    lin_vel_b = np.einsum("nji,nj->ni", rot, v_world)
    return actor, np.concatenate([lin_vel_b, actor], axis=-1)


def test_the_actor_and_critic_proprio_are_the_mujoco_state_in_the_documented_layout(env):
    td = env.reset()
    prev = torch.zeros(N, g1.NUM_JOINTS)
    actor, critic = _reference_observation(env, prev)
    np.testing.assert_allclose(td["proprio"].numpy(), actor, atol=1e-5, rtol=0)
    for seed in (1, 2):
        action = _actions(seed)
        td = env.step(td.set("action", action))["next"]
        actor, critic = _reference_observation(env, action)
        assert actor.shape == (N, 96) and critic.shape == (N, 99)
        np.testing.assert_allclose(td["proprio"].numpy(), actor, atol=1e-5, rtol=0)
        np.testing.assert_allclose(td["critic_proprio"].numpy(), critic, atol=1e-5, rtol=0)
        lin, ang = critic_base_velocities(td["critic_proprio"])  # what the metrics read back out of it
        np.testing.assert_allclose(lin.numpy(), critic[:, 0:3], atol=1e-5, rtol=0)
        np.testing.assert_allclose(ang.numpy(), actor[:, 0:3], atol=1e-5, rtol=0)
        assert np.abs(actor[:, 3:6]).max() > 1e-4 or np.abs(actor[:, 0:3]).max() > 1e-3  # the base moved


def _actuator_torques(env, target: np.ndarray) -> np.ndarray:
    """(N, 29) N m: MuJoCo's position actuators' force kp (target - q) - kd qd, clipped to the joint's
    actuator force range, from the model's actuator parameters, in ``g1.JOINT_NAMES`` order."""
    model = env.backend.model
    qpos, qvel = env.backend.qpos.double().numpy(), env.backend.qvel.double().numpy()
    out = np.empty((N, g1.NUM_JOINTS))
    for j, name in enumerate(g1.JOINT_NAMES):
        jid = model.joint(name).id
        act = int(np.flatnonzero(model.actuator_trnid[:, 0] == jid)[0])
        kp, kd = model.actuator_gainprm[act, 0], -model.actuator_biasprm[act, 2]
        q, qd = qpos[:, model.jnt_qposadr[jid]], qvel[:, model.jnt_dofadr[jid]]
        lo, hi = model.jnt_actfrcrange[jid]
        out[:, j] = np.clip(kp * (target[:, j] - q) - kd * qd, lo, hi)
    return out


def test_each_reward_term_is_weight_times_policy_dt_times_legged_gyms_formula(env):
    """Per term ``weight * dt * formula`` (legged_gym's ``_prepare_reward_function`` scales every weight by
    dt), with each term's formula written here from legged_gym's ``_reward_*`` on the state above, and the
    reward their sum. The terms the state cannot show (contact counts, air time, foot slip) are checked
    through a stub below."""
    assert env.dt == pytest.approx(DT)
    weights = RewardConfig().weights()  # the paper preset's, pinned in test_rewards.py
    assert env.reward_weights == weights
    model = env.backend.model
    jids = [model.joint(j).id for j in g1.JOINT_NAMES]
    low, high = model.jnt_range[jids, 0], model.jnt_range[jids, 1]
    scale = g1.action_scale(model)
    td = env.reset()
    prev = np.zeros((N, g1.NUM_JOINTS))
    for seed in (3, 4, 5):
        action = _actions(seed)
        nxt = env.step(td.set("action", action))["next"]
        rot, v_world, w = _base_frame(env)
        v = np.einsum("nji,nj->ni", rot, v_world)
        g = np.einsum("nji,j->ni", rot, np.array([0.0, 0.0, -1.0]))
        q = env.backend.qpos.double().numpy()[:, 7:]
        a = action.double().numpy()
        cmd = np.array(COMMAND)
        fell = nxt["terminated"][:, 0].double().numpy()
        formulas = {
            "track_lin_vel_xy": np.exp(-((cmd[:2] - v[:, :2]) ** 2).sum(-1) / 0.25),
            "track_ang_vel_z": np.exp(-(cmd[2] - w[:, 2]) ** 2 / 0.25),
            "lin_vel_z": v[:, 2] ** 2,
            "ang_vel_xy": (w[:, :2] ** 2).sum(-1),
            "orientation": (g[:, :2] ** 2).sum(-1),
            "torques": (_actuator_torques(env, g1.STAND_JOINT_POS + a * scale) ** 2).sum(-1),
            "action_rate": ((prev - a) ** 2).sum(-1),
            "joint_limits": (np.clip(low - q, 0, None) + np.clip(q - high, 0, None)).sum(-1),
            "termination": fell,
            "alive": 1.0 - fell,
        }
        for name, value in formulas.items():
            np.testing.assert_allclose(nxt["reward_terms", name][:, 0].double().numpy(),
                                       weights[name] * DT * value, rtol=2e-4, atol=1e-7, err_msg=name)
        total = sum(nxt["reward_terms", k][:, 0] for k in weights)
        torch.testing.assert_close(nxt["reward"][:, 0], total)
        td = nxt
        prev = a


def test_joint_vel_limits_reads_the_joint_velocities_of_the_state():
    """Switched on (weight -1, a 0.5 rad/s bound so that random actions cross it), the term is
    ``-dt * sum_j clip(|dq_j| - 0.5, 0, 1)`` of the backend's joint velocities after the step."""
    cfg = make_config(1, joint_vel_limits=-1.0, **{"joint_vel_limits.limit": 0.5})
    on = make_env(num_envs=N, terrain="flat", seed=0, fixed_command=COMMAND, config=cfg)
    try:
        td = on.reset()
        for seed in (3, 4):
            nxt = on.step(td.set("action", _actions(seed)))["next"]
            dq = on.backend.qvel.double().numpy()[:, 6:]
            want = -DT * np.clip(np.abs(dq) - 0.5, 0.0, 1.0).sum(-1)
            assert (want < 0).all()
            np.testing.assert_allclose(nxt["reward_terms", "joint_vel_limits"][:, 0].double().numpy(), want,
                                       rtol=2e-4, atol=1e-7)
            td = nxt
    finally:
        on.close()


def test_the_env_scales_every_nonzero_term_by_its_signed_weight_and_dt(env, monkeypatch):
    """A stub in place of the reward formulas, returning known (N,) values per term: the env reports
    ``weight * dt * value`` per term and their sum as the reward, every term of the preset included."""
    weights = RewardConfig().weights()
    values = {name: torch.tensor([1.0, -2.0, 0.5]) * (i + 1) for i, name in enumerate(weights)}
    monkeypatch.setattr(env, "rewards", lambda inputs: values)
    td = env.reset()
    nxt = env.step(td.set("action", torch.zeros(N, g1.NUM_JOINTS)))["next"]
    assert set(nxt["reward_terms"].keys()) == set(weights)
    for name, value in values.items():
        torch.testing.assert_close(nxt["reward_terms", name][:, 0], weights[name] * DT * value)
    want = sum(weights[name] * DT * value for name, value in values.items())
    torch.testing.assert_close(nxt["reward"][:, 0], want)


def test_gravity_and_the_proprio_layout_for_one_reading_and_for_batches():
    """A robot's single reading (1-D, as the deploy runner builds it) and a (2, 3) batch: gravity is
    R^T (0, 0, -1) by MuJoCo's own rotation, and the proprio vector is the documented concatenation."""
    from glad_rl.envs.observations import PROPRIO_DIM, actor_proprio, gravity_in_base

    gen = torch.Generator().manual_seed(0)
    quat = torch.nn.functional.normalize(torch.randn(2, 3, 4, generator=gen), dim=-1)
    want = np.empty((2, 3, 3))
    for idx in np.ndindex(2, 3):
        rot = np.empty(9)
        mujoco.mju_quat2Mat(rot, quat[idx].double().numpy())
        want[idx] = rot.reshape(3, 3).T @ np.array([0.0, 0.0, -1.0])
    np.testing.assert_allclose(gravity_in_base(quat).numpy(), want, atol=1e-6)
    np.testing.assert_allclose(gravity_in_base(quat[0, 0]).numpy(), want[0, 0], atol=1e-6)
    assert gravity_in_base(quat.double()).dtype == torch.float64  # in the quaternion's precision
    # by hand: upright, straight down; rolled +90 degrees about x, gravity lies along the base's -y
    h = 0.5 ** 0.5
    torch.testing.assert_close(gravity_in_base(torch.tensor([[1.0, 0, 0, 0], [h, h, 0, 0]])),
                               torch.tensor([[0.0, 0, -1], [0, -1, 0]]), atol=1e-6, rtol=0)
    parts = [torch.randn(n, generator=gen) for n in (3, 3, 3, 29, 29, 29)]
    stand = torch.as_tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    one = actor_proprio(*parts, stand)
    assert one.shape == (PROPRIO_DIM,)
    torch.testing.assert_close(one, torch.cat([*parts[:3], parts[3] - stand, *parts[4:]]))
    batch = actor_proprio(*(p.expand(2, -1) for p in parts), stand)
    torch.testing.assert_close(batch, one.expand(2, -1))
