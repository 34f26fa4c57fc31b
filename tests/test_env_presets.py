"""Presets as typed configs: each resolves to exactly the config it gave before it was typed, and every
override name goes through one typed path."""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path

import pytest

from glad_rl.envs.config import (
    ENV_PRESETS,
    EnvConfig,
    make_config,
    override_names,
    with_overrides,
    with_stage,
)
from glad_rl.envs.rewards import RewardTerm
from glad_rl.training.checkpoint import V2_REWARD_PARAMS

#: ``{"<preset>/stage<s>": {dotted field: value}}`` of ``make_config(s, preset)`` as the code gave it when the
#: presets were flat dicts and the reward parameters one flat namespace (commit 6ecf7d0).
SNAPSHOT = Path(__file__).parent / "data" / "env_presets_before_typed_presets.json"


def _flat(obj, prefix: str = "") -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        out.update(_flat(value, f"{prefix}{f.name}.") if dataclasses.is_dataclass(value)
                   else {prefix + f.name: value})
    return out


def _as_today(old: dict) -> dict:
    """The snapshot's fields under today's names: a term's weight ``rewards.<term>`` is
    ``rewards.<term>.weight``, a shared parameter is each of its terms' own (:data:`V2_REWARD_PARAMS`)."""
    terms = {f.name for f in dataclasses.fields(EnvConfig().rewards)}
    out = {}
    for name, value in old.items():
        section, _, field = name.partition(".")
        if section != "rewards":
            out[name] = value
        elif field in terms:
            out[f"{name}.weight"] = value
        else:
            out.update({f"rewards.{path}": value for path in V2_REWARD_PARAMS[field]})
    return out


def _without_off_terms_parameters(flat: dict) -> dict:
    """A parameter of a term whose weight is 0 changes no number; the flat namespace set it for every
    term that shared its name (the walk preset's yaw sigma of the paper's yaw term, say)."""
    off = {k.rsplit(".", 1)[0] for k, v in flat.items() if k.startswith("rewards.") and k.endswith(".weight")
           and v == 0.0}
    return {k: v for k, v in flat.items() if k.rsplit(".", 1)[0] not in off or k.endswith(".weight")}


#: Reward terms added after the snapshot, each off in every preset (so they change no number).
ADDED_TERMS = ("joint_vel_limits",)
#: Other fields added after the snapshot, at the value that changes nothing in every preset.
ADDED_FIELDS = {"sim.action_delay_substeps": 0}


@pytest.mark.parametrize("key", sorted(json.loads(SNAPSHOT.read_text())))
def test_each_preset_resolves_to_the_config_it_gave_as_a_dict(key):
    preset, stage = key.split("/stage")
    now = json.loads(json.dumps(_flat(make_config(int(stage), preset))))  # tuples as JSON lists
    then = _as_today(json.loads(SNAPSHOT.read_text())[key])
    assert all(now[f"rewards.{term}.weight"] == 0.0 for term in ADDED_TERMS)
    assert all(now[name] == value for name, value in ADDED_FIELDS.items())
    now = {k: v for k, v in now.items() if not k.startswith(tuple(f"rewards.{t}." for t in ADDED_TERMS))
           and k not in ADDED_FIELDS}
    assert set(now) == set(then)
    assert _without_off_terms_parameters(now) == _without_off_terms_parameters(then)


def test_a_variant_derives_from_its_base():
    walk, stand = make_config(1, "walk"), make_config(1, "stand")
    assert stand.preset == "stand" and stand.commands.standing_fraction == 1.0
    stand.preset, stand.commands.standing_fraction = walk.preset, walk.commands.standing_fraction
    assert stand == walk
    assert set(ENV_PRESETS) == {"paper", "walk", "stand"}


def test_overrides_reach_every_field_by_path_short_name_or_term_name():
    cfg = make_config(1, "walk", alive=0.5, max_tilt_rad=1.2, **{"foot_clearance.target_height": 0.12,
                                                                  "rewards.posture.std_standing": 0.1})
    assert cfg.rewards.alive.weight == 0.5 and cfg.terminations.max_tilt_rad == 1.2
    assert cfg.rewards.foot_clearance.target_height == 0.12
    assert cfg.rewards.foot_swing_height.target_height == 0.1  # each term owns its parameters
    assert cfg.rewards.posture.std_standing == 0.1
    names = override_names()
    assert names["alive"] == ("rewards", "alive", "weight") and names["nthread"] == ("sim", "nthread")
    assert all(isinstance(getattr(EnvConfig().rewards, p[1]), RewardTerm) for p in names.values()
               if p[0] == "rewards")


@pytest.mark.parametrize(("overrides", "message"), [
    ({"foot_height_target": 0.1}, "unknown env config field 'foot_height_target'"),
    ({"preset": "walk"}, "'preset' is not an override"),
    ({"alive": "much"}, "'rewards.alive.weight' must be float, got 'much'"),
    ({"resample_s": (1.0, 2.0, 3.0)}, "must be float | tuple[float, float]"),
    ({"pushes": 1}, "'randomization.pushes' must be bool"),
])
def test_a_bad_override_is_a_one_line_error_naming_it(overrides, message):
    with pytest.raises(ValueError, match=re.escape(message)) as err:
        with_overrides(make_config(1, "walk"), **overrides)
    assert "\n" not in str(err.value)
    with pytest.raises(ValueError, match="unknown env config field 'tracking_sigma'"):
        make_config(1, "walk", tracking_sigma=0.3)


def test_with_stage_switches_the_randomisation_and_keeps_the_rest():
    cfg = make_config(1, "walk", push_vel_xy=0.3)
    two = with_stage(cfg, 2)
    assert two.stage == 2 and two.randomization.pushes and two.randomization.push_vel_xy == 0.3
    assert two.rewards == cfg.rewards and not cfg.randomization.pushes
    assert with_stage(make_config(2, pushes=False), 2).randomization.pushes is False
    assert math.isclose(two.terminations.max_tilt_rad, math.radians(70))
