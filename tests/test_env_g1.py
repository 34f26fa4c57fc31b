"""G1LocomotionEnv on CPU MuJoCo: specs, determinism, partial reset, the map, stand/fall/contacts, errors."""

import math
import os
import subprocess
import sys

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from glad_rl.envs import make_env
from glad_rl.envs.robots import g1
from glad_rl.envs.terrain import HeightGrid

SMALL_LAYOUT = dict(layout_types=("stairs_up", "slopes"), layout_tile_size=4.0, layout_resolution=0.05)


def _rollout(env, steps, seed, nan_at=None):
    """Random actions from an explicit generator; returns stacked (steps, ...) outputs. ``nan_at``: the
    step before which env 0's velocity is set to NaN (a diverged world)."""
    gen = torch.Generator().manual_seed(seed)
    td = env.reset()
    outs = []
    for i in range(steps):
        if i == nan_at:
            qvel = env.backend.qvel.clone()
            qvel[0, 0] = float("nan")
            env.backend.set_state(torch.arange(env.num_envs) == 0, env.backend.qpos, qvel)
        td["action"] = 0.3 * torch.randn(env.num_envs, 29, generator=gen)
        td = env.step(td)
        outs.append(td["next"].select("proprio", "height_map", "reward", "base_pos_w", "done",
                                      "nan_reset").clone())
        td = td["next"]
    return torch.stack(outs)


@pytest.mark.parametrize("stage", [1, 2])
def test_check_env_specs_both_stages(stage):
    env = make_env(num_envs=2, stage=stage, terrain="flat", seed=0)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["proprio"].shape == (2, 96) and td["critic_proprio"].shape == (2, 99)
    assert td["height_map"].shape == (2, 33, 21, 3) and td["critic_height_map"].shape == (2, 33, 21, 3)


def test_check_env_specs_on_training_layout():
    env = make_env(num_envs=2, stage=1, seed=0, **SMALL_LAYOUT)
    check_env_specs(env, seed=0)


def test_same_seed_bit_identical_different_seed_differs():
    kw = dict(num_envs=3, stage=2, terrain="flat", push_interval_s=0.1)
    a = _rollout(make_env(seed=1, **kw), 15, seed=0)
    b = _rollout(make_env(seed=1, **kw), 15, seed=0)
    c = _rollout(make_env(seed=2, **kw), 15, seed=0)
    assert (a == b).all()
    assert not torch.equal(a["proprio"], c["proprio"])


@pytest.mark.slow
def test_compiled_step_math_matches_eager():
    # Stage 2 on a layout: noise, drift (the map's second signature) and non-flat terrain.
    # A world diverging at step 4 takes the diverged-state branch of the compiled step too.
    kw = dict(num_envs=2, stage=2, seed=3, **SMALL_LAYOUT)
    eager = _rollout(make_env(**kw), 6, seed=0, nan_at=4)
    compiled = _rollout(make_env(compile_math=True, **kw), 6, seed=0, nan_at=4)
    assert eager["nan_reset"][4, 0] and eager["done"][4, 0]
    for key in ("proprio", "height_map", "reward", "base_pos_w"):
        torch.testing.assert_close(compiled[key], eager[key], rtol=1e-5, atol=1e-5, msg=key)
    assert torch.equal(compiled["done"], eager["done"])
    assert torch.equal(compiled["nan_reset"], eager["nan_reset"])


def test_partial_reset_resets_only_masked_envs():
    env = make_env(num_envs=3, terrain="flat", seed=0)
    td = env.reset()
    td["action"] = torch.full((3, 29), 0.5)
    for _ in range(10):
        td = env.step(td)["next"]
        td["action"] = torch.full((3, 29), 0.5)
    before = td["base_pos_w"].clone()
    qpos_before = env.backend.qpos.clone()
    mask = torch.tensor([[True], [False], [True]])
    td_in = td.exclude("action")
    td_in["_reset"] = mask
    out = env.reset(td_in)
    assert torch.equal(env.backend.qpos[1], qpos_before[1])  # physics of env 1 untouched
    assert torch.equal(out["base_pos_w"][1], before[1])
    spawn_z = torch.tensor(g1.STAND_BASE_HEIGHT + g1.SPAWN_CLEARANCE)
    assert torch.allclose(out["base_pos_w"][[0, 2], 2], spawn_z, atol=1e-4)
    assert torch.all(out["proprio"][[0, 2], -29:] == 0)  # previous action cleared
    assert torch.all(out["proprio"][1, -29:] == 0.5)


