"""Unit tests of the training pieces: normaliser, adaptive learning rate, configs, recipe flags."""

from __future__ import annotations

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.objectives import KLAdaptiveLR

from glad_rl.envs.config import make_config
from glad_rl.training import PPOConfig, RunningObsNorm, TrainConfig, gaussian_kl, memory
from glad_rl.training.config import ConfigError, small_demo_config
from glad_rl.training.flags import PPO_HELP, config_from_args, defaults, parse_args
from glad_rl.training.resume import RESUME_FLAGS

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


def test_adaptive_lr_keeps_the_hand_written_schedules_trajectory():
    """torchrl's KLAdaptiveLR (the trainer's schedule) on a fixed KL sequence gives the learning rates the
    schedule written here before gave (captured from it): / 1.5 above 2 target, * 1.5 below target / 2 (but
    above 0), the band's edges and a KL of 0 leave it, clamped to [lr_min, lr_max]."""
    opt = torch.optim.Adam([torch.nn.Parameter(torch.zeros(1))], lr=1e-3)
    p = PPOConfig(lr=1e-3, desired_kl=0.01, lr_min=5e-4, lr_max=2e-3)
    sched = KLAdaptiveLR(opt, p.desired_kl, min_lr=p.lr_min, max_lr=p.lr_max)
    kls = [0.05, 0.01, 0.03, 0.0, 0.02, 0.005, 0.001, 0.001, 0.001, 0.001, 0.0201, 0.0049]
    lrs = []
    for kl in kls:
        sched.step(kl)
        lrs.append(opt.param_groups[0]["lr"])
    assert lrs == pytest.approx([1e-3 / 1.5, 1e-3 / 1.5, 5e-4, 5e-4, 5e-4, 5e-4, 7.5e-4, 1.125e-3, 1.6875e-3,
                                 2e-3, 2e-3 / 1.5, 2e-3], rel=1e-12)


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
    setattr(cfg.env if field == "stage" else cfg, field, value)  # the stage is the env config's
    with pytest.raises(ValueError, match=str(value)):
        cfg.validate()


@pytest.mark.parametrize("field,value", [("steps_per_env", 0), ("clip_epsilon", -0.1), ("gamma", 1.5)])
def test_ppo_config_rejects_bad_values(field, value):
    cfg = PPOConfig(**{field: value})
    with pytest.raises(ValueError, match=field.split("_")[0]):
        cfg.validate()


def test_config_round_trips_through_dict():
    cfg = TrainConfig(encoder="ame", terrain="flat", ppo=PPOConfig(epochs=3), env=make_config(2, "walk"))
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown TrainConfig field 'env_overrides'"):
        TrainConfig.from_dict({**cfg.to_dict(), "env_overrides": {}})


def test_small_demo_config_refuses_unknown_names():
    assert small_demo_config(num_envs=2, env=make_config(1, "walk")).env.preset == "walk"
    with pytest.raises(ValueError, match="unknown TrainConfig field 'num_env'"):
        small_demo_config(num_env=2)
    with pytest.raises(ValueError, match="unknown TrainConfig field 'stage'.*make_config"):
        small_demo_config(stage=2)


