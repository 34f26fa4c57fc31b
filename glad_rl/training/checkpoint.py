"""PPO checkpoint files: the format and its versions, retention, atomic writes.

What goes into a checkpoint is :meth:`glad_rl.training.PPOTrainer.state_dict`, composed from the state
dicts of the trainer's parts (as torchrl's ``Trainer`` composes its checkpoint): the actor and critic (GLAD's
Gumbel generators travel as their extra state), the normalisers, the optimiser (with the adapted lr), and
the env with its curriculum (their generators and the terrain levels, as extra state: torchrl's pattern, as
in its ``VecNorm``), plus the iteration and the trainer's own random streams. Everything is plain tensors /
dicts / str / ints, so ``torch.load(weights_only=True)`` reads it. This module reads and writes such
dicts and knows nothing of the trainer.

Version 3, the one written:

- ``format``, ``version``, ``encoder``, ``stage``, ``iteration``, ``action_dim``;
- ``config``: the run's :class:`~glad_rl.training.config.TrainConfig` as a plain dict, less its env, and
  beside it ``env_config``: the resolved :class:`~glad_rl.envs.config.EnvConfig` the run trained in
  (``asdict``), which evaluation, rendering and export rebuild exactly
  (``glad_rl.training.checkpoint_env_config``);
- ``actor``, ``critic``, ``actor_norm``, ``critic_norm``, ``optimizer``: state dicts, identical on every
  rank of a data-parallel run;
- ``world_size`` and ``rank_states``, one per rank: ``rng`` (``torch``, the trainer's device's
  ``torch_cuda``, ``minibatch``), ``env`` (the state dicts of the env's layers, outermost first: each
  ``TransformedEnv``'s transform, then the base env) and ``module_extra_state`` (that rank's Gumbel
  generators, by ``"actor." / "critic."`` state-dict key, :func:`extra_states`).

Versions 1 and 2 are read too: :func:`load_checkpoint` upgrades them in memory (``_upgrade_v1``,
``_upgrade_v2``). They hold the stage and the env overrides, not the env, so their env config is re-derived
from today's presets and defaults, with a note saying so.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import re
import sys
from pathlib import Path

import torch
from torch import nn

from glad_rl.envs.config import make_config

CHECKPOINT_FORMAT = "glad_rl.ppo_checkpoint"
CHECKPOINT_VERSION = 3
_V2_KEYS = ("format", "version", "encoder", "stage", "iteration", "action_dim", "config", "actor", "critic",
            "actor_norm", "critic_norm", "optimizer", "world_size", "rank_states")
#: Keys every checkpoint holds, by format version.
REQUIRED_KEYS = {
    1: ("format", "version", "encoder", "stage", "iteration", "action_dim", "config", "actor", "critic",
        "actor_norm", "critic_norm", "optimizer", "rng"),
    2: _V2_KEYS,
    3: (*_V2_KEYS, "env_config"),
}
#: Version-2 env overrides named reward parameters in one flat namespace; each is now a parameter of each
#: term that read it (``rewards.<term>.<param>``).
V2_REWARD_PARAMS = {
    "tracking_sigma": ("track_lin_vel_xy.sigma", "track_lin_vel.sigma"),
    "tracking_sigma_yaw": ("track_ang_vel_z.sigma", "track_ang_vel.sigma"),
    "upright_sigma": ("upright.sigma",),
    "posture_std_standing": ("posture.std_standing",),
    "posture_std_walking": ("posture.std_walking",),
    "posture_std_running": ("posture.std_running",),
    "posture_walk_threshold": ("posture.walk_threshold",),
    "posture_run_threshold": ("posture.run_threshold",),
    "joint_soft_limit_factor": ("joint_limits.soft_limit_factor",),
    "air_time_target_s": ("feet_air_time.target_s",),
    "slip_command_threshold": ("feet_slip.command_threshold",),
    "foot_height_target": ("foot_clearance.target_height", "foot_swing_height.target_height"),
    "foot_command_threshold": ("foot_clearance.command_threshold", "foot_swing_height.command_threshold",
                               "soft_landing.command_threshold"),
    "self_collision_force": ("self_collisions.force_threshold",),
}
#: Files whose re-derived env config has been noted (once per file and process).
_NOTED: set[str] = set()
_ITER_FILE = re.compile(r"iter_(\d{6,})\.pt")


# ---------------------------------------------------------------------------------------------- files
def check_format_tag(obj, fmt: str, versions: tuple[int, ...], path: str | os.PathLike, kind: str,
                     short: str) -> None:
    """ValueError unless ``obj`` is a dict tagged ``format == fmt`` and a ``version`` in ``versions``.

    ``kind`` names the file in "is not a glad_rl {kind}", ``short`` in "has {short} version N".
    """
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        raise ValueError(f"{str(path)!r} is not a glad_rl {kind} (no format tag {fmt!r})")
    if obj.get("version") not in versions:
        readable = " and ".join(filter(None, (", ".join(map(str, versions[:-1])), str(versions[-1]))))
        raise ValueError(f"{str(path)!r} has {short} version {obj.get('version')}, this code reads version "
                         f"{readable}")


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` (see the module docstring) atomically to ``path``, tagged with this version."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state}
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        torch.save(state, tmp)
    except BaseException:  # Ctrl-C mid-write included: no half-written file stays behind
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)  # a crash mid-write never leaves a truncated checkpoint behind
    return path


def checkpoint_dir(out: str | os.PathLike) -> Path:
    """``<out>/checkpoints``: where a run writes its checkpoints."""
    return Path(out) / "checkpoints"


def last_checkpoint_path(out: str | os.PathLike) -> Path:
    """``<out>/checkpoints/last.pt``: the newest checkpoint of the run in ``out``."""
    return checkpoint_dir(out) / "last.pt"


def iteration_checkpoint_name(iteration: int) -> str:
    """``iter_XXXXXX.pt``: the file name of the checkpoint after ``iteration``."""
    return f"iter_{iteration:06d}.pt"


def iteration_of_name(name: str) -> int | None:
    """The iteration in an ``iter_XXXXXX.pt`` file name, None for any other name."""
    m = _ITER_FILE.fullmatch(name)
    return int(m.group(1)) if m else None


def prune_checkpoints(directory: str | os.PathLike, newest: int, keep_last: int,
                      keep_every: int) -> list[Path]:
    """Delete ``iter_XXXXXX.pt`` files of ``directory`` up to iteration ``newest``, except the ``keep_last``
    latest and those whose iteration is a multiple of ``keep_every`` (0: none), and ``*.tmp`` files left by
    writes that were killed. Files after ``newest`` (a later branch of a run resumed from an earlier
    checkpoint) are left alone. Returns the deleted paths."""
    directory = Path(directory)
    found = {}
    for p in directory.glob("iter_*.pt"):
        it = iteration_of_name(p.name)
        if it is not None and it <= newest:
            found[it] = p
    keep = set(sorted(found)[-keep_last:] if keep_last > 0 else ())
    keep |= {i for i in found if keep_every > 0 and i % keep_every == 0}
    removed = [found[i] for i in sorted(found) if i not in keep] + sorted(directory.glob("*.tmp"))
    for p in removed:
        p.unlink(missing_ok=True)
    return removed


def write_run_checkpoint(snapshot: dict, out: str | os.PathLike, keep_last: int, keep_every: int) -> Path:
    """Write ``snapshot`` (a trainer's ``state_dict()``) as ``last.pt`` and ``iter_XXXXXX.pt`` under
    ``<out>/checkpoints``, then drop what :func:`prune_checkpoints` does not keep; returns the second.
    ``last.pt`` goes first, so a write cut short between the two leaves it the newest checkpoint."""
    directory = checkpoint_dir(out)
    save_checkpoint(snapshot, last_checkpoint_path(out))
    path = save_checkpoint(snapshot, directory / iteration_checkpoint_name(snapshot["iteration"]))
    prune_checkpoints(directory, snapshot["iteration"], keep_last, keep_every)
    return path


def load_checkpoint(path: str | os.PathLike, encoder: str | None = None,
                    map_location: str | torch.device = "cpu") -> dict:
    """Load and validate a checkpoint, in the version-3 layout whatever version the file has;
    ``encoder`` (when given) must match the one it was trained with.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a glad_rl PPO checkpoint of a version this code reads, or it holds
            another encoder.
    """
    path = Path(path)
    if path.is_dir():
        inside = last_checkpoint_path(path)
        hint = f" such as {str(inside)!r}" if inside.is_file() else ""
        raise ValueError(f"checkpoint {str(path)!r} is a directory; pass a checkpoint file{hint}")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
        raise ValueError(f"{str(path)!r} is not a glad_rl checkpoint: torch.load cannot read it "
                         f"({_load_failure(path, err)}){_intact_beside(path)}") from None
    check_format_tag(state, CHECKPOINT_FORMAT, tuple(REQUIRED_KEYS), path, "checkpoint", "checkpoint")
    missing = [k for k in REQUIRED_KEYS[state["version"]] if k not in state]
    if missing:
        raise ValueError(f"{str(path)!r} is not a complete glad_rl checkpoint: missing {missing}")
    written = state["version"]
    if written == 1:
        state = _upgrade_v1(state, path)
    if written in (1, 2):
        state = _upgrade_v2(state, path, written)
    if encoder is not None and state["encoder"] != encoder:
        raise ValueError(f"{str(path)!r} holds a {state['encoder']!r} policy, but encoder {encoder!r} was "
                         "requested; pass the matching --encoder")
    return state


def _load_failure(path: Path, err: BaseException) -> str:
    """Why ``torch.load`` failed, in a few words: not torch's advice to retry with ``weights_only=False``
    (which would run whatever code the file holds)."""
    if path.stat().st_size == 0:
        return "the file is empty"
    if isinstance(err, pickle.UnpicklingError):
        return "not a file torch.save wrote, or one holding Python objects besides tensors and containers"
    first = str(err).split(". ")[0].strip()
    return first or type(err).__name__


def _intact_beside(path: Path) -> str:
    """``; the newest readable checkpoint beside it is ...`` for an unreadable ``last.pt`` of a run's
    ``checkpoints/`` (a copy cut short, a full disk), else ``""``."""
    if path.name != "last.pt":
        return ""
    newest_first = sorted(path.parent.glob("iter_*.pt"), key=lambda q: iteration_of_name(q.name) or -1)[::-1]
    for p in newest_first:
        try:
            torch.load(p, map_location="cpu", weights_only=True, mmap=True)
        except (pickle.UnpicklingError, RuntimeError, EOFError, OSError):
            continue
        return f"; the newest readable checkpoint beside it is {str(p)!r}"
    return ""


def _upgrade_v1(state: dict, path: Path) -> dict:
    """A version-1 checkpoint in the version-2 layout.

    Version 1 kept a rank's generator states under ``rng["generators"]`` (``"env"``: the base env's,
    ``"transform0"``: the curriculum's) and its levels under ``curriculum_levels``, with rank 0's copy of
    both at the top level. Files from before data-parallel training have that copy only (no
    ``rank_states``, ``world_size`` or ``module_extra_state``: one rank, whose Gumbel generators are the
    actor's and critic's own) and may hold every CUDA device's state as ``rng["torch_cuda"]`` (one process
    trained on ``cuda:0``, so that one is kept).
    """
    state = dict(state)
    top = {"rng": state.pop("rng"), "curriculum_levels": state.pop("curriculum_levels", None)}
    ranks = state.pop("rank_states", None) or [top]
    own_extra = extra_states(state["actor"], state["critic"])
    try:
        state["rank_states"] = [_upgrade_v1_rank(rank, own_extra) for rank in ranks]
    except (KeyError, TypeError) as err:
        raise ValueError(f"{str(path)!r} is a version-1 checkpoint without the per-rank state this code "
                         f"reads ({type(err).__name__}: {err})") from None
    state["world_size"] = state.get("world_size", len(ranks))
    state["version"] = 2
    return state


def _upgrade_v2(state: dict, path: Path, written: int) -> dict:
    """A version-2 checkpoint (``written`` as version 1 or 2) in the version-3 layout: its env config
    re-derived from its stage and env overrides (reward parameters renamed by :data:`V2_REWARD_PARAMS`)
    against today's presets and defaults, which may differ from those it was trained with; a note on
    stderr says so."""
    state, config = dict(state), dict(state["config"])
    config.pop("stage", None)
    overrides = dict(config.pop("env_overrides", {}))
    preset = overrides.pop("preset", "paper")
    renamed = {}
    for name, value in overrides.items():
        renamed.update({new: value for new in V2_REWARD_PARAMS.get(name, (name,))})
    try:
        env = make_config(int(state["stage"]), preset, **renamed)
    except ValueError as err:
        raise ValueError(f"{str(path)!r}: cannot re-derive the env of this version-{written} checkpoint "
                         f"({err})") from None
    if str(path) not in _NOTED:
        _NOTED.add(str(path))
        print(f"note: {path} is a version-{written} checkpoint without its env config: re-derived from stage "
              f"{state['stage']}, preset {preset!r} and its overrides with today's defaults", file=sys.stderr)
    state.update(config=config, env_config=dataclasses.asdict(env), version=CHECKPOINT_VERSION)
    return state


def _upgrade_v1_rank(rank: dict, own_extra: dict) -> dict:
    rng = dict(rank["rng"])
    generators = dict(rng.pop("generators"))
    if isinstance(rng.get("torch_cuda"), list | tuple):
        rng["torch_cuda"] = rng["torch_cuda"][0]
    if rank["curriculum_levels"] is None:
        raise KeyError("curriculum_levels")
    base = {"_extra_state": {"generator": generators.pop("env"), "levels": rank["curriculum_levels"]}}
    transforms = []
    if "transform0" in generators:  # the curriculum of the one TransformedEnv the trainer built
        transforms.append({"_extra_state": {"generator": generators.pop("transform0")}})
    if generators:
        raise KeyError(f"generators {sorted(generators)} of no known env layer")
    return {"rng": rng, "env": [*transforms, base],
            "module_extra_state": rank.get("module_extra_state", own_extra)}


def extra_states(actor: nn.Module | dict, critic: nn.Module | dict) -> dict:
    """The non-tensor state of the actor and critic (modules or their state dicts) by ``"actor." /
    "critic."`` state-dict key: GLAD's Gumbel generators (per device), which are per rank, not
    replicated."""
    out = {}
    for prefix, sd in (("actor", actor), ("critic", critic)):
        sd = sd.state_dict() if isinstance(sd, nn.Module) else sd
        out.update({f"{prefix}.{k}": v for k, v in sd.items() if k.endswith("_extra_state")})
    return out