def test_flat_map_is_minus_base_height_and_grid_layout():
    env = make_env(num_envs=2, terrain="flat", seed=0)
    td = env.reset()
    for key in ("height_map", "critic_height_map"):
        m = td[key]
        z = td["base_pos_w"][:, 2]
        assert torch.allclose(m[..., 2], -z[:, None, None].expand(-1, 33, 21), atol=1e-3)
        xs = torch.arange(33) * 0.05 - 0.8 + 0.2
        ys = torch.arange(21) * 0.05 - 0.5
        assert torch.allclose(m[0, :, 0, 0], xs, atol=1e-6) and torch.allclose(m[0, 0, :, 1], ys, atol=1e-6)
    assert torch.equal(td["base_height"], td["base_pos_w"][:, 2])  # the plane is z = 0


def test_step_shows_in_map_where_heightgrid_has_it():
    res, step_x = 0.05, 0.5  # a 0.1 m step up at world x >= 0.5 (relative to the grid centre)
    heights = np.zeros((241, 241))
    heights[int(round((6.0 + step_x) / res)):, :] = 0.1
    grid = HeightGrid(heights, res, origin=(-6.0, -6.0))
    env = make_env(num_envs=1, terrain=grid, seed=0)
    td = env.reset()
    base = td["base_pos_w"][0]
    m = td["height_map"][0]
    # World xy of every cell from the base pose (yaw of the spawned robot) and the expected surface.
    q = env.backend.qpos[0, 3:7]
    yaw = math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
    c, s = math.cos(yaw), math.sin(yaw)
    wx = base[0] + c * m[..., 0] - s * m[..., 1]
    wy = base[1] + s * m[..., 0] + c * m[..., 1]
    expected = grid.sample(torch.stack((wx, wy), -1)) - base[2]
    assert torch.allclose(m[..., 2], expected, atol=1e-4)
    on_step = wx > step_x + res
    off_step = wx < step_x - res
    assert on_step.any() and off_step.any()
    assert torch.allclose(m[..., 2][on_step], 0.1 - base[2], atol=1e-4)
    assert torch.allclose(m[..., 2][off_step], -base[2], atol=1e-4)
    assert torch.allclose(td["base_height"][0], base[2] - grid.sample(base[None, :2])[0], atol=1e-6)


@pytest.mark.parametrize("kw", [dict(layout_split="tiles"),
                                dict(layout_coarse_resolution=0.1, layout_split="tiles"),
                                dict(layout_coarse_resolution=0.1, layout_split="none")])
def test_map_is_exact_against_the_physics_of_split_and_coarse_layouts(kw):
    """The env's map samples what its physics model collides with (terrain geoms only, mj_ray, < 1 mm),
    for maps centred along the edges of the hfield blocks (inside the layout; 1 cm off the edges themselves,
    where a ray inside a block's side face is degenerate)."""
    env = make_env(num_envs=1, seed=0, layout_types=("random_grid", "stepping_stones", "stairs_up"),
                   layout_tile_size=4.0, num_levels=2, **kw)
    model = env.backend.model
    blocks = [g for g in range(model.ngeom) if model.geom_bodyid[g] == 0]
    assert len(blocks) > 1 and all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_HFIELD for g in blocks)
    along = (-1.0, -0.5, 0.0, 0.5, 1.0)
    edges = {(model.geom_pos[g][0] + sx * model.hfield_size[model.geom_dataid[g]][0] + 0.013,
              model.geom_pos[g][1] + sy * model.hfield_size[model.geom_dataid[g]][1] + 0.007)
             for g in blocks for sx in along for sy in along if 1.0 in (abs(sx), abs(sy))}
    x0, x1, y0, y1 = env.scene.bounds
    inner = [(x, y, 1.0) for x, y in sorted(edges) if x0 + 1.2 < x < x1 - 1.2 and y0 + 1.2 < y < y1 - 1.2]
    base = torch.tensor(inner, dtype=torch.float32)
    yaw = torch.linspace(-3.0, 3.0, len(base))
    maps = env.map(base, yaw)
    xy = env.map.world_points(base, yaw).reshape(-1, 2).double().numpy()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    terrain_only = np.array([1, 0, 0, 0, 0, 0], np.uint8)  # the robot's geoms are in groups 2-4
    geomid = np.zeros(1, np.int32)
    top = 5.0
    ray = np.array([top - mujoco.mj_ray(model, data, np.array([x, y, top]), np.array([0.0, 0.0, -1.0]),
                                        terrain_only, 1, -1, geomid) for x, y in xy])
    sampled = (maps[..., 2] + 1.0).reshape(-1).double().numpy()
    assert len(base) >= 4 and np.abs(sampled - ray).max() < 1e-3


