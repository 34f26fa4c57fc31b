"""End-to-end PPO runs on the real CPU env and modules (tiny sizes)."""

from __future__ import annotations

import dataclasses
import math
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from glad_rl.envs.config import RewardConfig, make_config
from glad_rl.modules import ENCODERS
from glad_rl.training import PPOConfig, build_trainer, load_checkpoint, small_demo_config
from glad_rl.training.run_dir import MARKER

pytestmark = pytest.mark.usefixtures("one_torch_thread")

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "ppo_glad.py"




def tiny_cfg(out, **kw):
    base = dict(num_envs=2, iterations=2, checkpoint_every=2,
                ppo=PPOConfig(steps_per_env=4, epochs=2, minibatches=2))
    return small_demo_config(out=str(out), **{**base, **kw})


def params(module):
    return {k: v.clone() for k, v in module.state_dict().items() if torch.is_tensor(v)}


def assert_same_state(a, b, name):
    pa, pb = params(a), params(b)
    assert pa.keys() == pb.keys(), name
    for k in pa:
        assert torch.equal(pa[k], pb[k]), (name, k)


@pytest.mark.slow
def test_default_command_writes_logs_and_checkpoint(tmp_path, monkeypatch, capsys, load_script):
    monkeypatch.chdir(tmp_path)
    status = load_script("recipes/ppo_glad.py").main([])  # exactly the no-flag default
    assert status == "done"
    assert "Small CPU demo" in capsys.readouterr().out
    run = tmp_path / "runs" / "demo"
    ckpt = load_checkpoint(run / "checkpoints" / "last.pt")
    assert ckpt["iteration"] == small_demo_config().iterations
    assert ckpt["encoder"] == "glad"
    for name in ("episode_return", "reward_per_step", "terrain_level", "kl", "lr", "lr_mean", "lr_min",
                 "lr_max", "loss_critic", "value_explained_variance", "base_height",
                 "env_steps_per_s", "iteration_time_s", "fall_rate", "episode_length"):
        lines = (run / "logs" / "scalars" / f"{name}.csv").read_text().splitlines()
        assert lines[0] == "iteration,value" and len(lines) == 1 + small_demo_config().iterations, name
    assert list((run / "logs" / "scalars" / "reward_terms").glob("*.csv"))
    assert not (run / "logs" / "videos").exists()
    # The same command again would mix a second run into runs/demo: refused in one line, nothing touched.
    before = {p: p.stat().st_mtime_ns for p in run.rglob("*")}
    with pytest.raises(SystemExit) as exit_info:
        load_script("recipes/ppo_glad.py").main([])
    assert exit_info.value.code == 2
    assert "--out runs/demo already holds a run" in capsys.readouterr().err
    assert {p: p.stat().st_mtime_ns for p in run.rglob("*")} == before


@pytest.mark.slow
@pytest.mark.parametrize("encoder", sorted(ENCODERS))
def test_every_encoder_trains_two_iterations(tmp_path, encoder):
    trainer = build_trainer(tiny_cfg(tmp_path, encoder=encoder))
    before = params(trainer.actor)
    assert trainer.train(progress=False) == "done"
    assert trainer.iteration == 2
    after = params(trainer.actor)
    assert any(not torch.equal(before[k], after[k]) for k in before)
    saved = load_checkpoint(tmp_path / "checkpoints" / "last.pt", encoder=encoder)
    assert saved["iteration"] == 2
    for k, v in after.items():  # the checkpoint holds the weights the run ended with
        assert torch.equal(saved["actor"][k], v), k


@pytest.mark.slow
def test_resume_reproduces_uninterrupted_run(tmp_path):
    full = build_trainer(tiny_cfg(tmp_path / "full", iterations=4, exact_resume=True))
    logs = []
    full.train(progress=False, on_iteration=lambda i, m: logs.append((i, m["reward_per_step"], m["kl"])))

    first = build_trainer(tiny_cfg(tmp_path / "split", iterations=2, exact_resume=True))
    first.train(progress=False)
    resumed = build_trainer(tiny_cfg(tmp_path / "split", iterations=4, exact_resume=True))
    resumed.resume(str(tmp_path / "split" / "checkpoints" / "iter_000002.pt"))
    assert resumed.iteration == 2
    logs_resumed = []
    resumed.train(progress=False,
                  on_iteration=lambda i, m: logs_resumed.append((i, m["reward_per_step"], m["kl"])))

    assert logs_resumed == logs[2:]
    for name in ("actor", "critic", "actor_norm", "critic_norm"):
        assert_same_state(getattr(full, name), getattr(resumed, name), name)
    assert full.optimizer.param_groups[0]["lr"] == resumed.optimizer.param_groups[0]["lr"]


