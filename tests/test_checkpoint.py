"""Checkpoint format, validation errors and checkpoint -> policy loading."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.envs.config import MapConfig, make_config
from glad_rl.envs.rewards import FootClearance
from glad_rl.training import (
    PPOConfig,
    build_trainer,
    checkpoint_env_config,
    load_checkpoint,
    load_policy,
    save_checkpoint,
    small_demo_config,
)
from glad_rl.training.checkpoint import iteration_checkpoint_name, prune_checkpoints
from glad_rl.training.flags import config_from_args, parse_args
from glad_rl.training.preflight import check_config
from glad_rl.training.run_dir import MARKER


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("run")
    cfg = small_demo_config(num_envs=2, iterations=1, checkpoint_every=1, out=str(out),
                            ppo=PPOConfig(steps_per_env=4, epochs=1, minibatches=2))
    trainer = build_trainer(cfg)
    trainer.train(progress=False)
    torch.set_num_threads(n)
    return trainer, out / "checkpoints" / "last.pt"


def test_checkpoint_loads_with_weights_only(trained):
    _, path = trained
    state = torch.load(path, weights_only=True)
    assert state["format"] == "glad_rl.ppo_checkpoint" and state["encoder"] == "glad"
    assert state["iteration"] == 1 and state["stage"] == 1
    assert state["config"]["ppo"]["steps_per_env"] == 4
    for key in ("actor", "critic", "actor_norm", "critic_norm", "optimizer", "rank_states"):
        assert state[key], key
    assert state["version"] == 3 and state["world_size"] == 1
    assert state["env_config"]["preset"] == "paper" and "env" not in state["config"]
    (rank,) = state["rank_states"]
    assert set(rank["rng"]) == {"torch", "minibatch"}
    (env,) = rank["env"]  # flat ground: the base env alone, no curriculum transform
    assert set(env["_extra_state"]) == {"generator", "levels", "commands"}


def test_other_encoder_is_rejected(trained):
    _, path = trained
    with pytest.raises(ValueError, match="'glad' policy.*'ame'"):
        load_checkpoint(path, encoder="ame")


def test_non_checkpoint_files_are_rejected(tmp_path):
    text = tmp_path / "notes.pt"
    text.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a glad_rl checkpoint") as err:
        load_checkpoint(text)
    assert "weights_only" not in str(err.value)  # torch's advice to unpickle arbitrary code is not passed on
    random_bytes = tmp_path / "random.pt"
    random_bytes.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(ValueError, match="not a glad_rl checkpoint") as err:
        load_checkpoint(random_bytes)
    assert "weights_only" not in str(err.value)
    empty = tmp_path / "empty.pt"  # what a write killed before its first byte leaves
    empty.touch()
    with pytest.raises(ValueError, match="the file is empty"):
        load_checkpoint(empty)
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    with pytest.raises(ValueError, match="is a directory; pass a checkpoint file$"):
        load_checkpoint(tmp_path / "run")
    save_checkpoint({"encoder": "glad"}, tmp_path / "run" / "checkpoints" / "last.pt")
    with pytest.raises(ValueError, match=r"is a directory; pass a checkpoint file such as .*last\.pt"):
        load_checkpoint(tmp_path / "run")
    other = tmp_path / "weights.pt"
    torch.save({"weight": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match="not a glad_rl checkpoint"):
        load_checkpoint(other)
    incomplete = tmp_path / "incomplete.pt"
    save_checkpoint({"encoder": "glad"}, incomplete)
    with pytest.raises(ValueError, match="missing"):
        load_checkpoint(incomplete)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "absent.pt")


def test_prune_keeps_the_newest_and_the_multiples(tmp_path):
    for i in range(1, 13):
        (tmp_path / iteration_checkpoint_name(i)).write_bytes(b"x")
    (tmp_path / "last.pt").write_bytes(b"x")
    (tmp_path / "iter_000013.pt.tmp").touch()  # a write that was killed
    removed = prune_checkpoints(tmp_path, newest=10, keep_last=2, keep_every=4)
    left = sorted(p.name for p in tmp_path.iterdir())
    # 9, 10 newest; 4, 8 multiples; 11, 12 are after `newest` (another branch of a resumed run): kept
    assert left == ["iter_000004.pt", "iter_000008.pt", "iter_000009.pt", "iter_000010.pt", "iter_000011.pt",
                    "iter_000012.pt", "last.pt"]
    assert len(removed) == 7
    prune_checkpoints(tmp_path, newest=12, keep_last=1, keep_every=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["iter_000012.pt", "last.pt"]


def test_save_leaves_no_temporary_file_when_interrupted(tmp_path, monkeypatch):
    def interrupted_save(obj, f):
        open(f, "wb").write(b"half")
        raise KeyboardInterrupt

    monkeypatch.setattr(torch, "save", interrupted_save)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint({"encoder": "glad"}, tmp_path / "last.pt")
    assert list(tmp_path.iterdir()) == []


def test_load_policy_reproduces_trained_actor(trained):
    trainer, path = trained
    policy = load_policy(path)
    gen = torch.Generator().manual_seed(0)
    obs = TensorDict(proprio=torch.randn(5, 96, generator=gen),
                     height_map=torch.randn(5, 33, 21, 3, generator=gen), batch_size=[5])
    trainer.policy.eval()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        want = trainer.policy(obs.clone())["action"]
        got = policy(obs.clone())["action"]
        again = policy(obs.clone())["action"]
    trainer.policy.train()
    torch.testing.assert_close(got, want)
    assert torch.equal(got, again)  # eval: deterministic, and the normaliser does not move
    assert torch.equal(policy.module[0].stats[0].count, trainer.actor_norm.stats[0].count)


def test_recipe_resume_takes_the_checkpoint_config(trained):
    _, path = trained
    cfg, demo = config_from_args(parse_args(["--resume", str(path), "--iterations", "7"]))
    assert not demo and cfg.resume == str(path) and cfg.iterations == 7
    assert cfg.num_envs == 2 and cfg.ppo.steps_per_env == 4 and cfg.terrain == "flat"
    cfg, _ = config_from_args(parse_args(["--resume", str(path), "--iterations", "7",
                                                        "--compile-math"]))
    assert cfg.env.compile_math is True  # a speed knob: may change on resume
    with pytest.raises(ValueError, match="--num-envs 8 conflicts"):
        config_from_args(parse_args(["--resume", str(path), "--num-envs", "8"]))
    with pytest.raises(ValueError, match="'ame'"):
        config_from_args(parse_args(["--resume", str(path), "--encoder", "ame"]))
    with pytest.raises(ValueError, match="--env cannot be combined with --resume"):
        config_from_args(parse_args(["--resume", str(path), "--iterations", "7", "--env", "alive=1"]))


def test_recipe_refuses_what_it_would_ignore_or_mix(trained, load_script, tmp_path, monkeypatch, capsys):
    recipe = load_script("recipes/ppo_glad.py")
    _, path = trained
    run, other, cwd = path.parent.parent, tmp_path / "other", tmp_path / "cwd"
    (other / "checkpoints").mkdir(parents=True)
    (other / "checkpoints" / "iter_000004.pt").write_bytes(path.read_bytes())
    loose = tmp_path / "loose.pt"  # a checkpoint outside any run's checkpoints/
    loose.write_bytes(path.read_bytes())
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    cases = [
        (["--init-from", str(path), "--encoder", "ame", "--out", "new"],
         f"--init-from: '{path}' holds a 'glad' policy, but encoder 'ame' was requested"),
        (["--resume", str(path), "--init-from", str(path)], "--init-from cannot be combined with --resume"),
        (["--resume", str(path), "--paper-scale"], "--paper-scale cannot be combined with --resume"),
        (["--resume", str(path)], "is at iteration 1, so its --iterations 1 leaves nothing to train"),
        (["--resume", str(path), "--iterations", "1"], "so --iterations 1 leaves nothing to train"),
        (["--resume", str(run)], f"is a directory; pass a checkpoint file such as '{path}'"),
        (["--out", str(run)], f"--out {run} already holds a run ({path}); continue it with "
                              f"--resume {path} --iterations N, or pass another --out"),
        (["--resume", str(path), "--iterations", "3", "--out", str(other)],  # another run's directory
         f"--out {other} already holds a run ({other / 'checkpoints' / 'iter_000004.pt'}); pass another "
         "--out"),
    ]
    for argv, message in cases:
        with pytest.raises(SystemExit) as exit_info:
            recipe.main(argv)
        err = capsys.readouterr().err
        assert exit_info.value.code == 2 and message in err and err.count("\n") == 1, (argv, err)
    assert list(cwd.iterdir()) == []
    # Resuming writes into the run's own directory, wherever it is started from: allowed.
    cfg, _ = config_from_args(parse_args(["--resume", str(path), "--iterations", "3"]))
    assert cfg.out == str(run)
    check_config(cfg)
    # A checkpoint that is part of no run starts a new one, in runs/<its name> unless --out says where.
    assert config_from_args(parse_args(["--resume", str(loose), "--iterations", "3"]))[0].out == "runs/loose"
    # So is a loose checkpoint with --out, and a run whose logs have no checkpoint beside them.
    stale = tmp_path / "stale"
    (stale / "logs" / "scalars").mkdir(parents=True)
    (stale / MARKER).touch()
    for argv in (["--resume", str(loose), "--iterations", "3", "--out", "copy"], ["--out", str(stale)]):
        check_config(config_from_args(parse_args(argv))[0])


def test_resume_from_elsewhere_continues_in_the_checkpoints_run(trained, load_script, tmp_path, monkeypatch,
                                                              capsys, one_torch_thread):
    import shutil

    recipe = load_script("recipes/ppo_glad.py")
    _, path = trained
    run = tmp_path / "copied_run"
    shutil.copytree(path.parent.parent, run)
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    last = run / "checkpoints" / "last.pt"
    assert recipe.main(["--resume", str(last), "--iterations", "2", "--no-progress"]) == "done"
    out = capsys.readouterr().out
    assert f"resumed {last} at iteration 1; training to iteration 2 into {run}" in out
    assert list(cwd.iterdir()) == []  # no second runs/... under the current directory
    assert load_checkpoint(last)["iteration"] == 2 and (run / "checkpoints" / "iter_000002.pt").is_file()
    rows = (run / "logs" / "scalars" / "kl.csv").read_text().splitlines()
    assert rows[0] == "iteration,value" and [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


def test_recipe_rewinds_a_run_only_when_asked(trained, load_script, tmp_path, capsys, one_torch_thread):
    import shutil

    recipe = load_script("recipes/ppo_glad.py")
    _, path = trained
    run = tmp_path / "run"
    shutil.copytree(path.parent.parent, run)
    later = run / "checkpoints" / "iter_000003.pt"  # a later checkpoint of the run (only its name counts)
    shutil.copy(path, later)
    first = run / "checkpoints" / "iter_000001.pt"
    argv = ["--resume", str(first), "--iterations", "2", "--no-progress"]
    with pytest.raises(SystemExit):
        recipe.main(argv)
    err = capsys.readouterr().err
    assert f"--resume {first} is at iteration 1, but the run in {run} is at iteration 3 ({later})" in err
    assert "pass --rewind" in err and err.count("\n") == 1 and later.is_file()
    assert recipe.main([*argv, "--rewind"]) == "done"
    assert f"moved iter_000003.pt to {run / 'checkpoints' / 'rewound_to_000001'}" in capsys.readouterr().out
    assert (run / "checkpoints" / "rewound_to_000001" / "iter_000003.pt").is_file()
    assert load_checkpoint(run / "checkpoints" / "last.pt")["iteration"] == 2
    rows = (run / "logs" / "scalars" / "kl.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["1", "2"]


def test_an_unreadable_last_checkpoint_names_the_newest_readable_one_beside_it(trained, tmp_path):
    _, path = trained
    folder = tmp_path / "checkpoints"
    folder.mkdir()
    (folder / "iter_000001.pt").write_bytes(path.read_bytes())
    (folder / "iter_000002.pt").write_bytes(path.read_bytes()[:1000])  # cut short too
    (folder / "last.pt").write_bytes(path.read_bytes()[:1000])
    with pytest.raises(ValueError) as err:
        load_checkpoint(folder / "last.pt")
    intact = folder / "iter_000001.pt"
    assert str(err.value).endswith(f"; the newest readable checkpoint beside it is '{intact}'")
    assert "beside it" not in _load_error(folder / "iter_000002.pt")


def _load_error(path) -> str:
    with pytest.raises(ValueError) as err:
        load_checkpoint(path)
    return str(err.value)


# ------------------------------------------------------------------------ version 1 (the old layout)
LAYOUT = dict(layout_types=("slopes",), layout_tile_size=4.0, layout_resolution=0.05, init_level_max=1)


def curriculum_cfg(out, iterations=1):
    return small_demo_config(num_envs=2, iterations=iterations, checkpoint_every=1, out=str(out),
                             terrain=None, exact_resume=True, env=make_config(1, **LAYOUT),
                             ppo=PPOConfig(steps_per_env=4, epochs=1, minibatches=2))


def v1_checkpoint(trainer) -> dict:
    """A version-1 checkpoint of ``trainer`` now, built the way the code that wrote version 1 built it:
    the env's and the curriculum's generators read from their private ``_gen``, the base env's levels as
    ``curriculum_levels``, rank 0's copies at the top level."""
    def cpu(sd):
        return {k: v.detach().cpu().clone() if torch.is_tensor(v) else v for k, v in sd.items()}

    env = trainer.env
    rng = {"torch": torch.get_rng_state(), "minibatch": trainer.minibatch_rng.get_state(),
           "generators": {"env": env.base_env._gen.get_state(), "transform0": env.transform._gen.get_state()}}
    levels = env.base_env.levels.detach().cpu().clone()
    extra = {f"{prefix}.{k}": v for prefix, module in (("actor", trainer.actor), ("critic", trainer.critic))
             for k, v in module.state_dict().items() if k.endswith("_extra_state")}
    opt = trainer.optimizer.state_dict()
    config = {k: v for k, v in trainer.cfg.to_dict().items() if k != "env"}
    config.update(stage=trainer.cfg.stage, env_overrides=dict(LAYOUT))  # version 1 held no env
    return {"format": "glad_rl.ppo_checkpoint", "version": 1, "encoder": trainer.cfg.encoder,
            "stage": trainer.cfg.stage, "iteration": trainer.iteration,
            "action_dim": int(env.action_spec.shape[-1]), "config": config,
            "actor": cpu(trainer.actor.state_dict()), "critic": cpu(trainer.critic.state_dict()),
            "actor_norm": cpu(trainer.actor_norm.state_dict()),
            "critic_norm": cpu(trainer.critic_norm.state_dict()),
            "optimizer": {"state": {i: cpu(s) for i, s in opt["state"].items()},
                          "param_groups": opt["param_groups"]},
            "curriculum_levels": levels, "rng": rng, "world_size": 1,
            "rank_states": [{"rng": rng, "curriculum_levels": levels, "module_extra_state": extra}]}