def test_terrain_colliders_leave_only_their_pairs_in_the_env_model():
    legs_and_trunk = ("feet", "shins", "thighs", "hips", "pelvis", "torso", "head")
    env = make_env(num_envs=1, terrain="flat", terrain_colliders=legs_and_trunk)
    m = env.backend.model
    partners = {m.geom(int(g)).name for p in g1.terrain_pair_ids(m)
                for g in (m.pair_geom1[p], m.pair_geom2[p]) if m.geom_bodyid[g] != 0}
    assert partners == {g for group in legs_and_trunk for g in g1.COLLIDER_GROUPS[group]}
    assert len(g1.terrain_pair_ids(make_env(num_envs=1, terrain="flat").backend.model)) == 23


@pytest.mark.parametrize("timestep,decimation", [(0.004, 5), (0.005, 4)])
def test_stands_for_5s_with_passive_gains(timestep, decimation):
    # At the training gains (10 Hz) the PD cannot hold the stand (an inverted pendulum, see g1.build_model);
    # at 30 Hz gains the nominal pose holds passively: the model itself is sound, at both substep settings.
    env = make_env(num_envs=2, terrain="flat", seed=0, pd_natural_freq_hz=30.0, init_joint_noise=0.0,
                   timestep=timestep, decimation=decimation)
    td = env.reset()
    for _ in range(250):  # 5 s at 50 Hz
        td["action"] = torch.zeros(2, 29)
        td = env.step(td)["next"]
        assert not td["done"].any()
    assert torch.all(td["base_pos_w"][:, 2] > 0.7)
    assert td["foot_contact"].all()


def test_pushed_over_robot_terminates():
    env = make_env(num_envs=2, terrain="flat", seed=0, pd_natural_freq_hz=30.0)
    td = env.reset()
    qvel = env.backend.qvel.clone()
    qvel[0, 1] = 4.0  # 4 m/s sideways shove of env 0
    env.backend.set_state(torch.tensor([True, False]), env.backend.qpos, qvel)
    fell = torch.zeros(2, dtype=torch.bool)
    for _ in range(100):
        td["action"] = torch.zeros(2, 29)
        td = env.step(td)["next"]
        fell |= td["fell"][:, 0]
        if td["terminated"][0]:
            break
    assert td["terminated"][0] and fell[0] and not fell[1]


def test_substeps_of_5ms_x4_follow_4ms_x5():
    """mjlab's 0.005 s x 4 against our 0.004 s x 5 at the same 50 Hz, passive gains: standing 3 s, the base
    stays within 5 mm of the other setting's; shoved sideways at 1 m/s, the robot falls the same way (base
    within 1 cm) and terminates on the same policy step (measured: 1.5 mm standing, 3.4 mm shoved)."""
    runs = []
    for timestep, decimation in ((0.004, 5), (0.005, 4)):
        env = make_env(num_envs=2, terrain="flat", seed=0, pd_natural_freq_hz=30.0, init_joint_noise=0.0,
                       timestep=timestep, decimation=decimation)
        td = env.reset()
        qvel = env.backend.qvel.clone()
        qvel[1, 1] = 1.0
        env.backend.set_qvel(torch.tensor([False, True]), qvel)
        base, done = [], []
        for _ in range(150):
            td["action"] = torch.zeros(2, 29)
            td = env.step(td)["next"]
            base.append(td["base_pos_w"].clone())
            done.append(td["terminated"][:, 0].clone())
        runs.append((torch.stack(base), torch.stack(done)))
    (base_a, done_a), (base_b, done_b) = runs
    assert not done_a[:, 0].any() and not done_b[:, 0].any()
    assert (base_a[:, 0] - base_b[:, 0]).abs().max() < 5e-3
    end = int(done_a[:, 1].nonzero()[0])
    assert end == int(done_b[:, 1].nonzero()[0])
    assert (base_a[:end + 1, 1] - base_b[:end + 1, 1]).abs().max() < 1e-2


