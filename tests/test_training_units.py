"""Unit tests of the training pieces: normaliser, adaptive learning rate, configs, recipe flags."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from glad_rl.training import AdaptiveKLSchedule, PPOConfig, RunningObsNorm, TrainConfig, gaussian_kl
from glad_rl.training.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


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
                                         ("logger", "wandb"), ("iterations", 0), ("keep_last", 0),
                                         ("keep_every", -1)])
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


def test_config_error_spells_fields_either_way():
    cfg = TrainConfig(num_envs=2, ppo=PPOConfig(steps_per_env=3, minibatches=7))
    with pytest.raises(ConfigError) as err:
        cfg.validate()
    assert str(err.value) == ("PPOConfig.minibatches 7 is more than the 6 samples of a rollout "
                              "(TrainConfig.num_envs 2 x PPOConfig.steps_per_env 3)")
    assert err.value.spelled(lambda f: f"--{f.replace('_', '-')}") == (
        "--minibatches 7 is more than the 6 samples of a rollout (--num-envs 2 x --steps-per-env 3)")


@pytest.mark.parametrize("text,value", [("true", True), ("Yes", True), ("1", True), ("on", True),
                                        ("false", False), ("NO", False), ("0", False), ("off", False)])
def test_recipe_bool_flags_parse(load_script, text, value):
    recipe = load_script("recipes/ppo_glad.py")
    assert recipe.parse_args(["--adaptive-lr", text]).adaptive_lr is value


@pytest.mark.parametrize("argv,message", [
    (["--adaptive-lr", "ture"], "argument --adaptive-lr: expected true or false, got 'ture'"),
    (["--terrain", "moon"], "argument --terrain: invalid choice: 'moon' (choose from 'curriculum', 'flat'"),
    (["--num-envs", "0"], "--num-envs must be >= 1, got 0"),
    (["--gamma", "1.5"], "--gamma must be in [0, 1], got 1.5"),
    (["--lr-min", "0.1"], "--lr-min 0.1 is above --lr-max 0.01"),
    (["--minibatches", "500"], "--minibatches 500 is more than the 96 samples of a rollout (--num-envs 4 x"),
    (["--keep-every", "-1"], "--keep-every must be >= 0"),
    (["--device", "gpu"], "--device 'gpu' is not a torch device"),
    (["--init-from", "absent.pt"], "--init-from: checkpoint 'absent.pt' does not exist"),
    (["--resume", "absent.pt"], "--resume: checkpoint 'absent.pt' does not exist"),
])
def test_recipe_refuses_bad_flags_in_one_line_before_building(load_script, tmp_path, monkeypatch, capsys,
                                                              argv, message):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as exit_info:
        load_script("recipes/ppo_glad.py").main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err and "None" not in err
    assert list(tmp_path.iterdir()) == []  # nothing was built or written


def test_recipe_help_is_fast_and_shows_every_default(load_script):
    """--help imports neither torch nor mujoco (it took 8.5 s when it did) and shows each flag's demo /
    paper default."""
    recipe = load_script("recipes/ppo_glad.py")
    code = ("import runpy, sys\nsys.argv = ['ppo_glad.py', '--help']\ntry:\n"
            f"    runpy.run_path({str(ROOT / 'recipes' / 'ppo_glad.py')!r}, run_name='__main__')\n"
            "except SystemExit:\n    pass\n"
            "print('imported:', [m for m in ('torch', 'mujoco') if m in sys.modules])\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "COLUMNS": "250"}).stdout
    assert out.rstrip().endswith("imported: []"), out[-300:]
    text = " ".join(out.split())
    assert "robots (per rank with --distributed) (demo 4, --paper-scale 4096)" in text
    assert "test course a-d (demo flat, --paper-scale curriculum)" in text
    for name, help_text in recipe.PPO_HELP.items():
        flag = "--" + name.replace("_", "-")
        assert f"{help_text} {recipe._defaults(name)}" in text and flag in text, name
    assert "--minibatches MINIBATCHES minibatches per epoch" in text and "(demo 2, --paper-scale 4)" in text
    assert "--adaptive-lr BOOL adapt the learning rate" in text and "(default true)" in text


def test_counts_read_right():
    from glad_rl.cli import plural

    assert (plural(1, "iteration"), plural(0, "env"), plural(5, "iteration")) == (
        "1 iteration", "0 envs", "5 iterations")


def test_demo_time_is_stated_once_the_same_way(load_script):
    doc = " ".join(load_script("recipes/ppo_glad.py").__doc__.split())
    readme = " ".join((ROOT / "README.md").read_text().split())
    sentence = "It takes about 10 s on 2 idle cores and over a minute when other jobs keep them busy"
    assert sentence in doc and sentence in readme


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
