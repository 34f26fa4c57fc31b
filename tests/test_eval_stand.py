"""The stand check on scripted policies whose answers are known."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict.nn import TensorDictModule

from glad_rl.envs import make_env
from glad_rl.eval.stand import StandCheckConfig, StandResult, run_stand

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def constant_policy(offset: float = 0.0):
    """Every joint at ``offset`` action units from the stand pose."""
    return TensorDictModule(lambda proprio: torch.full((proprio.shape[0], 29), offset), in_keys=["proprio"],
                            out_keys=["action"])


def zero_command_env(n=3, **kw):
    return make_env(num_envs=n, terrain="flat", seed=0, fixed_command=(0.0, 0.0, 0.0), episode_length_s=3.0,
                    **kw)


def test_a_robot_held_up_by_stiff_gains_passes():
    # 30 Hz PD gains hold the nominal pose passively (glad_rl.envs.robots.g1), so a zero action stands.
    env = zero_command_env(pd_natural_freq_hz=30.0)
    r = run_stand(constant_policy(), env, StandCheckConfig(duration_s=1.5))
    assert (r.robots, r.fallen) == (3, 0) and r.up_fraction == 1.0
    assert 0.7 < r.base_height < 0.8  # the G1's pelvis stands at about 0.755 m
    assert r.drift < 0.05
    assert r.passed


def test_a_robot_at_the_training_gains_falls_and_fails():
    """At the 10 Hz training gains the PD alone folds in about 1.4 s: no robot up, no height to report."""
    r = run_stand(constant_policy(), zero_command_env(n=2), StandCheckConfig(duration_s=2.5))
    assert r.fallen == 2 and r.up_fraction == 0.0
    assert math.isnan(r.base_height) and r.drift > 0
    assert not r.passed
    d = r.to_dict()
    assert d["base_height"] is None and d["passed"] is False and d["thresholds"]["num_robots"] == 16


@pytest.mark.parametrize(("fallen", "height", "drift", "passed"), [
    (1, 0.70, 0.10, True),  # 15/16 = 0.9375 up
    (2, 0.70, 0.10, False),  # 14/16 = 0.875 up: under 90 %
    (0, 0.59, 0.10, False),  # crouched under 0.6 m
    (0, 0.70, 0.51, False),  # wandered over 0.5 m
    (0, 0.60, 0.50, True),  # exactly at both thresholds
])
def test_thresholds(fallen, height, drift, passed):
    assert StandResult(16, fallen, height, drift, StandCheckConfig()).passed is passed


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="num_robots must be >= 1, got 0"):
        StandCheckConfig(num_robots=0).validate()


def test_the_recipe_refuses_bad_input_in_one_line_before_any_work(load_script, tmp_path, capsys):
    recipe = load_script("recipes/eval_stand.py")
    taken = tmp_path / "stand.json"
    taken.write_text("{}")
    missing = tmp_path / "none.pt"
    for argv, message in (
            (["--checkpoint", str(missing)], f"--checkpoint {missing}: no such file"),
            (["--checkpoint", str(taken), "--out", str(taken)],
             f"--out {taken} exists; pass --force to overwrite it, or another --out")):
        with pytest.raises(SystemExit) as exit_info:
            recipe.main(argv)
        assert exit_info.value.code == 2
        assert capsys.readouterr().err == f"eval_stand.py: error: {message}\n"
    assert taken.read_text() == "{}"
