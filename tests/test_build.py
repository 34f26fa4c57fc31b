"""training/build.py hands the env's sizes and map to the actor-critic; a checkpoint rebuilds the same."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.envs.config import make_config
from glad_rl.envs.observations import CRITIC_PROPRIO_DIM, PROPRIO_DIM
from glad_rl.modules import MapGeometry, TerrainEncoder
from glad_rl.training import build_trainer, load_policy, small_demo_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")

COARSE = {"length_points": 17, "width_points": 11, "resolution": 0.1, "x_offset": 0.4}


def test_the_trainer_builds_the_encoder_for_the_envs_map_and_a_checkpoint_rebuilds_it(tmp_path):
    cfg = small_demo_config(num_envs=1, iterations=1, out=str(tmp_path / "run"), env=make_config(1, **COARSE))
    trainer = build_trainer(cfg)
    coarse = MapGeometry((17, 11), 0.1, (0.4, 0.0))
    assert MapGeometry.of(trainer.env.cfg.map) == coarse
    (actor_encoder,), (critic_encoder,) = _encoders(trainer.policy), _encoders(trainer.value_net)
    assert actor_encoder.map_geometry == critic_encoder.map_geometry == coarse
    assert critic_encoder.num_features == 9 * 6
    assert (actor_encoder.proprio_dim, critic_encoder.proprio_dim) == (PROPRIO_DIM, CRITIC_PROPRIO_DIM)
    td = trainer.env.reset()
    assert td["height_map"].shape == (1, 17, 11, 3)
    path = trainer.save()
    trainer.env.close()
    trainer.policy.eval()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = trainer.policy(td.select("proprio", "height_map").clone())["action"]

    policy = load_policy(path)  # the map comes from the checkpoint's env settings, not a default
    (encoder,) = _encoders(policy)
    assert encoder.map_geometry == coarse
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.select("proprio", "height_map"))
    torch.testing.assert_close(out["action"], want, atol=0, rtol=0)  # the trainer's mean action


def _encoders(module) -> list[TerrainEncoder]:
    return [m for m in module.modules() if isinstance(m, TerrainEncoder)]