def test_contacts_and_touchdowns_while_stepping_in_place():
    env = make_env(num_envs=1, terrain="flat", seed=0, pd_natural_freq_hz=30.0, init_joint_noise=0.0)
    td = env.reset()
    idx = {n: g1.JOINT_NAMES.index(n) for n in g1.JOINT_NAMES}
    contacts, touchdowns, prev = [], [], td["foot_contact"][0].clone()
    for k in range(60):
        phase = math.sin(2 * math.pi * 1.25 * k * 0.02)
        a = torch.zeros(1, 29)
        for side, lift in (("left", max(0.0, phase)), ("right", max(0.0, -phase))):
            a[0, idx[f"{side}_hip_pitch_joint"]] = -0.6 * lift
            a[0, idx[f"{side}_knee_joint"]] = 1.2 * lift
            a[0, idx[f"{side}_ankle_pitch_joint"]] = -0.6 * lift
        td["action"] = a
        td = env.step(td)["next"]
        contact, touchdown = td["foot_contact"][0], td["touchdown"][0]
        assert torch.equal(touchdown, contact & ~prev)  # touchdown = swing -> contact this step
        prev = contact.clone()
        contacts.append(contact)
        touchdowns.append(touchdown)
        if td["done"].any():
            break
    contacts, touchdowns = torch.stack(contacts), torch.stack(touchdowns)
    assert touchdowns.any(0).all()  # both feet touched down at least once
    assert (~contacts).any(0).all()  # and both were in swing at some point
    assert torch.isfinite(td["foot_pos_w"]).all() and td["foot_pos_w"].shape == (1, 2, 3)


def test_nan_state_resets_that_env_only():
    env = make_env(num_envs=3, terrain="flat", seed=0)
    td = env.reset()
    qvel = env.backend.qvel.clone()
    qvel[1, 0] = float("nan")
    env.backend.set_state(torch.tensor([False, True, False]), env.backend.qpos, qvel)
    td["action"] = torch.zeros(3, 29)
    out = env.step(td)["next"]
    assert out["nan_reset"][:, 0].tolist() == [False, True, False]
    assert out["terminated"][1] and not out["terminated"][[0, 2]].any()
    assert torch.isfinite(out["proprio"]).all() and torch.isfinite(out["reward"]).all()
    assert int(env.nan_reset_count) == 1
    assert torch.isfinite(env.backend.qpos).all()


def test_a_full_reset_starts_random_episode_clocks_only_where_asked():
    """``random_episode_clock`` (training envs; rsl_rl's init_at_random_ep_len): a reset of every env draws
    each episode clock in [0, max_episode_steps), so the robots time out on different steps; a partial reset
    starts its envs at 0, and an env without it (an evaluation's) starts every clock at 0."""
    env = make_env(num_envs=8, terrain="flat", seed=0, episode_length_s=0.2)  # 10 steps
    assert not env.random_episode_clock
    td = env.reset()
    assert env.episode_step.tolist() == [0] * 8
    env.random_episode_clock = True
    td = env.reset()
    clocks = env.episode_step.clone()
    assert clocks.min() >= 0 and clocks.max() < env.max_episode_steps and len(set(clocks.tolist())) > 1
    ends = []
    for _ in range(env.max_episode_steps):
        step, td = env.step_and_maybe_reset(td.set("action", torch.zeros(8, 29)))
        ends.append(step["next", "truncated"].reshape(-1).clone())
    first = torch.stack(ends).float().argmax(0)  # the step each robot timed out on
    assert torch.equal(first, env.max_episode_steps - 1 - clocks)
    # each robot's partial reset started its clock at 0, so max_episode_steps steps later it is back at
    # its first draw (a partial reset that drew again would land elsewhere)
    assert torch.equal(env.episode_step, clocks)
    env.close()


def test_an_action_delay_hands_the_backend_the_last_steps_targets():
    """``action_delay_substeps``: the env gives the backend the last step's joint targets to hold first
    (after a reset the stand pose: no last action); without a delay it gives none."""
    env = make_env(num_envs=2, terrain="flat", seed=0, action_delay_substeps=2)
    assert env.backend.action_delay_substeps == 2
    calls, physics_step = [], env.backend.step
    env.backend.step = lambda ctrl, held=None: calls.append((ctrl.clone(), held)) or physics_step(ctrl, held)
    td = env.reset()
    gen = torch.Generator().manual_seed(0)
    actions = [0.5 * torch.randn(2, 29, generator=gen) for _ in range(2)]
    for a in actions:
        _, td = env.step_and_maybe_reset(td.set("action", a.clone()))
    stand, scale = env._stand_q, env._action_scale
    torch.testing.assert_close(calls[0][1], stand.expand(2, -1))
    clip = env.cfg.action_clip
    torch.testing.assert_close(calls[1][1], stand + actions[0].clamp(-clip, clip) * scale)
    torch.testing.assert_close(calls[1][1], calls[0][0])  # what the first step commanded
    env.close()
    plain = make_env(num_envs=2, terrain="flat", seed=0)
    seen, plain_step = [], plain.backend.step
    plain.backend.step = lambda ctrl, held=None: seen.append(held) or plain_step(ctrl, held)
    plain.step_and_maybe_reset(plain.reset().set("action", torch.zeros(2, 29)))
    assert seen == [None]
    plain.close()
    with pytest.raises(ValueError, match=r"action_delay_substeps must be an int in \[0, 5\).*got 5"):
        make_env(num_envs=1, terrain="flat", action_delay_substeps=5)