@pytest.mark.parametrize(("argv", "says"), [
    (["--env", "nope=1"], "--env: unknown env config field 'nope'"),
    (["--env", "track_ang_vel=abc"], "--env: env config field 'rewards.track_ang_vel.weight' must be float"),
])
def test_a_bad_env_override_is_an_error_naming_it(argv, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        config_from_args(parse_args(argv))


def test_an_env_override_needs_the_form_field_equals_value(capsys):
    with pytest.raises(SystemExit):
        parse_args(["--env", "max_tilt_rad"])
    assert "argument --env: expected FIELD=VALUE, got 'max_tilt_rad'" in capsys.readouterr().err


def test_recipe_flags_build_typed_config():
    cfg, demo = config_from_args(parse_args([]))
    assert demo and cfg.num_envs == 4 and cfg.terrain == "flat" and cfg.backend == "cpu"
    cfg, demo = config_from_args(parse_args(
        ["--paper-scale", "--backend", "warp", "--device", "cuda", "--encoder", "ame_gc", "--epochs", "3",
         "--lr", "5e-4", "--clip-value", "false"]))
    assert not demo and cfg.num_envs == 4096 and cfg.iterations == 10_000 and cfg.seed == 42
    assert cfg.terrain is None and cfg.backend == "warp" and cfg.encoder == "ame_gc"
    assert cfg.ppo.epochs == 3 and cfg.ppo.lr == 5e-4 and cfg.ppo.clip_value is False
    assert cfg.ppo.steps_per_env == 24 and cfg.ppo.minibatches == 4
    cfg, _ = config_from_args(parse_args(["--stage", "2", "--terrain", "curriculum"]))
    assert cfg.stage == 2 and cfg.terrain is None and cfg.num_envs == 4
    assert cfg.env == make_config(2) and not cfg.env.compile_math
    cfg, _ = config_from_args(parse_args(["--compile-math"]))
    assert cfg.env == make_config(1, compile_math=True)
    cfg, _ = config_from_args(parse_args(["--preset", "walk", "--amp", "true"]))
    assert cfg.env == make_config(1, "walk") and cfg.ppo.amp is True and cfg.ppo.compile is False
    cfg, _ = config_from_args(parse_args(["--preset", "walk", "--env", "track_ang_vel=0", "--env",
                                          "track_ang_vel_z=2.0", "--env", "track_ang_vel_z.sigma=0.5"]))
    r = cfg.env.rewards
    assert (r.track_ang_vel.weight, r.track_ang_vel_z.weight, r.track_ang_vel_z.sigma) == (0.0, 2.0, 0.5)
    assert cfg.env == make_config(1, "walk", track_ang_vel=0.0, track_ang_vel_z=2.0,
                                  **{"track_ang_vel_z.sigma": 0.5})
    assert cfg.init_at_random_ep_len is True  # legged_gym's train.py: learn(init_at_random_ep_len=True)
    cfg, _ = config_from_args(parse_args(["--init-at-random-ep-len", "false"]))
    assert cfg.init_at_random_ep_len is False
    from glad_rl.training.build import make_training_env

    for value in (True, False):  # the training env takes it; a reset of all its envs then draws the clocks
        env = make_training_env(small_demo_config(num_envs=2, init_at_random_ep_len=value))
        assert env.random_episode_clock is value
        env.close()
    with pytest.raises(SystemExit):
        parse_args(["--encoder", "transformer"])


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
def test_recipe_bool_flags_parse(text, value):
    assert parse_args(["--adaptive-lr", text]).adaptive_lr is value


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
    (["--out", ""], "--out must name a run directory, got ''"),
    (["--distributed"], "--distributed: this process was not started by torchrun (no RANK, WORLD_SIZE"),
    (["--paper-scale"], "--paper-scale without --backend would run 4096 envs on the cpu backend on cpu; "),
])
def test_recipe_refuses_bad_flags_in_one_line_before_building(load_script, tmp_path, monkeypatch, capsys,
                                                              argv, message):
    monkeypatch.chdir(tmp_path)
    for name in ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT"):
        monkeypatch.delenv(name, raising=False)
    with pytest.raises(SystemExit) as exit_info:
        load_script("recipes/ppo_glad.py").main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err and "None" not in err
    assert list(tmp_path.iterdir()) == []  # nothing was built or written