@pytest.mark.slow
def test_stage_two_starts_from_stage_one_checkpoint(tmp_path):
    stage1 = build_trainer(tiny_cfg(tmp_path / "s1", iterations=1, checkpoint_every=1))
    stage1.train(progress=False)
    stage2 = build_trainer(tiny_cfg(tmp_path / "s2", iterations=1, checkpoint_every=1, env=make_config(2),
                                    terrain=None))
    stage2.init_from(str(tmp_path / "s1" / "checkpoints" / "last.pt"))
    for name in ("actor", "critic", "actor_norm"):
        assert_same_state(getattr(stage1, name), getattr(stage2, name), name)
    assert stage2.iteration == 0
    assert stage2.train(progress=False) == "done"
    ckpt = load_checkpoint(tmp_path / "s2" / "checkpoints" / "last.pt")
    curriculum, env = ckpt["rank_states"][0]["env"]  # the curriculum layout: TransformedEnv(env, curriculum)
    assert ckpt["stage"] == 2 and env["_extra_state"]["levels"].shape == (2,)
    assert set(curriculum["_extra_state"]) == {"generator"}
    with pytest.raises(ValueError, match="'ame'"):
        build_trainer(tiny_cfg(tmp_path / "s2b", encoder="ame")).init_from(
            str(tmp_path / "s1" / "checkpoints" / "last.pt"))


@pytest.mark.slow
@pytest.mark.parametrize("speed", [{}, {"amp": True, "compile": True}], ids=["fp32", "amp+compile"])
def test_first_minibatch_ratio_is_one(tmp_path, speed):
    """Also with the speed knobs: the bf16 encoders and compiled networks compute the rollout's and the
    loss's passes alike, so the first PPO ratio stays 1 (and the logged tracking errors are finite)."""
    cfg = tiny_cfg(tmp_path)
    cfg.ppo = dataclasses.replace(cfg.ppo, **speed)
    trainer = build_trainer(cfg)
    batch = trainer.collector.rollout()
    with torch.no_grad():
        trainer.gae(batch)
        out = trainer.compute_loss(batch.reshape(-1))
    assert abs(float(out["max_ratio"]) - 1) < 1e-5 and abs(float(out["mean_ratio"]) - 1) < 1e-5
    metrics = trainer.train_iteration()
    assert math.isfinite(metrics["lin_vel_error"]) and math.isfinite(metrics["yaw_rate_error"])


@pytest.mark.slow
def test_nan_loss_stops_and_keeps_last_good_checkpoint(tmp_path):
    trainer = build_trainer(tiny_cfg(tmp_path, iterations=3, checkpoint_every=1))
    good = {}

    def poison(i, metrics):  # after iteration 1 is saved, make the critic output NaN
        if i == 1:
            good.update(params(trainer.actor))
            with torch.no_grad():
                trainer.critic.module.mlp[-1].bias.fill_(float("nan"))

    assert trainer.train(progress=False, on_iteration=poison) == "nan"
    ckpts = sorted(p.name for p in (tmp_path / "checkpoints").glob("iter_*.pt"))
    assert ckpts == ["iter_000001.pt"]
    last = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert last["iteration"] == 1
    assert all(torch.equal(last["actor"][k], good[k]) for k in good)


@pytest.mark.slow
def test_ctrl_c_saves_last_finished_iteration(tmp_path):
    trainer = build_trainer(tiny_cfg(tmp_path, iterations=5, checkpoint_every=10))

    def interrupt(i, metrics):
        if i == 2:
            raise KeyboardInterrupt

    assert trainer.train(progress=False, on_iteration=interrupt) == "interrupted"
    # Interrupted inside iteration 2's bookkeeping: the saved state is the one after iteration 1.
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == 1