def test_step_and_maybe_reset_runs_torch_on_one_thread_and_restores_the_count():
    env = make_env(num_envs=2, terrain="flat", seed=0)
    seen = []
    physics_step, reset_masked = env.backend.step, env._reset_masked

    def backend_step(ctrl, held=None):
        seen.append(("physics", torch.get_num_threads()))
        physics_step(ctrl, held)

    def reset_proc_data(*args):  # the partial reset of the done env and its merge
        seen.append(("reset", torch.get_num_threads()))
        return reset_masked(*args)

    td = env.reset()
    qvel = env.backend.qvel.clone()
    qvel[0, 0] = float("nan")  # env 0 diverges in the step, so the step ends with a partial reset
    env.backend.set_state(torch.tensor([True, False]), env.backend.qpos, qvel)
    env.backend.step, env._reset_masked = backend_step, reset_proc_data
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        td["action"] = torch.zeros(2, 29)
        _, td = env.step_and_maybe_reset(td)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert seen == [("physics", 1), ("reset", 1)]
    assert not td["done"].any() and torch.isfinite(td["proprio"]).all()


@pytest.mark.parametrize("stage,branch_free", [(1, False), (2, False), (2, True)])
def test_fused_step_and_maybe_reset_equals_torchrls(stage, branch_free):
    """The env's fused step_and_maybe_reset gives torchrl's generic one's outputs bit for bit (CPU),
    over short episodes so that envs reset, partially, many times; stage 2 adds pushes and noise.
    ``branch_free`` (the GPU mode: a masked reset every step) draws reset randomness every step, so the
    generic env is handed the fused env's generator state after each step; the outputs must still agree."""
    from torchrl.envs import EnvBase

    envs = [make_env(num_envs=3, terrain="flat", stage=stage, seed=4, episode_length_s=0.3,
                     push_interval_s=0.1) for _ in range(2)]
    envs[0].branch_free_reset = branch_free
    roots = [env.reset() for env in envs]
    gen = torch.Generator().manual_seed(0)
    resets = 0
    for _ in range(40):
        action = torch.randn(3, 29, generator=gen) * 0.5
        steps = []
        for i, env in enumerate(envs):
            roots[i]["action"] = action.clone()
            fused = i == 0
            out, roots[i] = (env.step_and_maybe_reset(roots[i]) if fused
                             else EnvBase.step_and_maybe_reset(env, roots[i]))
            steps.append(out)
        resets += int(steps[0]["next", "done"].sum())
        envs[1].load_state_dict(envs[0].state_dict())  # the generator (and the levels, all 0 here)
        assert (steps[0] == steps[1]).all(), "step outputs differ"
        assert set(roots[0].keys(True, True)) == set(roots[1].keys(True, True))
        assert (roots[0] == roots[1]).all(), "reset roots differ"
    assert resets >= 6


