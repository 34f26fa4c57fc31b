"""Unit tests of the training pieces: normaliser, adaptive learning rate, configs, recipe flags."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from glad_rl.training import AdaptiveKLSchedule, PPOConfig, RunningObsNorm, TrainConfig, gaussian_kl


def test_normalizer_matches_batch_statistics_and_is_frozen_between_updates():
    gen = torch.Generator().manual_seed(0)
    norm = RunningObsNorm(["x"], ["x_n"], [(3,)], eps=0.0)
    data = torch.randn(300, 3, generator=gen) * torch.tensor([1.0, 2.0, 5.0]) + torch.tensor([0.0, 1.0, -3.0])
    for chunk in data.split(100):  # merged in three updates == one pass over everything
        norm.update(TensorDict(x=chunk.reshape(10, 10, 3), batch_size=[10, 10]))
    torch.testing.assert_close(norm.stats[0].mean, data.mean(0))
    torch.testing.assert_close(norm.stats[0].var, data.var(0, unbiased=False))
    td = TensorDict(x=data, batch_size=[300])
    out = norm(td)["x_n"]
    torch.testing.assert_close(out.mean(0), torch.zeros(3), atol=1e-5, rtol=0)
    torch.testing.assert_close(out.std(0, unbiased=False), torch.ones(3), atol=1e-4, rtol=0)
    before = norm.state_dict()
    norm(TensorDict(x=data * 100, batch_size=[300]))  # forward never changes the statistics
    assert all(torch.equal(before[k], v) for k, v in norm.state_dict().items())
    assert torch.equal(td["x"], data)  # raw observation left in place


def test_normalizer_rejects_bad_keys():
    with pytest.raises(ValueError, match="same length"):
        RunningObsNorm(["a", "b"], ["a_n"], [(1,), (1,)])
    with pytest.raises(ValueError, match="must differ"):
        RunningObsNorm(["a"], ["a"], [(1,)])


def test_adaptive_lr_follows_rsl_rl_rule():
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    sched = AdaptiveKLSchedule(opt, desired_kl=0.01, lr_min=1e-5, lr_max=1e-2)
    assert sched.step(0.05) == pytest.approx(1e-3 / 1.5)  # kl > 2 target: down
    assert sched.step(0.01) == pytest.approx(1e-3 / 1.5)  # within band: unchanged
    assert sched.step(0.001) == pytest.approx(1e-3)  # kl < target / 2: up
    for _ in range(50):
        sched.step(1.0)
    assert sched.lr == pytest.approx(1e-5)  # clamped
    with pytest.raises(ValueError, match="desired_kl"):
        AdaptiveKLSchedule(opt, desired_kl=0.0, lr_min=1e-5, lr_max=1e-2)


def test_gaussian_kl_is_exact():
    loc0, scale0 = torch.zeros(4, 2), torch.ones(4, 2)
    normal = torch.distributions.Normal(torch.ones(4, 2), 2 * torch.ones(4, 2))
    new = torch.distributions.Independent(normal, 1)
    # KL(N(0,1) || N(1,2)) per dim = log 2 + (1 + 1) / 8 - 0.5
    want = 2 * (torch.log(torch.tensor(2.0)) + 0.25 - 0.5)
    torch.testing.assert_close(gaussian_kl(loc0, scale0, new), want)
    with pytest.raises(ValueError, match="Normal"):
        gaussian_kl(loc0, scale0, torch.distributions.Categorical(logits=torch.zeros(4, 3)))


@pytest.mark.parametrize("field,value", [("num_envs", 0), ("stage", 3), ("backend", "gpu"),
                                         ("logger", "wandb"), ("iterations", 0)])
def test_train_config_rejects_bad_values(field, value):
    cfg = TrainConfig()
    setattr(cfg, field, value)
    with pytest.raises(ValueError, match=str(value)):
        cfg.validate()


@pytest.mark.parametrize("field,value", [("steps_per_env", 0), ("clip_epsilon", -0.1), ("gamma", 1.5)])
def test_ppo_config_rejects_bad_values(field, value):
    cfg = PPOConfig(**{field: value})
    with pytest.raises(ValueError, match=field.split("_")[0]):
        cfg.validate()


def test_config_round_trips_through_dict():
    cfg = TrainConfig(encoder="ame", terrain="flat", ppo=PPOConfig(epochs=3))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg


def test_recipe_flags_build_typed_config(load_script):
    recipe = load_script("recipes/ppo_glad.py")
    cfg, demo = recipe.config_from_args(recipe.parse_args([]))
    assert demo and cfg.num_envs == 4 and cfg.terrain == "flat" and cfg.backend == "cpu"
    cfg, demo = recipe.config_from_args(recipe.parse_args(
        ["--paper-scale", "--backend", "warp", "--device", "cuda", "--encoder", "ame_gc", "--epochs", "3",
         "--lr", "5e-4", "--clip-value", "false"]))
    assert not demo and cfg.num_envs == 4096 and cfg.iterations == 10_000 and cfg.seed == 42
    assert cfg.terrain is None and cfg.backend == "warp" and cfg.encoder == "ame_gc"
    assert cfg.ppo.epochs == 3 and cfg.ppo.lr == 5e-4 and cfg.ppo.clip_value is False
    assert cfg.ppo.steps_per_env == 24 and cfg.ppo.minibatches == 4
    cfg, _ = recipe.config_from_args(recipe.parse_args(["--stage", "2", "--terrain", "curriculum"]))
    assert cfg.stage == 2 and cfg.terrain is None and cfg.num_envs == 4
    assert "compile_math" not in cfg.env_overrides
    cfg, _ = recipe.config_from_args(recipe.parse_args(["--compile-math"]))
    assert cfg.env_overrides == {"compile_math": True}
    cfg, _ = recipe.config_from_args(recipe.parse_args(["--preset", "walk", "--amp", "true"]))
    assert cfg.env_overrides == {"preset": "walk"} and cfg.ppo.amp is True and cfg.ppo.compile is False
    with pytest.raises(SystemExit):
        recipe.parse_args(["--encoder", "transformer"])


def test_plot_training_overlays_runs(tmp_path, load_script):
    plot = load_script("recipes/plot_training.py")
    for run, offset in (("glad", 0.0), ("ame", -1.0)):
        scalars = tmp_path / run / "logs" / "scalars"
        scalars.mkdir(parents=True)
        for name in plot.DEFAULT_METRICS:
            # iteration 2 logged twice (a resume): the last value wins; NaN rows are skipped
            (scalars / f"{name}.csv").write_text(f"1,{offset}\n2,nan\n2,{offset + 1}\n3,{offset + 2}\n")
    steps, values = plot.read_scalar(tmp_path / "glad", "episode_return")
    assert steps == [1, 2, 3] and values == [0.0, 1.0, 2.0]
    out = plot.main([str(tmp_path / "glad"), str(tmp_path / "ame"), "--out", str(tmp_path / "c.png")])
    assert out.stat().st_size > 0
    with pytest.raises(FileNotFoundError, match="CSV-logged run"):
        plot.read_scalar(tmp_path / "missing", "episode_return")


def test_loggers_write_where_documented(tmp_path):
    from torchrl.record.loggers import CSVLogger, TensorboardLogger

    from glad_rl.training import make_logger

    csv_logger = make_logger(TrainConfig(out=str(tmp_path / "a"), logger="csv"))
    assert isinstance(csv_logger, CSVLogger)
    csv_logger.log_scalar("episode_return", 1.5, step=3)
    assert (tmp_path / "a" / "logs" / "scalars" / "episode_return.csv").read_text() == "3,1.5\n"
    tb_logger = make_logger(TrainConfig(out=str(tmp_path / "b"), logger="tensorboard"))
    assert isinstance(tb_logger, TensorboardLogger)