@pytest.mark.slow
def test_ctrl_c_during_a_checkpoint_write_saves_that_iteration(tmp_path, monkeypatch, capsys):
    import glad_rl.training.checkpoint as checkpoint

    trainer = build_trainer(tiny_cfg(tmp_path, iterations=3, checkpoint_every=1))
    real_save, hit = torch.save, []

    def save(obj, f):
        if Path(f).name == "iter_000002.pt.tmp" and not hit:
            hit.append(f)
            Path(f).write_bytes(b"half")
            raise KeyboardInterrupt
        real_save(obj, f)

    monkeypatch.setattr(checkpoint.torch, "save", save)
    assert trainer.train(progress=False) == "interrupted"
    assert hit and "saved the state after iteration 2" in capsys.readouterr().out
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] == 2
    assert load_checkpoint(tmp_path / "checkpoints" / "iter_000002.pt")["iteration"] == 2
    assert not list((tmp_path / "checkpoints").glob("*.tmp"))


@pytest.mark.slow
def test_ctrl_c_before_the_first_iteration_writes_nothing(tmp_path, monkeypatch, capsys):
    trainer = build_trainer(tiny_cfg(tmp_path / "run"))

    def interrupted_rollout():
        raise KeyboardInterrupt

    monkeypatch.setattr(trainer.collector, "rollout", interrupted_rollout)
    assert trainer.train(progress=False) == "interrupted"
    assert "nothing saved" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == []  # not even the run directory or an empty logs/


TINY_FLAGS = ["--num-envs", "2", "--steps-per-env", "2", "--no-progress"]


def test_recipe_ctrl_c_during_the_env_build_is_one_line_and_leaves_nothing(tmp_path, monkeypatch, capsys,
                                                                          load_script):
    import glad_rl.training.build as build

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    recipe = load_script("recipes/ppo_glad.py")
    monkeypatch.setattr(build, "make_training_env", interrupted)
    assert recipe.main([*TINY_FLAGS, "--out", str(tmp_path / "runs" / "x")]) == "interrupted"
    assert recipe._exit_status("interrupted") == 130
    captured = capsys.readouterr()
    assert captured.err == "ppo_glad.py: interrupted before training started: nothing saved\n"
    assert list(tmp_path.iterdir()) == []


def test_recipe_second_ctrl_c_while_saving_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch,
                                                                                capsys, load_script):
    import glad_rl.training.checkpoint as checkpoint

    def interrupted_save(obj, f):  # every write: the periodic one, then the one the interrupt asks for
        Path(f).write_bytes(b"half")
        raise KeyboardInterrupt

    recipe = load_script("recipes/ppo_glad.py")
    monkeypatch.setattr(checkpoint.torch, "save", interrupted_save)
    out = tmp_path / "run"
    assert recipe.main([*TINY_FLAGS, "--iterations", "1", "--out", str(out)]) == "interrupted"
    err = capsys.readouterr().err
    assert err == "ppo_glad.py: interrupted again while writing the checkpoint: nothing saved\n"
    assert list(tmp_path.iterdir()) == []  # no .tmp, and no logs of a run that kept nothing


def test_recipe_that_fails_before_its_first_checkpoint_leaves_nothing_behind(tmp_path, monkeypatch, capsys,
                                                                            load_script):
    from glad_rl.training.trainer import PPOTrainer

    recipe = load_script("recipes/ppo_glad.py")
    real_log = PPOTrainer._log

    def log_then_run_out_of_memory(self, metrics):
        real_log(self, metrics)
        if self.iteration == 2:
            raise MemoryError("simulated")

    monkeypatch.setattr(PPOTrainer, "_log", log_then_run_out_of_memory)
    out = tmp_path / "runs" / "x"
    argv = [*TINY_FLAGS, "--iterations", "3", "--checkpoint-every", "10", "--out", str(out)]
    with pytest.raises(MemoryError):
        recipe.main(argv)
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    # A run killed outright (SIGKILL) leaves its marked directory and logs: the next run in that --out
    # removes them and starts.
    (out / "logs" / "scalars").mkdir(parents=True)
    (out / MARKER).write_text("glad_rl run directory\npid 1\n")
    (out / "logs" / "scalars" / "kl.csv").write_text("iteration,value\n1,0.5\n2,0.5\n")
    assert recipe.main([*TINY_FLAGS, "--iterations", "1", "--out", str(out)]) == "done"
    said = capsys.readouterr().out
    assert "holds no checkpoint: removing the logs an earlier run left there (logs/)" in said
    rows = (out / "logs" / "scalars" / "kl.csv").read_text().splitlines()
    assert rows[0] == "iteration,value" and [r.split(",")[0] for r in rows[1:]] == ["1"]  # the new run's
    assert load_checkpoint(out / "checkpoints" / "last.pt")["iteration"] == 1


