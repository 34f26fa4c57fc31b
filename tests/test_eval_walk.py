"""The locomotion-quality check on scripted policies whose answers are known, and its recipe."""

from __future__ import annotations

import json
import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from glad_rl.envs import make_env
from glad_rl.eval import walk
from glad_rl.eval.walk import (
    JOINT_SPEED_BOUND,
    WALK_METRICS,
    WalkCheckConfig,
    run_walk,
    walk_check,
    walk_markdown,
    write_walk_results,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def zero_policy():
    """Holds the stand pose (zero action offsets)."""
    return TensorDictModule(lambda proprio: torch.zeros(proprio.shape[0], 29), in_keys=["proprio"],
                            out_keys=["action"])


def stand_env(vx, n=3, **kw):
    # 30 Hz PD gains hold the nominal pose passively (glad_rl.envs.robots.g1), so a zero action stands.
    return make_env(num_envs=n, terrain="flat", seed=0, fixed_command=(vx, 0.0, 0.0), episode_length_s=3.0,
                    pd_natural_freq_hz=30.0, **kw)


def test_a_standing_robot_neither_walks_nor_falls():
    cfg = WalkCheckConfig(commands=(1.0,), num_robots=3, duration_s=1.5, settle_s=0.5)
    r = run_walk(zero_policy(), stand_env(1.0), 1.0, cfg)
    m = r.metrics
    assert set(m) == set(WALK_METRICS)
    assert r.fallen == 0 and m["fall_rate"] == 0.0
    assert abs(m["forward_speed"]) < 0.05 and m["distance"] < 0.05
    assert m["tracking_error"] == pytest.approx(1.0, abs=0.05)  # it was asked for 1 m/s and stood
    assert m["yaw_drift"] < 0.1 and m["stance_slip"] < 0.05
    assert m["fast_joint_steps"] == 0.0


def test_the_fast_joint_bound_is_the_bridges():
    from glad_rl.deploy.g1_safety import SafetyConfig

    assert JOINT_SPEED_BOUND == SafetyConfig().max_joint_vel == 10.0


def test_a_robot_that_cannot_hold_itself_up_falls(tmp_path):
    """At the 10 Hz training gains the PD alone folds within about a second (glad_rl.envs.robots.g1).
    With every robot down there is no speed to report: NaN, '-' in the table, null in walk.json."""
    env = make_env(num_envs=2, terrain="flat", seed=0, fixed_command=(0.5, 0.0, 0.0), episode_length_s=4.0)
    r = run_walk(zero_policy(), env, 0.5, WalkCheckConfig(num_robots=2, duration_s=3.0, settle_s=0.2))
    assert r.fallen == 2 and r.standing == 0 and r.metrics["fall_rate"] == 1.0
    gait = [k for k in WALK_METRICS if k not in ("fall_rate", "distance")]
    assert all(math.isnan(r.metrics[k]) for k in gait) and r.metrics["distance"] > 0
    row = walk_markdown([r]).splitlines()[2].split(" | ")
    assert row[1] == "0/2" and row[2] == "-"  # stayed up, forward_speed
    text = write_walk_results([r], tmp_path, {"checkpoint": "scripted"}).read_text()
    saved = json.loads(text, parse_constant=lambda c: pytest.fail(f"walk.json holds a bare {c}"))
    assert saved["results"][0]["metrics"]["forward_speed"] is None
    assert saved["results"][0]["standing"] == 0 and saved["results"][0]["metrics"]["fall_rate"] == 1.0


def test_speeds_are_over_the_robots_that_stayed_up(monkeypatch):
    """Robot 0 holds the stand pose; robot 1 drives every joint to the action clip and falls within a few
    steps. The gait metrics are robot 0's alone, the distance counts robot 1 where it fell; each number is
    recomputed here from the env's own outputs, recorded step by step. The joint-speed bound is lowered to
    0.2 rad/s, so that the standing robot's small motions cross it in some steps and not in others."""
    monkeypatch.setattr(walk, "JOINT_SPEED_BOUND", 0.2)
    env = stand_env(1.0, n=2)
    recorded = []
    step_and_maybe_reset, reset = env.step_and_maybe_reset, env.reset
    monkeypatch.setattr(env, "reset", lambda *a: recorded.append(reset(*a).clone()) or recorded[-1])
    monkeypatch.setattr(env, "step_and_maybe_reset", lambda td: (
        recorded.append(step_and_maybe_reset(td)) or recorded[-1]))

    def policy(td):
        action = torch.zeros(2, 29)
        action[1] = env.cfg.action_clip
        return td.set("action", action)

    r = run_walk(policy, env, 1.0, WalkCheckConfig(num_robots=2, duration_s=0.4, settle_s=0.1))
    spawn, steps = recorded[0]["base_pos_w"][:, :2], [s["next"] for s, _ in recorded[1:]]
    fell_at = next(t for t, nxt in enumerate(steps) if nxt["terminated"][1, 0])
    # robot 1 falls inside the measured window (after step 5): its steps before the fall must not count
    assert not any(nxt["terminated"][0, 0] for nxt in steps) and 5 <= fell_at < 15
    assert (r.robots, r.fallen, r.standing) == (2, 1, 1) and r.metrics["fall_rate"] == 0.5
    measured = steps[5:]  # settle 0.1 s = 5 steps of 0.02 s
    v = torch.stack([nxt["critic_proprio"][0, :2] for nxt in measured])  # robot 0, base frame
    assert r.metrics["forward_speed"] == pytest.approx(float(v[:, 0].mean()), rel=1e-5)
    err = (v - torch.tensor([1.0, 0.0])).norm(dim=-1).mean()
    assert r.metrics["tracking_error"] == pytest.approx(float(err), rel=1e-5)
    # critic proprio: base lin vel 3, ang vel 3, gravity 3, command 3, joint pos 29, then joint vel 29
    dq = torch.stack([nxt["critic_proprio"][0, 41:70] for nxt in measured])
    fast = (dq.abs() > 0.2).any(-1).float().mean()
    assert 0.0 < float(fast) < 1.0
    assert r.metrics["fast_joint_steps"] == pytest.approx(float(fast), rel=1e-6)
    last = torch.stack([steps[-1]["base_pos_w"][0, :2], steps[fell_at]["base_pos_w"][1, :2]])
    assert r.metrics["distance"] == pytest.approx(float((last - spawn).norm(dim=-1).mean()), rel=1e-5)
    assert walk_markdown([r]).splitlines()[2].split(" | ")[1] == "1/2"


def test_the_layout_level_goes_in_through_the_terrain_level_reset_input():
    env = make_env(num_envs=3, terrain=None, seed=0, layout_types=("flat",), num_levels=3, init_level_max=0,
                   layout_tile_size=4.0, layout_resolution=0.1, fixed_command=(0.5, 0.0, 0.0),
                   episode_length_s=1.0, pd_natural_freq_hz=30.0)
    assert env.reset()["terrain_level"].tolist() == [0, 0, 0]
    cfg = WalkCheckConfig(num_robots=3, duration_s=0.1, settle_s=0.0, terrain="layout", level=2)
    run_walk(zero_policy(), env, 0.5, cfg)
    assert env.reset()["terrain_level"].tolist() == [2, 2, 2]  # the env kept the level it was given
    with pytest.raises(ValueError, match="terrain_level must be in \\[0, 3\\)"):
        run_walk(zero_policy(), env, 0.5, WalkCheckConfig(num_robots=3, duration_s=0.1, settle_s=0.0,
                                                          terrain="layout", level=3))


def test_walk_check_runs_every_command_and_writes_a_table(tmp_path):
    cfg = WalkCheckConfig(commands=(0.5, 1.5), num_robots=2, duration_s=0.4, settle_s=0.1)
    results = walk_check(zero_policy(), lambda vx: stand_env(vx, n=2), cfg)
    assert [r.command_vx for r in results] == [0.5, 1.5]
    table = walk_markdown(results)
    assert table.count("\n") == 4 and "tracking_error (m/s)" in table and "| 2/2 |" in table
    path = write_walk_results(results, tmp_path, {"checkpoint": "scripted"})
    saved = json.loads(path.read_text())
    assert saved["meta"]["checkpoint"] == "scripted" and len(saved["results"]) == 2
    assert (tmp_path / "walk.md").read_text() == table


@pytest.mark.parametrize("bad,match", [({"commands": ()}, "commands"), ({"num_robots": 0}, "num_robots"),
                                       ({"settle_s": 10.0}, "settle_s"), ({"terrain": "moon"}, "terrain"),
                                       ({"level": -1}, "level")])
def test_bad_config_raises_naming_the_field(bad, match):
    with pytest.raises(ValueError, match=match):
        WalkCheckConfig(**bad).validate()


def test_recipe_on_a_trained_checkpoint(tmp_path, load_script):
    """The recipe end to end on a 1-iteration checkpoint (its numbers mean nothing; the files must exist)."""
    from glad_rl.envs.config import make_config
    from glad_rl.training import build_trainer, small_demo_config

    cfg = small_demo_config(num_envs=2, iterations=1, out=str(tmp_path / "run"), env=make_config(1, "walk"))
    trainer = build_trainer(cfg)
    trainer.train(progress=False)
    recipe = load_script("recipes/eval_walk.py")
    out = tmp_path / "walk"
    assert recipe.main(["--checkpoint", str(trainer.last_path), "--robots", "2", "--commands", "1.0",
                        "--duration", "0.3", "--settle", "0.1", "--out", str(out)]) == 0
    saved = json.loads((out / "walk.json").read_text())
    assert saved["meta"]["iteration"] == 1 and saved["results"][0]["command_vx"] == 1.0
    assert saved["meta"]["env_overrides"] == {}
    # under a changed env (a robustness check): recorded; an unknown field refused by name
    assert recipe.main(["--checkpoint", str(trainer.last_path), "--robots", "2", "--commands", "1.0",
                        "--duration", "0.3", "--settle", "0.1", "--env", "action_delay_substeps=2",
                        "--out", str(tmp_path / "delayed")]) == 0
    delayed = json.loads((tmp_path / "delayed" / "walk.json").read_text())
    assert delayed["meta"]["env_overrides"] == {"action_delay_substeps": 2}
    assert recipe.main(["--checkpoint", str(trainer.last_path), "--env", "no_such_field=1",
                        "--out", str(tmp_path / "bad")]) == 2
    assert recipe.main(["--checkpoint", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