def test_importing_the_envs_leaves_omp_num_threads_alone():
    """Thread counts are the user's: the env sets torch's only around its own ops (test above)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_NUM_THREADS"}
    code = "import os; from glad_rl.envs import make_env; print(os.environ.get('OMP_NUM_THREADS'))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "None", out.stdout


def test_reward_terms_sum_to_reward():
    env = make_env(num_envs=2, terrain="flat", seed=0)
    td = env.reset()
    td["action"] = torch.zeros(2, 29)
    out = env.step(td)["next"]
    terms = out["reward_terms"]
    assert set(terms.keys()) == set(env.cfg.rewards.weights())
    total = torch.stack([terms[k] for k in terms.keys()], 0).sum(0)
    assert torch.allclose(total, out["reward"], atol=1e-6)


def test_eval_course_spawns_over_instances_with_fixed_command():
    env = make_env(num_envs=3, terrain="c", seed=0, course_instances=2)
    td = env.reset()
    spawn = torch.as_tensor(env.scene.course.spawn_xy, dtype=torch.float32)
    assert torch.allclose(td["base_pos_w"][:, :2], spawn[[0, 1, 0]], atol=1e-5)
    assert torch.allclose(env.backend.qpos[:, 3:7], torch.tensor([1.0, 0, 0, 0]).expand(3, 4))
    assert torch.allclose(td["command"], torch.tensor([0.8, 0.0, 0.0]).expand(3, 3))
    td["action"] = torch.zeros(3, 29)
    out = env.step(td)["next"]
    assert torch.allclose(out["command"], torch.tensor([0.8, 0.0, 0.0]).expand(3, 3))


def test_bad_input_raises():
    with pytest.raises(ValueError, match="unknown backend"):
        make_env(backend="physx")
    with pytest.raises(ValueError, match="num_envs"):
        make_env(num_envs=0, terrain="flat")
    with pytest.raises(ValueError, match="stage"):
        make_env(stage=3, terrain="flat")
    with pytest.raises(ValueError, match="terrain"):
        make_env(terrain="moon")
    with pytest.raises(ValueError, match="config field"):
        make_env(terrain="flat", no_such_option=1)
    with pytest.raises(ValueError, match="'strips'"):
        make_env(layout_split="strips", **SMALL_LAYOUT)
    with pytest.raises(ValueError, match=r"coarse_resolution 0\.07"):
        make_env(layout_coarse_resolution=0.07, **SMALL_LAYOUT)
    with pytest.raises(ValueError, match="'arms'"):
        make_env(terrain="flat", terrain_colliders=("feet", "arms"))
    env = make_env(num_envs=2, terrain="flat")
    td = env.reset()
    td["action"] = torch.zeros(2, 28)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(td)
    td["action"] = torch.full((2, 29), float("nan"))
    with pytest.raises(ValueError, match="NaN"):
        env.step(td)


def test_stage2_randomisation_is_on_and_perception_is_noisy():
    env = make_env(num_envs=3, stage=2, terrain="flat", seed=0, push_interval_s=0.02)
    td = env.reset()
    r = env.randomizer
    lo, hi = env.cfg.randomization.friction_range
    assert torch.all((r.friction >= lo) & (r.friction <= hi)) and len(set(r.friction.tolist())) == 3
    assert len({id(m) for m in env.backend._models}) == 3  # per-env models
    assert not torch.equal(td["proprio"], td["critic_proprio"][:, 3:])  # actor noisy, critic clean
    assert not torch.equal(td["height_map"][..., 2], td["critic_height_map"][..., 2])
    assert torch.equal(td["height_map"][..., :2], td["critic_height_map"][..., :2])  # nominal xy
    td["action"] = torch.zeros(3, 29)
    qvel_before = env.backend.qvel[:, :2].clone()
    env.step(td)
    assert not torch.allclose(env.backend.qvel[:, :2], qvel_before, atol=0.05)  # pushed


def test_stage1_perception_is_perfect():
    env = make_env(num_envs=2, stage=1, terrain="flat", seed=0)
    td = env.reset()
    assert torch.equal(td["proprio"], td["critic_proprio"][:, 3:])
    assert torch.equal(td["height_map"], td["critic_height_map"])


def test_heading_controller_and_resampling():
    env = make_env(num_envs=4, terrain="flat", seed=0, resample_s=0.1)
    td = env.reset()
    cmd = env.commands
    assert torch.all((cmd.command[:, 0] >= 0) & (cmd.command[:, 0] <= 1.5))
    assert torch.all(cmd.command[:, 1] == 0)
    first = cmd.command[:, 0].clone()
    for _ in range(6):  # 0.12 s > resample_s
        td["action"] = torch.zeros(4, 29)
        td = env.step(td)["next"]
    assert not torch.equal(cmd.command[:, 0], first)
    q = env.backend.qpos[:, 3:7]
    yaw = torch.atan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
    err = torch.remainder(cmd.heading - yaw + math.pi, 2 * math.pi) - math.pi
    assert torch.allclose(cmd.command[:, 2], (0.5 * err).clamp(-1, 1), atol=1e-5)
    torch.testing.assert_close(td["base_yaw"], yaw)  # the heading the env reports is the body's


def test_close_releases_the_backend():
    env = make_env(num_envs=2, terrain="flat")
    env.reset()
    env.close()
    env.close()  # idempotent
    with pytest.raises(RuntimeError, match="shutdown"):
        env.backend.step(torch.zeros(2, 29))
