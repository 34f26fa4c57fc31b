"""PPO checkpoints: plain tensors / dicts / str / ints, loadable with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import os
import pickle
from pathlib import Path

import torch

CHECKPOINT_FORMAT = "glad_rl.ppo_checkpoint"
CHECKPOINT_VERSION = 1
REQUIRED_KEYS = ("format", "version", "encoder", "stage", "iteration", "action_dim", "config", "actor",
                 "critic", "actor_norm", "critic_norm", "optimizer", "rng")


def check_format_tag(obj, fmt: str, version: int, path: str | os.PathLike, kind: str, short: str) -> None:
    """ValueError unless ``obj`` is a dict tagged ``format == fmt`` and ``version == version``.

    ``kind`` names the file in "is not a glad_rl {kind}", ``short`` in "has {short} version N".
    """
    if not isinstance(obj, dict) or obj.get("format") != fmt:
        raise ValueError(f"{str(path)!r} is not a glad_rl {kind} (no format tag {fmt!r})")
    if obj.get("version") != version:
        raise ValueError(f"{str(path)!r} has {short} version {obj.get('version')}, this code reads version "
                         f"{version}")


def save_checkpoint(state: dict, path: str | os.PathLike) -> Path:
    """Write ``state`` (see :meth:`glad_rl.training.PPOTrainer.state_dict`) atomically to ``path``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, **state}
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a truncated checkpoint behind
    return path


def load_checkpoint(path: str | os.PathLike, encoder: str | None = None,
                    map_location: str | torch.device = "cpu") -> dict:
    """Load and validate a checkpoint; ``encoder`` (when given) must match the one it was trained with.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a glad_rl PPO checkpoint, or it holds another encoder.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
        raise ValueError(f"{str(path)!r} is not a glad_rl checkpoint (torch.load failed: {err})") from err
    check_format_tag(state, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, path, "checkpoint", "checkpoint")
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise ValueError(f"{str(path)!r} is not a complete glad_rl checkpoint: missing {missing}")
    if encoder is not None and state["encoder"] != encoder:
        raise ValueError(f"{str(path)!r} holds a {state['encoder']!r} policy, but encoder {encoder!r} was "
                         "requested; pass the matching --encoder")
    return state
