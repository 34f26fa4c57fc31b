"""PPO checkpoints: plain tensors / dicts / str / ints, loadable with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import torch

CHECKPOINT_FORMAT = "glad_rl.ppo_checkpoint"
_ITER_FILE = re.compile(r"iter_(\d{6,})\.pt")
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
    try:
        torch.save(state, tmp)
    except BaseException:  # Ctrl-C mid-write included: no half-written file stays behind
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, path)  # a crash mid-write never leaves a truncated checkpoint behind
    return path


def iteration_checkpoint_name(iteration: int) -> str:
    """``iter_XXXXXX.pt``: the file name of the checkpoint after ``iteration``."""
    return f"iter_{iteration:06d}.pt"


def prune_checkpoints(directory: str | os.PathLike, newest: int, keep_last: int,
                      keep_every: int) -> list[Path]:
    """Delete ``iter_XXXXXX.pt`` files of ``directory`` up to iteration ``newest``, except the ``keep_last``
    latest and those whose iteration is a multiple of ``keep_every`` (0: none), and ``*.tmp`` files left by
    writes that were killed. Files after ``newest`` (a later branch of a run resumed from an earlier
    checkpoint) are left alone. Returns the deleted paths."""
    directory = Path(directory)
    found = {}
    for p in directory.glob("iter_*.pt"):
        m = _ITER_FILE.fullmatch(p.name)
        if m and int(m.group(1)) <= newest:
            found[int(m.group(1))] = p
    keep = set(sorted(found)[-keep_last:] if keep_last > 0 else ())
    keep |= {i for i in found if keep_every > 0 and i % keep_every == 0}
    removed = [found[i] for i in sorted(found) if i not in keep] + sorted(directory.glob("*.tmp"))
    for p in removed:
        p.unlink(missing_ok=True)
    return removed


def load_checkpoint(path: str | os.PathLike, encoder: str | None = None,
                    map_location: str | torch.device = "cpu") -> dict:
    """Load and validate a checkpoint; ``encoder`` (when given) must match the one it was trained with.

    Raises:
        FileNotFoundError: no file at ``path``.
        ValueError: the file is not a glad_rl PPO checkpoint, or it holds another encoder.
    """
    path = Path(path)
    if path.is_dir():
        inside = path / "checkpoints" / "last.pt"
        hint = f" such as {str(inside)!r}" if inside.is_file() else ""
        raise ValueError(f"checkpoint {str(path)!r} is a directory; pass a checkpoint file{hint}")
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r} does not exist")
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, OSError) as err:
        raise ValueError(f"{str(path)!r} is not a glad_rl checkpoint: torch.load cannot read it "
                         f"({_load_failure(path, err)})") from None
    check_format_tag(state, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, path, "checkpoint", "checkpoint")
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise ValueError(f"{str(path)!r} is not a complete glad_rl checkpoint: missing {missing}")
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