@pytest.mark.slow
def test_checkpoint_retention_and_stale_temporaries(tmp_path):
    (tmp_path / "checkpoints").mkdir()
    (tmp_path / "checkpoints" / "iter_000003.pt.tmp").touch()  # a 0-byte leftover of a killed write
    trainer = build_trainer(tiny_cfg(tmp_path, iterations=5, checkpoint_every=1, keep_last=2, keep_every=2))
    assert trainer.train(progress=False) == "done"
    names = sorted(p.name for p in (tmp_path / "checkpoints").iterdir())
    assert names == ["iter_000002.pt", "iter_000004.pt", "iter_000005.pt", "last.pt"]


@pytest.mark.slow
def test_return_improves_on_flat_ground(tmp_path):
    """Seeded, loose: PPO on the real env raises the mean return of its last iterations over its first.

    Scaled to CI: with the full reward, 8-32 envs and up to 20 iterations showed no change beyond noise
    (falls and command sampling dominate; measured while writing this test), so the reward is reduced to
    its action-rate term on short flat-ground episodes, with a myopic discount (gamma = lambda = 0), a
    fixed lr and no entropy bonus. PPO must then learn to act smoother and explore less; a sign error
    in the advantages, the loss or the optimiser step makes the return fall instead.
    """
    others = {k: 0.0 for k in RewardConfig().weights() if k != "action_rate"}
    cfg = small_demo_config(num_envs=8, iterations=25, checkpoint_every=100, out=str(tmp_path),
                            env=make_config(1, **others, episode_length_s=0.8),
                            ppo=PPOConfig(steps_per_env=24, minibatches=2, gamma=0.0, lmbda=0.0, lr=1e-3,
                                          adaptive_lr=False, entropy_coeff=0.0))
    trainer = build_trainer(cfg)
    rewards, entropy = [], []

    def record(i, m):
        rewards.append(m["reward_per_step"])
        entropy.append(m["entropy"])

    trainer.train(progress=False, on_iteration=record)
    first, last = sum(rewards[:5]) / 5, sum(rewards[-5:]) / 5
    assert last > first + 0.03 * abs(first), rewards
    assert entropy[-1] < entropy[0], entropy


@pytest.mark.slow
def test_lean_and_torchrl_collectors_train_identically(tmp_path):
    # AME (no Gumbel draws: torchrl's Collector runs the policy once when built, see test_collector.py).
    logs = {}
    for collector in ("torchrl", "lean"):
        ppo = PPOConfig(steps_per_env=4, epochs=2, minibatches=2, collector=collector)
        trainer = build_trainer(tiny_cfg(tmp_path / collector, encoder="ame", ppo=ppo))
        log = logs[collector] = []
        trainer.train(progress=False, on_iteration=lambda i, m, log=log: log.append(
            (m["reward_per_step"], m["kl"], m["loss_critic"])))
    assert logs["torchrl"] == logs["lean"]


@pytest.mark.slow
def test_sigterm_stops_the_recipe_and_keeps_a_checkpoint(tmp_path):
    """``timeout`` / schedulers send SIGTERM: the run stops like Ctrl-C and writes its checkpoint."""
    cmd = [sys.executable, str(RECIPE), "--iterations", "1000", "--num-envs", "2", "--steps-per-env", "2",
           "--out", str(tmp_path), "--no-progress"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:  # the first progress line: training is under way
        if line.startswith("iter 10/"):
            break
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 128 + signal.SIGTERM, out  # the recipe exits 0 only for a finished run
    assert out.count("interrupted") == 1 and "interrupted: saved the state after iteration" in out
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] >= 9


