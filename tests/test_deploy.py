"""Deployment: ONNX export parity with the PyTorch actor, the sidecar, and the on-robot runner."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.deploy import PolicyRunner, RobotState, export_policy, load_sidecar, make_session, onnx_actions
from glad_rl.envs import make_env
from glad_rl.envs.config import env_config_from_dict
from glad_rl.envs.robots import g1
from glad_rl.envs.terrain import HeightGrid, terrain_type
from glad_rl.modules import ENCODERS, fill_map_holes, inject_map_holes
from glad_rl.training import (
    PPOConfig,
    build_trainer,
    checkpoint_env_config,
    load_policy,
    save_checkpoint,
    small_demo_config,
)

TOL = 1e-4  # the required bound on |ONNX - PyTorch|
CLIP = 3.0  # the env's default action_clip


def _rough_grid() -> HeightGrid:
    """6 m x 6 m of random 0.45 m boxes up to +-0.12 m, a 0.4 m flat spot in the middle (the spawn)."""
    res = 0.05
    heights = terrain_type("random_grid").fn(1.0, np.random.default_rng(3), size=6.0, resolution=res,
                                             platform=0.4)
    half = (heights.shape[0] - 1) * res / 2
    return HeightGrid(heights, res, origin=(-half, -half))


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """encoder -> (checkpoint path, ExportResult): one PPO iteration each (so the normaliser and the
    BatchNorm statistics are not at their initial values), then exported. Built on first use."""
    cache: dict = {}

    def get(encoder: str):
        if encoder not in cache:
            n = torch.get_num_threads()
            torch.set_num_threads(1)
            out = tmp_path_factory.mktemp(f"run_{encoder}")
            cfg = small_demo_config(encoder=encoder, num_envs=2, iterations=1, checkpoint_every=1,
                                    out=str(out), ppo=PPOConfig(steps_per_env=4, epochs=1, minibatches=1))
            trainer = build_trainer(cfg)
            trainer.train(progress=False)
            trainer.env.close()
            ckpt = trainer.last_path
            cache[encoder] = (ckpt, export_policy(ckpt, out / f"{encoder}.onnx"))
            torch.set_num_threads(n)
        return cache[encoder]

    return get


@pytest.fixture(scope="module")
def env_observations():
    """Stage-2 observations (noise, map drift) of 4 robots on rough ground under random actions."""
    env = make_env(num_envs=4, stage=2, terrain=_rough_grid(), seed=0)
    gen = torch.Generator().manual_seed(0)
    td = env.reset()
    obs = []
    for _ in range(6):
        obs.append(td.select("proprio", "height_map").clone())
        td = env.step(td.set("action", 0.5 * torch.randn(4, g1.NUM_JOINTS, generator=gen)))["next"]
    env.close()
    return torch.cat(obs)


def _torch_actions(ckpt, proprio, height_map, **encoder_kwargs):
    """The training graph's deterministic action (load_policy, eval mode, mean), clipped as the env does."""
    policy = load_policy(ckpt, **encoder_kwargs)
    td = TensorDict(proprio=proprio, height_map=height_map, batch_size=[proprio.shape[0]])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(td)["action"].clamp(-CLIP, CLIP)


