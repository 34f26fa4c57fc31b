"""End to end: a tiny checkpoint made here, the eval recipe on course a, success from the finish line."""

import json

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torch import nn

from glad_rl.envs import make_env
from glad_rl.eval.courses import EvalPolicy, run_course
from glad_rl.training.build import build_trainer
from glad_rl.training.config import PPOConfig, TrainConfig

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt")
    cfg = TrainConfig(num_envs=2, iterations=1, terrain="flat", out=str(out), checkpoint_every=1,
                      ppo=PPOConfig(steps_per_env=4, minibatches=1, epochs=1))
    return str(build_trainer(cfg).save())


@pytest.fixture(scope="module")
def course_env():
    env = make_env(num_envs=2, stage=1, terrain="a", seed=3, course_seed=3, course_instances=2,
                   episode_length_s=30.0)
    yield env
    env.close()


class ZeroAction(nn.Module):
    """Hold the standing pose: PD targets = nominal joint positions."""

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        return torch.zeros(proprio.shape[0], 29)


def _stand_policy() -> EvalPolicy:
    return EvalPolicy("stand", TensorDictModule(ZeroAction(), in_keys=["proprio"], out_keys=["action"]))


def test_recipe_end_to_end_writes_tables(checkpoint, tmp_path, monkeypatch):
    import glad_rl.eval.tables
    import recipes.eval_glad as recipe

    written = []  # the runs on disk after each write: the tables follow the evaluation course by course

    def write_tables(runs, out_dir, meta):
        written.append((len(runs), meta["runs_done"], meta["runs_total"]))
        return real_write(runs, out_dir, meta)

    real_write = glad_rl.eval.tables.write_tables  # the recipe imports it when it runs
    monkeypatch.setattr(glad_rl.eval.tables, "write_tables", write_tables)
    out = tmp_path / "eval"
    paths = recipe.main(["--checkpoint", checkpoint, "--robots", "2", "--instances", "2", "--seeds", "2",
                         "--courses", "a", "--time-limit", "0.6", "--k", "16,187", "--env-stage", "1",
                         "--holes", "0.2",                         "--out", str(out)])
    for name in ("success.md", "attention.md", "success.csv", "attention.csv", "results.json"):
        assert (out / name).is_file(), name
    md = (out / "success.md").read_text()
    assert "| glad (K=16) |" in md and "| glad (K=187) |" in md
    data = json.loads((out / "results.json").read_text())
    assert data["meta"]["time_limit_s"] == {"a": 0.6} and data["meta"]["hole_fraction"] == 0.2
    assert data["meta"]["checkpoints"][0]["encoder"] == "glad"
    assert data["meta"]["checkpoints"][0]["iteration"] == 0
    assert [r["robots"] for r in data["runs"]] == [2, 2, 2, 2]
    assert written == [(2, 2, 4), (4, 4, 4), (4, 4, 4)]  # after seed 0, after seed 1, the final write
    # an untrained policy cannot walk 11 m in 0.6 s: no success, every robot's failure attributed
    for r in data["runs"]:
        assert r["successes"] == 0 and sum(r["failure_counts"].values()) == 2
        assert 0.0 <= r["progress_m"] < 1.0  # spawned 1 m before the start line, 0.6 s to get anywhere
    assert set(data["progress"]["glad (K=16)"]) == {"a"}
    assert paths["success.csv"].endswith("success.csv")


def test_the_scene_gives_each_robot_its_finish_line(course_env):
    """The runner asks the scene (TerrainScene.finish_line_x) for the line each robot must cross; a terrain
    without one says so, and so does the runner on it."""
    from glad_rl.envs.config import make_config
    from glad_rl.envs.scene import make_scene

    env = course_env
    finish = env.scene.finish_line_x(env.types)
    assert finish.shape == (2,) and finish.dtype == torch.float32
    assert finish.tolist() == pytest.approx(env.scene.course.finish_x[env.types.numpy()].tolist())
    flat = make_scene("flat", make_config(), 0, torch.device("cpu"))
    with pytest.raises(ValueError, match="no finish line.*'a'..'d'"):
        flat.finish_line_x(torch.zeros(2, dtype=torch.long))
    flat_env = make_env(num_envs=1, terrain="flat", seed=0)
    with pytest.raises(ValueError, match="no finish line"):
        run_course(_stand_policy(), flat_env, "a", seed=0, time_limit_s=0.1)
    flat_env.close()


def test_success_comes_from_the_finish_line(course_env):
    env = course_env
    # standing still for 1 s: no episode ends, yet nobody crossed the line -> 0 success, time limit
    run = run_course(_stand_policy(), env, "a", seed=3, time_limit_s=1.0)
    assert run.success.tolist() == [False, False] and run.failure_counts["time_limit"] == 2
    assert run.progress_m.tolist() == [0.0, 0.0]  # the spawn (x = 1 m) is behind the start line (2 m)
    # move the finish line behind the spawn (x = 1 m): the same standing robots now succeed at once
    finish = env.scene.course.finish_x.copy()
    try:
        env.scene.course.finish_x[:] = 0.5
        run = run_course(_stand_policy(), env, "a", seed=3, time_limit_s=1.0)
        assert run.success.tolist() == [True, True] and sum(run.failure_counts.values()) == 0
        assert run.progress_m.tolist() == [10.0, 10.0]  # 10.5 m past the moved start line, clipped
    finally:
        env.scene.course.finish_x[:] = finish


def test_limp_robot_never_succeeds(course_env):
    env = course_env
    model = env.backend.model
    gain, bias = model.actuator_gainprm.copy(), model.actuator_biasprm.copy()
    finish = env.scene.course.finish_x.copy()
    try:
        # zero torques: position actuators with zero gain and bias (one shared model: stage 1 has no copies)
        model.actuator_gainprm[:] = 0.0
        model.actuator_biasprm[:] = 0.0
        env.scene.course.finish_x[:] = 1.2  # 0.2 m ahead of the spawn: reachable only by walking
        run = run_course(_stand_policy(), env, "a", seed=3, time_limit_s=3.0)
    finally:
        model.actuator_gainprm[:] = gain
        model.actuator_biasprm[:] = bias
        env.scene.course.finish_x[:] = finish
    assert run.success.tolist() == [False, False]
    assert run.failure_counts["fell"] + run.failure_counts["undesired_contact"] == 2


def test_same_seed_same_run_and_touchdown_metrics(checkpoint, course_env):
    from glad_rl.eval.eval_policies import load_eval_policies

    policy, = load_eval_policies([checkpoint])
    first = run_course(policy, course_env, "a", seed=5, time_limit_s=1.5)
    again = run_course(policy, course_env, "a", seed=5, time_limit_s=1.5)
    assert first.success.tolist() == again.success.tolist() and first.failure_counts == again.failure_counts
    assert set(first.metrics) == {"D_attn", "D_peak", "A_peak", "H", "N_eq"}
    assert len(first.metrics["H"]) > 0  # touchdowns happen as the untrained robot stumbles
    for name, values in first.metrics.items():
        assert (values == again.metrics[name]).all(), name
    # per touchdown N_eq = exp(H) (the paper's definition); distances within the map's reach (< 2 m)
    np.testing.assert_allclose(first.metrics["N_eq"], np.exp(first.metrics["H"]), rtol=1e-5)
    assert (first.metrics["D_peak"] < 2.0).all()