def refusal(recipe, argv, capsys) -> str:
    """The one-line error of ``recipe.main(argv)`` (exit status 2)."""
    with pytest.raises(SystemExit) as exit_info:
        recipe.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_recipe_refuses_an_out_it_cannot_use(load_script, tmp_path, monkeypatch, capsys):
    from glad_rl.training import run_dir

    recipe = load_script("recipes/ppo_glad.py")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notes.txt").write_text("a file")
    assert "--out notes.txt is a file, not a directory" in refusal(recipe, ["--out", "notes.txt"], capsys)
    assert "--out notes.txt/run: " in refusal(recipe, ["--out", "notes.txt/run"], capsys)

    def read_only(*args, **kwargs):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(run_dir.tempfile, "TemporaryDirectory", read_only)  # a read-only directory
    err = refusal(recipe, ["--out", "runs/x"], capsys)
    assert f"--out runs/x: cannot write into {tmp_path} (Permission denied)" in err
    monkeypatch.undo()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "tensorboard", None)  # not installed
    err = refusal(recipe, ["--logger", "tensorboard"], capsys)
    assert "--logger tensorboard: the tensorboard package is not installed; pip install tensorboard" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_recipe_refuses_more_envs_than_memory_holds_and_says_what_fits(load_script, tmp_path, monkeypatch,
                                                                      capsys):
    from glad_rl.training import preflight

    recipe = load_script("recipes/ppo_glad.py")
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(preflight, "available_memory_bytes", lambda: 24 * 2**30)
    err = refusal(recipe, ["--num-envs", "100000"], capsys)
    assert "--num-envs 100000 needs about " in err and "but 24.0 GiB is available here; about " in err
    fits = int(err.split("about ")[-1].split(" envs fit")[0])
    memory.check_memory(fits, 24, 24 * 2**30)  # what it says fits, fits (the demo's 24 steps per env)
    with pytest.raises(ValueError, match=f"--num-envs {fits + 1} needs"):
        memory.check_memory(fits + 1, 24, 24 * 2**30)
    memory.check_memory(10**6, 24, None)  # memory unknown: not checked
    assert list(tmp_path.iterdir()) == []


def test_progress_shows_no_nan_before_an_episode_finished():
    from glad_rl.training.trainer import progress_fields

    metrics = {"episode_return": float("nan"), "episode_length": float("nan"), "terrain_level": 0.0,
               "env_steps_per_s": 1234.4, "kl": 0.01}
    short = progress_fields(metrics, short=True)
    assert short == {"ret": "n/a", "lvl": "0.00", "sps": "1234", "kl": "0.0100"}
    assert progress_fields({**metrics, "episode_return": 1.5})["return"] == "1.500"
    assert progress_fields(metrics)["ep_len"] == "n/a"


def test_help_and_docs_agree_on_out_resume_flags_and_compile_math(load_script):
    """One statement of each, said alike by --help and the docs; the compile's duration is a measured
    figure of docs/BENCHMARKS.md alone."""
    from glad_rl.training.flags import OUT_RULE

    readme = " ".join((ROOT / "README.md").read_text().split())
    usage = " ".join((ROOT / "docs" / "USAGE.md").read_text().split())
    assert f"only {', '.join(RESUME_FLAGS)} may change" in usage
    assert RESUME_FLAGS == ("--iterations", "--out", "--checkpoint-every", "--keep-last", "--keep-every",
                            "--logger", "--compile-math")
    parser_help = _help_text(load_script("recipes/ppo_glad.py"))
    assert f"only {', '.join(RESUME_FLAGS)} may change" in parser_help
    compile_math = parser_help.split("--compile-math torch.compile")[1].split("--no-progress")[0]
    assert "docs/BENCHMARKS.md" in compile_math and not any(c.isdigit() for c in compile_math), compile_math
    for doc in (readme, usage, " ".join((ROOT / "docs" / "API.md").read_text().split())):
        assert not re.search(r"\d+ s (of )?compil", doc) and "docs/BENCHMARKS.md" in doc
    benchmarks = (ROOT / "docs" / "BENCHMARKS.md").read_text()
    assert re.search(r"--compile-math.*compile", benchmarks[:benchmarks.index("## Record")])
    out_help = parser_help.split(" --out OUT ")[1].split(" --checkpoint-every")[0]
    assert OUT_RULE in out_help and f"must be {OUT_RULE}" in readme and OUT_RULE in usage


