"""recipes/ship_checkpoint.py: a stripped checkpoint that still loads everywhere, and its provenance."""

from __future__ import annotations

import json
import time

import pytest
import torch

from glad_rl.training import PPOConfig, build_trainer, load_checkpoint, load_policy, small_demo_config


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = small_demo_config(num_envs=2, iterations=2, checkpoint_every=2, out=str(out),
                            ppo=PPOConfig(steps_per_env=4, epochs=1, minibatches=1))
    trainer = build_trainer(cfg)
    trainer.train(progress=False)
    trainer.env.close()
    return out, trainer.last_path


def test_shipped_checkpoint_loads_and_says_where_it_came_from(run, tmp_path, load_script):
    out, ckpt = run
    walk = tmp_path / "walk.json"
    walk.write_text(json.dumps({"results": [{"command_vx": 1.0, "metrics": {"tracking_error": 0.1}}]}))
    recipe = load_script("recipes/ship_checkpoint.py")
    assert recipe.main(["--checkpoint", str(ckpt), "--run", str(out), "--name", "tiny", "--card", "cpu",
                        "--command", "python recipes/ppo_glad.py", "--walk", str(walk),
                        "--out", str(tmp_path / "ship")]) == 0
    shipped = tmp_path / "ship" / "tiny.pt"
    state = load_checkpoint(shipped)
    assert state["optimizer"]["state"] == {} and state["iteration"] == 2
    assert shipped.stat().st_size < ckpt.stat().st_size
    original, stripped = load_policy(ckpt), load_policy(shipped)
    for (k, a), (_, b) in zip(original.state_dict().items(), stripped.state_dict().items(), strict=True):
        if torch.is_tensor(a):
            assert torch.equal(a, b), k
    meta = json.loads((tmp_path / "ship" / "tiny.json").read_text())
    assert meta["iterations"] == 2 and meta["env_steps"] == 2 * 2 * 4 and meta["card"] == "cpu"
    assert meta["train_wall_time_s"] > 0 and meta["walk_check"]["results"][0]["command_vx"] == 1.0
    assert meta["commands"] == ["python recipes/ppo_glad.py"]


def test_training_time_counts_each_iteration_once_up_to_the_shipped_one(tmp_path, load_script):
    """A resumed run may log an iteration twice (the last value counts); iterations after the shipped
    checkpoint's are not its training time."""
    recipe = load_script("recipes/ship_checkpoint.py")
    scalars = tmp_path / "logs" / "scalars"
    scalars.mkdir(parents=True)
    (scalars / "iteration_time_s.csv").write_text("iteration,value\n1,2.0\n2,3.0\n2,5.0\n3,7.0\n4,11.0\n")
    assert recipe.logged_sum(tmp_path, "iteration_time_s") == 2.0 + 5.0 + 7.0 + 11.0
    assert recipe.logged_sum(tmp_path, "iteration_time_s", through=3) == 2.0 + 5.0 + 7.0
    assert recipe.logged_sum(tmp_path, "missing") is None


def test_a_non_checkpoint_is_refused(tmp_path, load_script, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a checkpoint")
    recipe = load_script("recipes/ship_checkpoint.py")
    assert recipe.main(["--checkpoint", str(bad), "--name", "x", "--out", str(tmp_path)]) == 2
    assert "not a glad_rl checkpoint" in capsys.readouterr().err


def _piece(tmp_path, run_dir, ckpt, name):
    """What one piece brings back: last.pt and logs.tgz (as recipes/train_on_device.sh writes them)."""
    import shutil
    import tarfile

    piece = tmp_path / name
    piece.mkdir()
    shutil.copyfile(ckpt, piece / "last.pt")
    with tarfile.open(piece / "logs.tgz", "w:gz") as tar:
        tar.add(run_dir / "logs", arcname="logs")
    return piece


def test_chain_pieces_extend_the_provenance_and_the_curves(run, tmp_path, load_script):
    out, ckpt = run
    recipe = load_script("recipes/chain_piece.py")
    wip, plot = tmp_path / "wip", tmp_path / "chain.png"
    args = ["--name", "tiny", "--card", "cpu", "--wip", str(wip), "--plot", str(plot)]
    piece = _piece(tmp_path, out, ckpt, "p1")
    assert recipe.main([*args, "--piece", str(piece), "--command", "first"]) == 0
    meta = json.loads((wip / "tiny.json").read_text())
    pieces = [(p["iteration_from"], p["iteration_to"], p["command"]) for p in meta["pieces"]]
    assert pieces == [(0, 2, "first")] and meta["init_from"] is None  # trained from scratch
    assert meta["env_steps"] == 2 * 2 * 4 and meta["pieces"][0]["wall_time_s"] > 0
    assert meta["pieces"][0]["job_s"] is None  # no train.log brought back
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime((piece / "last.pt").stat().st_mtime))
    assert meta["pieces"][0]["date"] == stamp  # when the piece saved its checkpoint, not when it was folded
    assert set(meta["pieces"][0]["last"]) == {"lin_vel_error", "episode_length", "fall_rate"}
    assert load_checkpoint(wip / "tiny.pt")["optimizer"]["state"]  # resumable: Adam's moments kept
    rows = (wip / "tiny_curves.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,lin_vel_error") and [r.split(",")[0] for r in rows[1:]] == ["1", "2"]
    assert plot.is_file()
    # The job's own seconds, from the last exit line train_on_device.sh wrote (a retry writes two).
    log = tmp_path / "train.log"
    log.write_text("iter 1/2 ...\nppo_glad.py exited with 1 after 31 s\n"
                   "ppo_glad.py exited with 124 after 484 s\n")
    assert recipe.job_seconds(log) == 484.0 and recipe.job_seconds(tmp_path / "absent.log") is None
    log.write_text("iter 1/2 ...\n")
    assert recipe.job_seconds(log) is None
    # The same checkpoint again is no progress: refused, the chain unchanged.
    assert recipe.main([*args, "--piece", str(piece), "--command", "again"]) == 2
    assert len(json.loads((wip / "tiny.json").read_text())["pieces"]) == 1


