"""recipes/ship_checkpoint.py: a stripped checkpoint that still loads everywhere, and its provenance."""

from __future__ import annotations

import json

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
    assert pieces == [(0, 2, "first")]
    assert meta["env_steps"] == 2 * 2 * 4 and meta["pieces"][0]["wall_time_s"] > 0
    assert set(meta["pieces"][0]["last"]) == {"lin_vel_error", "episode_length", "fall_rate"}
    assert load_checkpoint(wip / "tiny.pt")["optimizer"]["state"]  # resumable: Adam's moments kept
    rows = (wip / "tiny_curves.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,lin_vel_error") and [r.split(",")[0] for r in rows[1:]] == ["1", "2"]
    assert plot.is_file()
    # The same checkpoint again is no progress: refused, the chain unchanged.
    assert recipe.main([*args, "--piece", str(piece), "--command", "again"]) == 2
    assert len(json.loads((wip / "tiny.json").read_text())["pieces"]) == 1