def _random_observations(n: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    proprio = torch.randn(n, 96, generator=gen)
    height_map = torch.randn(n, 33, 21, 3, generator=gen) * 0.3
    return proprio, height_map


@pytest.mark.slow
@pytest.mark.parametrize("encoder", sorted(ENCODERS))
def test_onnx_matches_torch_actor(exported, env_observations, encoder):
    ckpt, result = exported(encoder)
    session = make_session(result.onnx_path)  # onnxruntime loads the file
    scale = np.asarray(result.metadata["action_scale"], dtype=np.float32)
    random_obs = _random_observations(16, seed=5)
    for proprio, height_map in (random_obs, (env_observations["proprio"], env_observations["height_map"])):
        want = _torch_actions(ckpt, proprio, height_map).numpy()
        action, offset = onnx_actions(session, proprio.numpy(), height_map.numpy())
        assert action.shape == offset.shape == (proprio.shape[0], 29)
        assert np.abs(action - want).max() < TOL
        assert np.abs(offset - want * scale).max() < TOL
    one = (random_obs[0][:1], random_obs[1][:1])  # a batch of 1, as on the robot
    single, _ = onnx_actions(session, one[0].numpy(), one[1].numpy())
    assert np.abs(single - _torch_actions(ckpt, *one).numpy()).max() < TOL
    assert result.metadata["parity"]["max_abs_diff"] < TOL


def test_sidecar_describes_the_robot_and_the_inputs(exported):
    _, result = exported("glad")
    meta = load_sidecar(result.sidecar_path)
    assert meta == json.loads(json.dumps(result.metadata))
    ckpt, _ = exported("glad")
    assert env_config_from_dict(meta["env_config"]) == checkpoint_env_config(ckpt)
    model = g1.build_model()
    kp, kd = g1.pd_gains(model)
    assert meta["joint_names"] == list(g1.JOINT_NAMES)
    np.testing.assert_allclose(meta["default_joint_pos"], g1.STAND_JOINT_POS)
    np.testing.assert_allclose(meta["action_scale"], g1.action_scale(model), rtol=1e-6)
    np.testing.assert_allclose(meta["pd_gains"]["kp"], kp)
    np.testing.assert_allclose(meta["pd_gains"]["kd"], kd)
    assert meta["action_clip"] == CLIP and meta["control"]["rate_hz"] == pytest.approx(50.0)
    assert meta["encoder"] == "glad" and meta["k"] == 32 and meta["num_features"] == 187
    layout = meta["inputs"]["proprio"]["layout"]
    assert [f["name"] for f in layout] == ["base_ang_vel_b", "gravity_b", "command", "joint_pos_rel",
                                           "joint_vel", "prev_action"]
    assert [f["start"] for f in layout] == [0, 3, 6, 9, 38, 67] and sum(f["size"] for f in layout) == 96
    assert meta["inputs"]["height_map"]["shape"] == ["batch", 33, 21, 3]
    assert meta["map"]["x_range_m"] == pytest.approx([-0.6, 1.0])
    assert meta["map"]["y_range_m"] == pytest.approx([-0.5, 0.5])
    env = make_env(num_envs=1, terrain="flat")
    np.testing.assert_allclose(meta["map"]["grid_xy"], env.map.grid_xy_b.numpy(), atol=1e-7)
    env.close()


@pytest.mark.slow
def test_inference_time_k(exported, tmp_path):
    ckpt, _ = exported("glad")
    result = export_policy(ckpt, tmp_path / "k16.onnx", k=16)
    assert result.metadata["k"] == 16
    proprio, height_map = _random_observations(8, seed=6)
    action, _ = onnx_actions(make_session(result.onnx_path), proprio.numpy(), height_map.numpy())
    assert np.abs(action - _torch_actions(ckpt, proprio, height_map, k=16).numpy()).max() < TOL
    ame_ckpt, _ = exported("ame")
    with pytest.raises(ValueError, match="'ame' has no top-K.*k=16"):
        export_policy(ame_ckpt, tmp_path / "ame.onnx", k=16)
    with pytest.raises(ValueError, match="K=500"):
        export_policy(ckpt, tmp_path / "k500.onnx", k=500)


def test_non_actor_checkpoints_are_refused(exported, tmp_path, capsys):
    from recipes.export_policy import main

    ckpt, _ = exported("glad")
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    weights = tmp_path / "weights.pt"
    torch.save({"weight": torch.zeros(3)}, weights)
    state = torch.load(ckpt, weights_only=True)
    critic_as_actor = tmp_path / "critic.pt"
    save_checkpoint({**{k: v for k, v in state.items() if k not in ("format", "version")},
                     "actor": state["critic"]}, critic_as_actor)
    for path in (text, weights, critic_as_actor):
        with pytest.raises(ValueError, match=f"cannot export '{path}': not a glad_rl actor checkpoint"):
            export_policy(path, tmp_path / "x.onnx")
    assert main(["--checkpoint", str(weights), "--out", str(tmp_path / "x.onnx")]) == 2
    assert "not a glad_rl actor checkpoint" in capsys.readouterr().err
    assert not (tmp_path / "x.onnx").exists()
    with pytest.raises(ValueError, match="must end in .onnx"):
        export_policy(ckpt, tmp_path / "policy.pt")


def _robot_state(env) -> RobotState:
    """What the robot's sensors report for env 0: pelvis IMU (orientation, gyro) and joint encoders."""
    qpos, qvel = env.backend.qpos[0].numpy(), env.backend.qvel[0].numpy()
    return RobotState(base_quat_wxyz=qpos[3:7], base_ang_vel_b=qvel[3:6], joint_pos=qpos[7:],
                      joint_vel=qvel[6:])


def test_runner_drives_the_env_with_its_observation(exported):
    """Closed loop: the runner computes targets from sensor readings, the env executes its actions; at
    every step the runner's observation is the env's, and its action is the PyTorch actor's."""
    ckpt, result = exported("glad")
    runner = PolicyRunner(result.onnx_path)
    env = make_env(num_envs=1, stage=1, terrain=_rough_grid(), seed=1)
    model = env.backend.model
    scale = g1.action_scale(model)
    td = env.reset()
    runner.reset()
    holes = torch.Generator().manual_seed(2)
    for t in range(8):
        env_map = td["height_map"][0]
        if t % 2:  # every other step the sensor loses 20 % of the cells
            holed, valid = inject_map_holes(env_map, 0.2, holes)
            assert torch.isnan(holed[..., 2]).any()
            out = runner.step(_robot_state(env), td["command"][0].numpy(), holed.numpy())
            np.testing.assert_array_equal(out.height_map, fill_map_holes(holed, valid).numpy())
        else:
            out = runner.step(_robot_state(env), td["command"][0].numpy(), env_map.numpy())
            np.testing.assert_array_equal(out.height_map, env_map.numpy())
        np.testing.assert_allclose(out.proprio, td["proprio"][0].numpy(), rtol=0, atol=1e-6)
        want = _torch_actions(ckpt, torch.from_numpy(out.proprio)[None],
                              torch.from_numpy(out.height_map)[None])
        assert np.abs(out.action - want[0].numpy()).max() < TOL
        np.testing.assert_allclose(out.joint_targets, g1.STAND_JOINT_POS + out.action * scale, atol=1e-6)
        td = env.step(td.set("action", torch.from_numpy(out.action)[None]))["next"]
    env.close()


def test_runner_rejects_bad_readings(exported, tmp_path):
    _, result = exported("glad")
    runner = PolicyRunner(result.onnx_path)
    good = RobotState(np.array([1.0, 0, 0, 0]), np.zeros(3), g1.STAND_JOINT_POS.copy(), np.zeros(29))
    hmap = np.concatenate((runner.map_grid_xy, np.full((33, 21, 1), -0.75, np.float32)), axis=-1)
    runner.step(good, [0.5, 0.0, 0.0], hmap)
    with pytest.raises(ValueError, match=r"joint_pos must have shape \(29,\), got \(12,\)"):
        runner.step(RobotState(good.base_quat_wxyz, good.base_ang_vel_b, np.zeros(12), good.joint_vel),
                    [0.5, 0, 0], hmap)
    with pytest.raises(ValueError, match="unit quaternion, got norm 2"):
        runner.step(RobotState(np.array([2.0, 0, 0, 0]), *[getattr(good, f) for f in
                                                          ("base_ang_vel_b", "joint_pos", "joint_vel")]),
                    [0.5, 0, 0], hmap)
    with pytest.raises(ValueError, match="joint_vel contains NaN"):
        runner.step(RobotState(good.base_quat_wxyz, good.base_ang_vel_b, good.joint_pos,
                               np.full(29, np.nan)), [0.5, 0, 0], hmap)
    with pytest.raises(ValueError, match=r"height_map must have shape \(33, 21, 3\), got \(21, 33, 3\)"):
        runner.step(good, [0.5, 0, 0], hmap.transpose(1, 0, 2))
    with pytest.raises(ValueError, match="no valid cell"):
        runner.step(good, [0.5, 0, 0], np.where(np.arange(3) == 2, np.nan, hmap))
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"weights": [1, 2]}))
    with pytest.raises(ValueError, match="not a glad_rl policy sidecar"):
        PolicyRunner(result.onnx_path, sidecar=other)


