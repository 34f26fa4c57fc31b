"""Which episode ends are falls (terminated) and which are time-outs (truncated, bootstrapped by GAE)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.objectives.value import GAE

from glad_rl.envs import make_env
from glad_rl.envs.config import make_config
from glad_rl.envs.robots import g1
from glad_rl.envs.scene import make_scene
from glad_rl.envs.terrain import HeightGrid
from glad_rl.training.config import PPOConfig


def _edge_env(**kw):
    """A robot on a flat 6 m x 6 m grid (walkable to 1 m of its edge), standing at rest."""
    grid = HeightGrid(np.zeros((121, 121)), 0.05, origin=(-3.0, -3.0))
    env = make_env(num_envs=2, terrain=grid, seed=0, init_joint_noise=0.0, **kw)
    return env, env.reset()


def _place(env, x: float, tilt: float = 0.0) -> None:
    qpos = torch.as_tensor(g1.STAND_QPOS, dtype=torch.float32).repeat(2, 1)
    qpos[:, 0] = x
    qpos[:, 3:7] = torch.tensor([math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0])
    env.backend.set_state(torch.ones(2, dtype=torch.bool), qpos, torch.zeros(2, env.backend.model.nv))


def _step(env, td):
    td["action"] = torch.zeros(2, g1.NUM_JOINTS)
    return env.step(td)["next"]


def test_leaving_the_terrain_is_a_time_out_not_a_fall():
    env, td = _edge_env()
    _place(env, x=2.5)  # 0.5 m from the edge, inside the 1 m margin
    nxt = _step(env, td)
    assert nxt["truncated"].all() and nxt["done"].all()
    assert not nxt["terminated"].any() and not nxt["fell"].any()


def test_a_tilted_robot_is_a_fall_and_the_walk_preset_tilts_to_mjlabs_70_degrees():
    env, td = _edge_env()
    _place(env, x=0.0, tilt=math.radians(65))
    nxt = _step(env, td)
    assert nxt["terminated"].all() and nxt["fell"].all() and not nxt["truncated"].any()
    env, td = _edge_env(preset="walk")
    _place(env, x=0.0, tilt=math.radians(65))
    nxt = _step(env, td)
    assert not nxt["fell"].any()  # under 70 deg and still high enough: not yet a fall


def test_the_time_limit_is_a_time_out():
    env, td = _edge_env(episode_length_s=0.02)
    nxt = _step(env, td)
    assert nxt["truncated"].all() and not nxt["terminated"].any()


def test_gae_bootstraps_the_value_where_an_episode_leaves_the_terrain():
    env, td = _edge_env()
    _place(env, x=2.5)
    step = env.step(td.set("action", torch.zeros(2, g1.NUM_JOINTS)))
    value = torch.nn.Linear(99, 1)
    torch.nn.init.zeros_(value.weight)
    torch.nn.init.constant_(value.bias, 1.0)  # V = 1 everywhere
    p = PPOConfig()
    gae = GAE(gamma=p.gamma, lmbda=p.lmbda, value_network=TensorDictModule(value, ["critic_proprio"], ["v"]),
              average_gae=False)
    gae.set_keys(value="v")
    batch = step.unsqueeze(-1)  # (N, T=1)
    out = gae(batch.clone())
    r = batch["next", "reward"]
    torch.testing.assert_close(out["advantage"], r + p.gamma * 1.0 - 1.0)  # bootstrapped from V(next)
    fell = batch.clone()
    fell["next", "terminated"] = torch.ones_like(fell["next", "terminated"])
    torch.testing.assert_close(gae(fell)["advantage"], r - 1.0)  # a fall: no bootstrap


def test_walk_layout_border_outlasts_an_episode_at_the_top_speed():
    cfg = make_config(1, preset="walk")
    scene = make_scene(None, cfg, seed=0, device=torch.device("cpu"))
    x0, x1, y0, y1 = scene.bounds
    slots = scene.tile_origins.reshape(-1, 2)
    reach = cfg.commands.vx_range[1] * cfg.terminations.episode_length_s + cfg.terminations.terrain_margin
    # The nearest edge of every spawn slot lies beyond a straight walk at 1.5 m/s for 20 s.
    gap = torch.stack((slots[:, 0] - x0, x1 - slots[:, 0], slots[:, 1] - y0, y1 - slots[:, 1]), -1)
    assert gap.min().item() >= reach - 1e-4


def _squat(env, z: float) -> None:
    """Upright, hips and knees folded, the pelvis ``z`` m above the ground (at 0.12 its collider touches)."""
    qpos = torch.as_tensor(g1.STAND_QPOS, dtype=torch.float32).repeat(2, 1)
    for side, (joint, q) in ((s, jq) for s in ("left", "right")
                             for jq in (("hip_pitch", -2.0), ("knee", 2.6), ("ankle_pitch", -0.6))):
        qpos[:, 7 + g1.JOINT_NAMES.index(f"{side}_{joint}_joint")] = q
    qpos[:, 2] = z
    env.backend.set_state(torch.ones(2, dtype=torch.bool), qpos, torch.zeros(2, env.backend.model.nv))


@pytest.mark.parametrize("z, overrides, falls", [
    (0.25, {}, True),  # the pelvis under 0.35 m
    (0.25, {"min_base_height": 0.0}, False),
    (0.12, {"min_base_height": 0.0}, True),  # the pelvis touches the ground
    (0.12, {"min_base_height": 0.0, "fatal_contacts": False}, False),  # mjlab's: only the tilt
])
def test_height_and_contact_falls_can_be_switched_off(z, overrides, falls):
    env, td = _edge_env(**overrides)
    _squat(env, z)
    nxt = _step(env, td)
    assert nxt["fell"].all() == falls and nxt["terminated"].all() == falls and not nxt["nan_reset"].any()


def test_the_table_declares_which_ends_are_falls_and_which_time_outs():
    from glad_rl.envs.terminations import FALL, TERMINATIONS, TIME_OUT, Termination

    kinds = {t.name: t.kind for t in TERMINATIONS}
    assert kinds == {"tilt": FALL, "base_height": FALL, "fatal_contact": FALL, "time_limit": TIME_OUT,
                     "off_terrain": TIME_OUT}
    with pytest.raises(ValueError, match="'crash' has kind 'bad'"):
        Termination("crash", TERMINATIONS[0].fn, "bad")


def _inputs(n, **kw):
    from glad_rl.envs.terminations import TerminationInputs

    base = dict(gravity_b=torch.tensor([[0.0, 0.0, -1.0]]).repeat(n, 1), base_height=torch.full((n,), 0.75),
                fatal_contact=torch.zeros(n, dtype=torch.bool), base_xy_w=torch.zeros(n, 2),
                episode_step=torch.ones(n, dtype=torch.long), max_episode_steps=10, bounds=None)
    return TerminationInputs(**{**base, **kw})


def test_each_episode_end_by_hand_at_its_threshold():
    """Every row on its own: which side of each threshold is an end (strict inequalities but the time
    limit, reached at the last step), on inputs made here."""
    from glad_rl.envs.config import TerminationConfig
    from glad_rl.envs.terminations import fatal_contact, off_terrain, tilted, time_limit, too_low

    cfg = TerminationConfig(max_tilt_rad=0.5, min_base_height=0.3, terrain_margin=1.0)
    t = torch.tensor
    # base z tilted by 0.4, exactly 0.5, 0.6 rad (about x) and upside down: -g_z = cos(tilt)
    g = t([[0.0, math.sin(a), -math.cos(a)] for a in (0.4, 0.5, 0.6, math.pi - 0.1)])
    assert tilted(_inputs(4, gravity_b=g), cfg).tolist() == [False, False, True, True]
    assert too_low(_inputs(3, base_height=t([0.31, 0.3, 0.29])), cfg).tolist() == [False, False, True]
    contact = t([True, False])
    assert fatal_contact(_inputs(2, fatal_contact=contact), cfg).tolist() == [True, False]
    off = dataclasses.replace(cfg, fatal_contacts=False)
    assert fatal_contact(_inputs(2, fatal_contact=contact), off).tolist() == [False, False]
    steps = t([9, 10, 11])
    assert time_limit(_inputs(3, episode_step=steps), cfg).tolist() == [False, True, True]
    # grid x in [-3, 5], y in [-2, 2], margin 1: inside is x in [-2, 4], y in [-1, 1]
    xy = t([[-2.0, 0.0], [-2.01, 0.0], [4.0, 1.0], [4.01, 0.0], [0.0, -1.01], [0.0, 1.01], [0.0, -1.0]])
    x = _inputs(7, base_xy_w=xy, bounds=(-3.0, 5.0, -2.0, 2.0))
    assert off_terrain(x, cfg).tolist() == [False, True, False, True, True, True, False]
    assert not off_terrain(_inputs(2, base_xy_w=t([[1e3, -1e3]] * 2)), cfg).any()  # no grid: unbounded


def test_episode_ends_splits_the_rows_into_falls_and_time_outs():
    from glad_rl.envs.config import TerminationConfig
    from glad_rl.envs.terminations import episode_ends

    t = torch.tensor
    g = t([[0.0, 0.0, -1.0], [0.0, 0.9, -0.1], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    x = _inputs(5, gravity_b=g, base_height=t([0.75, 0.75, 0.1, 0.75, 0.75]),
                fatal_contact=t([False, False, False, True, False]), episode_step=t([10, 1, 1, 1, 1]),
                base_xy_w=t([[0.0, 0.0]] * 4 + [[9.0, 0.0]]), bounds=(-3.0, 5.0, -2.0, 2.0))
    fell, timed_out = episode_ends(x, TerminationConfig())
    assert fell.tolist() == [False, True, True, True, False]
    assert timed_out.tolist() == [True, False, False, False, True]