@pytest.mark.slow
def test_sigint_stops_the_recipe_even_when_inherited_as_ignored(tmp_path):
    """A background job of a shell script inherits SIGINT as ignored (so Python installs no Ctrl-C
    handler); recipes/train_on_device.sh stops runs with ``timeout -s INT``: the run still stops, saves."""
    cmd = [sys.executable, str(RECIPE), "--iterations", "1000", *TINY_FLAGS, "--out", str(tmp_path)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    for line in proc.stdout:
        if line.startswith("iter 10/"):
            break
    proc.send_signal(signal.SIGINT)
    out = proc.communicate(timeout=120)[0]
    assert proc.returncode == 130, out
    assert out.count("interrupted") == 1 and "Traceback" not in out
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["iteration"] >= 9


def _start_recipe_with_import_hook(tmp_path, hook: str) -> subprocess.CompletedProcess:
    """``recipes/ppo_glad.py --out tmp_path/run`` in a fresh interpreter after ``hook`` (source run first,
    with ``os``, ``signal``, ``sys`` and ``time`` imported: e.g. an import finder that interrupts)."""
    code = ("import os, runpy, signal, sys, time\n" + hook
            + f"sys.argv = ['ppo_glad.py', '--out', {str(tmp_path / 'run')!r}]\n"
            + f"runpy.run_path({str(RECIPE)!r}, run_name='__main__')\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_ctrl_c_while_the_recipe_imports_is_one_line(tmp_path):
    """Ctrl-C lands while the recipe's modules import: one line, exit status 130, nothing written."""
    proc = _start_recipe_with_import_hook(tmp_path, "class Interrupt:\n"
                                                    "    def find_spec(self, name, path=None, target=None):\n"
                                                    "        if name == 'glad_rl.modules':\n"
                                                    "            raise KeyboardInterrupt\n"
                                                    "sys.meta_path.insert(0, Interrupt())\n")
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == "ppo_glad.py: interrupted while starting: nothing saved\n" and proc.stdout == ""
    assert list(tmp_path.iterdir()) == []


def test_explained_variance_of_the_critic_by_hand(tmp_path):
    """1 - Var(target - value) / Var(target) over the rollout's GAE targets and the critic's values."""
    trainer = build_trainer(tiny_cfg(tmp_path))
    batch = TensorDict({"value_target": torch.tensor([[1.0], [2.0], [3.0], [4.0]]),
                        "state_value": torch.tensor([[1.5], [1.5], [3.5], [3.5]])}, batch_size=[4])
    # residuals -0.5, 0.5, -0.5, 0.5: unbiased variance 1/3; targets' 5/3
    assert trainer._explained_variance(batch) == pytest.approx(1.0 - (1 / 3) / (5 / 3))
    batch.set("state_value", batch.get("value_target").clone())
    assert trainer._explained_variance(batch) == pytest.approx(1.0)
    trainer.env.close()


def test_ctrl_c_that_an_import_turns_into_an_import_error_is_one_line(tmp_path):
    """MuJoCo's start-up turns a Ctrl-C that lands in it into ``ImportError: initialization failed``: still
    one line, exit status 130, nothing left in --out."""
    proc = _start_recipe_with_import_hook(tmp_path, "class MujocoLikeInit:\n"
                                                    "    def find_spec(self, name, path=None, target=None):\n"
                                                    "        if name == 'torchrl':\n"
                                                    "            try:\n"
                                                    "                os.kill(os.getpid(), signal.SIGINT)\n"
                                                    "                time.sleep(5)\n"
                                                    "            except KeyboardInterrupt:\n"
                                                    "                raise ImportError('initialization "
                                                    "failed') from None\n"
                                                    "sys.meta_path.insert(0, MujocoLikeInit())\n")
    assert proc.returncode == 130, proc.stderr
    assert proc.stderr == "ppo_glad.py: interrupted before training started: nothing saved\n"
    assert list(tmp_path.iterdir()) == []