def test_rehearsal_drives_a_plain_mujoco_g1_until_it_falls(exported):
    """The runner drives MuJoCo directly (no env): a barely trained policy falls, and the rehearsal stops
    there and says so."""
    from glad_rl.deploy.rehearsal import rehearse

    _, result = exported("glad")
    r = rehearse(result.onnx_path, command=(1.0, 0.0, 0.0), seconds=3.0)
    assert r.fell and 0.0 < r.time_s < 3.0
    assert r.base_xy.shape == (round(r.time_s / 0.02) + 1, 2) and np.isfinite(r.base_xy).all()
    assert r.distance_x == pytest.approx(r.base_xy[-1, 0] - r.base_xy[0, 0])


def test_rehearsal_falls_by_the_thresholds_of_the_env_the_policy_was_trained_in(exported, tmp_path):
    """The rehearsal's fall thresholds are those of the sidecar's env config (the checkpoint's), not
    copies of them: raise its minimum pelvis height above the spawn height and the very first control
    period is a fall; thresholds given by the caller still win."""
    import shutil

    from glad_rl.deploy.rehearsal import rehearse

    _, result = exported("glad")
    meta = json.loads(result.sidecar_path.read_text())
    assert meta["env_config"]["terminations"]["min_base_height"] < g1.STAND_BASE_HEIGHT + g1.SPAWN_CLEARANCE
    meta["env_config"]["terminations"]["min_base_height"] = 1.0
    onnx = shutil.copy(result.onnx_path, tmp_path / "high.onnx")
    (tmp_path / "high.json").write_text(json.dumps(meta))
    r = rehearse(onnx, seconds=0.2)
    assert r.fell and r.time_s == pytest.approx(0.02)
    r = rehearse(onnx, seconds=0.1, min_height=0.0, max_tilt=math.pi)
    assert not r.fell and r.time_s == pytest.approx(0.1)