def test_a_chain_started_with_init_from_names_its_starting_checkpoint(run, tmp_path, load_script):
    out, ckpt = run
    state = torch.load(ckpt, weights_only=False)
    state["config"]["init_from"] = "checkpoints/wip/walk_flat.pt"
    started = tmp_path / "started.pt"
    torch.save(state, started)
    piece = _piece(tmp_path, out, started, "p1")
    wip = tmp_path / "wip"
    recipe = load_script("recipes/chain_piece.py")
    assert recipe.main(["--name", "tuned", "--card", "cpu", "--wip", str(wip),
                        "--plot", str(tmp_path / "c.png"), "--piece", str(piece), "--command", "first"]) == 0
    assert json.loads((wip / "tuned.json").read_text())["init_from"] == "checkpoints/wip/walk_flat.pt"


def _chain_json(path, iterations, env_steps, pieces, init_from=None):
    path.write_text(json.dumps({"name": path.stem, "init_from": init_from, "iterations": iterations,
                                "env_steps": env_steps,
                                "pieces": [{"command": c, "wall_time_s": t} for c, t in pieces]}))
    return str(path)


def test_a_chain_trained_checkpoint_ships_with_its_chains_and_their_totals(run, tmp_path, load_script):
    """Wall time 4 + 6 s of its own chain; totals over both chains: 5 + 2 iterations, 100 + 16 env steps,
    10 + 4 + 6 s."""
    _, ckpt = run  # at iteration 2
    first = _chain_json(tmp_path / "a.json", 5, 100, [("c1", 10.0)])
    second = _chain_json(tmp_path / "b.json", 2, 16, [("c2", 4.0), ("c3", 6.0)], init_from="a.pt")
    recipe = load_script("recipes/ship_checkpoint.py")
    ship = tmp_path / "ship"
    assert recipe.main(["--checkpoint", str(ckpt), "--name", "tuned", "--chain", first, "--chain", second,
                        "--out", str(ship)]) == 0
    meta = json.loads((ship / "tuned.json").read_text())
    assert meta["commands"] == ["c1", "c2", "c3"] and meta["train_wall_time_s"] == 10.0
    assert meta["total"] == {"iterations": 7, "env_steps": 116, "train_wall_time_s": 20.0}
    assert [c["name"] for c in meta["chains"]] == ["a", "b"]


@pytest.mark.parametrize("case, needle", [("wrong_end", "ends at iteration 3, the checkpoint is at 2"),
                                          ("no_init", "trained from scratch, so it does not follow"),
                                          ("not_json", "not a readable chain JSON")])
def test_chains_that_do_not_lead_to_the_checkpoint_are_refused(run, tmp_path, load_script, capsys, case,
                                                                needle):
    _, ckpt = run
    first = _chain_json(tmp_path / "a.json", 5, 100, [("c1", 10.0)])
    longer = _chain_json(tmp_path / "long.json", 3, 8, [("c2", 1.0)], init_from="a.pt")
    chains = {"wrong_end": [first, longer],
              "no_init": [first, _chain_json(tmp_path / "fresh.json", 2, 8, [("c2", 1.0)])],
              "not_json": [str(tmp_path / "missing.json")]}[case]
    recipe = load_script("recipes/ship_checkpoint.py")
    args = ["--checkpoint", str(ckpt), "--name", "x", "--out", str(tmp_path / "ship")]
    assert recipe.main([*args, *(a for c in chains for a in ("--chain", c))]) == 2
    assert needle in capsys.readouterr().err
    assert not (tmp_path / "ship" / "x.pt").exists()


def test_a_refused_ship_with_force_leaves_the_shipped_files_as_they_were(run, tmp_path, load_script):
    _, ckpt = run
    ship = tmp_path / "ship"
    ship.mkdir()
    (ship / "x.pt").write_bytes(b"shipped before")
    recipe = load_script("recipes/ship_checkpoint.py")
    assert recipe.main(["--checkpoint", str(ckpt), "--name", "x", "--out", str(ship), "--force",
                        "--chain", str(tmp_path / "missing.json")]) == 2
    assert (ship / "x.pt").read_bytes() == b"shipped before"
    assert sorted(p.name for p in ship.iterdir()) == ["x.pt"]