def assert_equal_trees(a, b, where="") -> None:
    if torch.is_tensor(a):
        assert torch.is_tensor(b) and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), (where, sorted(a), sorted(b))
        for k in a:
            assert_equal_trees(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_equal_trees(x, y, f"{where}[{i}]")
    else:
        assert a == b, where


@pytest.mark.slow
def test_version_1_checkpoints_resume_like_version_3(tmp_path, one_torch_thread):
    """A checkpoint in the version-1 layout (also the pre-data-parallel one: no rank_states, every CUDA
    device's RNG state) resumes into exactly the state its version-3 twin resumes into."""

    first = build_trainer(curriculum_cfg(tmp_path / "run"))
    old = {}
    first.train(progress=False, on_iteration=lambda i, m: old.update(v1_checkpoint(first)))
    torch.save(old, tmp_path / "v1.pt")
    oldest = {k: v for k, v in old.items() if k not in ("rank_states", "world_size")}
    oldest["rng"] = {**old["rng"], "torch_cuda": [torch.zeros(16, dtype=torch.uint8)]}
    torch.save(oldest, tmp_path / "v1_one_process.pt")
    v3 = tmp_path / "run" / "checkpoints" / "iter_000001.pt"
    assert torch.load(v3, weights_only=True)["version"] == 3

    resumed, logs = {}, {}
    files = {"v3": v3, "v1": tmp_path / "v1.pt", "v1_one_process": tmp_path / "v1_one_process.pt"}
    for name, path in files.items():
        trainer = build_trainer(curriculum_cfg(tmp_path / name, iterations=2))
        trainer.resume(str(path))
        resumed[name] = {k: v for k, v in trainer.state_dict().items() if k != "config"}
        trainer.train(progress=False, on_iteration=lambda i, m, n=name: logs.setdefault(
            n, [m[k] for k in ("reward_per_step", "kl", "loss_critic", "terrain_level")]))
    assert resumed["v3"]["iteration"] == 1
    for name in ("v1", "v1_one_process"):
        assert_equal_trees(resumed[name], resumed["v3"], name)
        assert logs[name] == logs["v3"], name
    state = load_checkpoint(tmp_path / "v1.pt")
    assert state["version"] == 3 and "rng" not in state and "curriculum_levels" not in state
    assert checkpoint_env_config(state) == make_config(1, **LAYOUT)


def test_unknown_versions_and_incomplete_version_1_files_are_refused(tmp_path):
    future = tmp_path / "future.pt"
    torch.save({"format": "glad_rl.ppo_checkpoint", "version": 4}, future)
    with pytest.raises(ValueError, match="has checkpoint version 4, this code reads version 1, 2 and 3"):
        load_checkpoint(future)
    old = tmp_path / "old.pt"
    torch.save({"format": "glad_rl.ppo_checkpoint", "version": 1, "encoder": "glad"}, old)
    with pytest.raises(ValueError, match=r"not a complete glad_rl checkpoint: missing \['stage'"):
        load_checkpoint(old)


# ------------------------------------------------------------------------ the trainer's state in and out
def test_checkpoint_module_imports_nothing_of_the_trainer():
    import ast
    from pathlib import Path

    import glad_rl.training.checkpoint as checkpoint

    tree = ast.parse(Path(checkpoint.__file__).read_text())
    imported = [n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    imported += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in imported if m and "trainer" in m], imported


def test_trainer_state_dict_round_trips_in_memory(trained, tmp_path, one_torch_thread):
    trainer, path = trained
    state = trainer.state_dict()
    assert_equal_trees({k: v for k, v in state.items() if k != "rank_states"},
                       {k: v for k, v in load_checkpoint(path).items()
                        if k not in ("rank_states", "format", "version")})
    cfg = small_demo_config(num_envs=2, iterations=3, out=str(tmp_path / "b"),
                            ppo=PPOConfig(steps_per_env=4, epochs=1, minibatches=2))
    other = build_trainer(cfg)
    other.load_state_dict(state, mode="init")
    assert other.iteration == 0 and not other.optimizer.state_dict()["state"]
    assert all(torch.equal(v, state["actor"][k]) for k, v in other.actor.state_dict().items()
               if torch.is_tensor(v))
    other.load_state_dict(state)  # mode="resume" is the default
    assert other.iteration == 1
    again = other.state_dict()
    # The env's generator has moved on: a resumed run starts fresh episodes.
    assert_equal_trees({k: v for k, v in again.items() if k not in ("config", "rank_states")},
                       {k: v for k, v in state.items() if k not in ("config", "rank_states")})
    (mine,), (saved,) = again["rank_states"], state["rank_states"]
    assert_equal_trees(mine["rng"]["minibatch"], saved["rng"]["minibatch"])
    assert_equal_trees(mine["module_extra_state"], saved["module_extra_state"])
    assert_equal_trees(mine["env"][0]["_extra_state"]["levels"], saved["env"][0]["_extra_state"]["levels"])
    with pytest.raises(ValueError, match="mode must be 'resume' or 'init', got 'warm'"):
        other.load_state_dict(state, mode="warm")
    with pytest.raises(ValueError, match="holds a 'ame' policy, this trainer's encoder is 'glad'"):
        other.load_state_dict({**state, "encoder": "ame"})


# ------------------------------------------------------------------------ the env a checkpoint holds
def _change_default(monkeypatch, cls, name: str, value) -> None:
    """Give the dataclass ``cls``'s field ``name`` another default, as an edit of the code would."""
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    defaults = list(cls.__init__.__defaults__)
    defaults[names.index(name) - (len(names) - len(defaults))] = value
    monkeypatch.setattr(cls.__init__, "__defaults__", tuple(defaults))


def test_a_checkpoint_keeps_its_env_when_the_defaults_change(tmp_path, monkeypatch, one_torch_thread):
    cfg = small_demo_config(num_envs=1, out=str(tmp_path / "walk"), env=make_config(1, "walk"))
    trainer = build_trainer(cfg)
    trainer.env.close()
    path = trainer.save()
    _change_default(monkeypatch, FootClearance, "target_height", 0.2)
    _change_default(monkeypatch, MapConfig, "resolution", 0.1)
    today = make_config(1, "walk")
    assert today.rewards.foot_clearance.target_height == 0.2 and today.map.resolution == 0.1  # it bites
    saved = checkpoint_env_config(path)
    assert saved == cfg.env and saved.map.resolution == 0.05
    assert saved.rewards.foot_clearance.target_height == 0.1
    assert checkpoint_env_config(load_checkpoint(path)) == saved
    load_policy(path)


def test_a_version_2_checkpoint_is_re_derived_with_a_note(trained, tmp_path, capsys):
    _, path = trained
    state = load_checkpoint(path)
    config = {**state["config"], "stage": 1,
              "env_overrides": {"preset": "walk", "foot_height_target": 0.12, "alive": 0.5}}
    old = {**{k: v for k, v in state.items() if k not in ("format", "env_config")}, "version": 2,
           "config": config}
    torch.save({"format": "glad_rl.ppo_checkpoint", **old}, tmp_path / "v2.pt")
    env = checkpoint_env_config(tmp_path / "v2.pt")
    assert env == make_config(1, "walk", alive=0.5, **{"foot_clearance.target_height": 0.12,
                                                         "foot_swing_height.target_height": 0.12})
    note = capsys.readouterr().err
    assert note.count("\n") == 1 and "version-2 checkpoint without its env config: re-derived" in note
    load_policy(tmp_path / "v2.pt")
    assert capsys.readouterr().err == ""  # noted once per file