def _help_text(recipe) -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
        recipe.parse_args(["--help"])
    return " ".join(buf.getvalue().split())


def test_eval_glad_help_shows_defaults(load_script):
    text = _help_text(load_script("recipes/eval_glad.py"))
    for flag, default in (("--backend", "cpu"), ("--device", "cpu"), ("--seeds", "5"),
                          ("--seed-base", "0"), ("--instances", "64"), ("--robots", "512"),
                          ("--holes", "0.0"), ("--env-stage", "2")):
        after = text.split(f" {flag} ", 1)[1]
        assert f"(default: {default})" in after.split(" --")[0], (flag, after[:200])
    assert "(default: None)" not in text and "(default: False)" not in text


def test_recipe_help_is_fast_and_shows_every_default():
    """--help imports neither torch nor mujoco (it took 8.5 s when it did) and shows each flag's demo /
    paper default."""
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
    for name, help_text in PPO_HELP.items():
        flag = "--" + name.replace("_", "-")
        assert f"{help_text} {defaults(name)}" in text and flag in text, name
    assert "--minibatches MINIBATCHES minibatches per epoch" in text and "(demo 2, --paper-scale 4)" in text
    assert "--adaptive-lr BOOL adapt the learning rate" in text and "(default true)" in text


def test_counts_read_right():
    from glad_rl.cli import plural

    assert (plural(1, "iteration"), plural(0, "env"), plural(5, "iteration")) == (
        "1 iteration", "0 envs", "5 iterations")


def test_timings_are_in_the_docs_not_in_the_help():
    """The README (a doc) says how long the demo takes; the recipe's --help description says what it does."""
    source = (ROOT / "glad_rl" / "commands" / "train.py").read_text()  # the recipe's --help description
    doc = " ".join(ast.get_docstring(ast.parse(source)).split())
    readme = " ".join((ROOT / "README.md").read_text().split())
    assert "It takes about 10 s on 2 idle cores and over a minute when other jobs keep them busy" in readme
    assert " s on " not in doc and "minute" not in doc and "H200" not in doc and "H100" not in doc


def test_plot_training_overlays_runs(tmp_path, load_script):
    plot = load_script("recipes/plot_training.py")
    for run, offset in (("glad", 0.0), ("ame", -1.0)):
        scalars = tmp_path / run / "logs" / "scalars"
        scalars.mkdir(parents=True)
        for name in plot.DEFAULT_METRICS:
            # iteration 2 logged twice (a resume): the last value wins; NaN rows are skipped
            header = "iteration,value\n" if run == "glad" else ""  # files written before the header row too
            rows = f"1,{offset}\n2,nan\n2,{offset + 1}\n3,{offset + 2}\n"
            (scalars / f"{name}.csv").write_text(header + rows)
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
    assert not (tmp_path / "a").exists()  # no folder before there is something to write into it
    csv_logger.log_scalar("episode_return", 1.5, step=3)
    csv_logger.log_scalar("episode_return", 2.5, step=4)
    path = tmp_path / "a" / "logs" / "scalars" / "episode_return.csv"
    assert path.read_text() == "iteration,value\n3,1.5\n4,2.5\n"
    assert sorted(p.name for p in (tmp_path / "a" / "logs").iterdir()) == ["scalars"]  # no empty videos/
    again = make_logger(TrainConfig(out=str(tmp_path / "a"), logger="csv"))  # a resumed run appends
    again.log_scalar("episode_return", 3.5, step=5)
    assert path.read_text() == "iteration,value\n3,1.5\n4,2.5\n5,3.5\n"
    tb_logger = make_logger(TrainConfig(out=str(tmp_path / "b"), logger="tensorboard"))
    assert isinstance(tb_logger, TensorboardLogger)
