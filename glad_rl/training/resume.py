"""Resuming a run: which flags may change, which directory it continues, and no silent rewind.

Imports without torch (the command line's ``--help`` reads :data:`RESUME_FLAGS`).

A resumed run continues the run its checkpoint belongs to (the folder above its ``checkpoints/``); a
checkpoint that belongs to no run (a shipped one) starts a new run, in ``runs/<its name>``. A
checkpoint older than the run's newest would overwrite the run's later history: that is refused unless
asked for (``--rewind``), and then the later checkpoints are moved aside, never deleted, and the CSV log
rows past the resumed iteration are dropped, so each curve stays one line.
"""

from __future__ import annotations

import csv
import io
import os
from pathlib import Path

from glad_rl.cli import plural

#: TrainConfig fields that may differ from the checkpoint's config when resuming (they do not change the
#: numbers); --compile-math (an env option, a speed knob) may change too.
RESUME_OVERRIDES = ("iterations", "out", "checkpoint_every", "keep_last", "keep_every", "logger")
#: The flags a resume may change, as --help, the errors and the README list them.
RESUME_FLAGS = (*("--" + name.replace("_", "-") for name in RESUME_OVERRIDES), "--compile-math")


def run_of_checkpoint(path: str | os.PathLike) -> str | None:
    """The run directory a checkpoint belongs to: the folder above its ``checkpoints/`` when that folder is
    a run (:func:`.run_dir.is_run`); None for a checkpoint that is part of no run (a shipped one)."""
    from glad_rl.training.run_dir import is_run

    p = Path(path)
    if p.resolve().parent.name != "checkpoints":
        return None
    run = p.parent.parent if p.parent.name == "checkpoints" else p.resolve().parent.parent
    return str(run) if is_run(run) else None


def new_run_of(path: str | os.PathLike, runs: str = "runs") -> str:
    """Where a checkpoint that is part of no run resumes as a new run: ``runs/<its stem>``, or the first
    of ``runs/<stem>_2``, ``_3``, ... that does not exist."""
    return str(_free_folder(Path(runs) / Path(path).stem))


def checkpoint_iteration(path: str | os.PathLike) -> int:
    """The iteration a checkpoint file was saved after (read without loading its tensors)."""
    import torch

    return int(torch.load(path, map_location="cpu", weights_only=True, mmap=True)["iteration"])


def checkpoints_after(run: str | os.PathLike, iteration: int) -> dict[Path, int]:
    """The checkpoints of ``run`` saved after ``iteration``, with their iterations."""
    from glad_rl.training.checkpoint import checkpoint_dir, iteration_of_name, last_checkpoint_path

    directory = checkpoint_dir(run)
    later = {p: it for p in directory.glob("iter_*.pt") if (it := iteration_of_name(p.name)) is not None
             and it > iteration}
    last = last_checkpoint_path(run)
    if last.is_file() and (it := checkpoint_iteration(last)) > iteration:
        later[last] = it
    return later


def rewind_to(run: str | os.PathLike, resume: str, iteration: int, allowed: bool) -> str | None:
    """Let ``run`` continue from ``resume``, its checkpoint after ``iteration``.

    Checkpoints saved after ``iteration`` refuse it (ValueError naming both iterations) unless
    ``allowed``; then they go to ``checkpoints/rewound_to_<iteration>/``. Either way, CSV log rows past
    ``iteration`` (a run killed between checkpoints logs them too) are dropped. Returns what was done, in
    words, or None where nothing was.
    """
    run = Path(run)
    later = checkpoints_after(run, iteration)
    if later and not allowed:
        newest = max(later, key=lambda p: (later[p], p.name == "last.pt"))
        raise ValueError(f"--resume {resume} is at iteration {iteration}, but the run in {run} is at "
                         f"iteration {later[newest]} ({newest}); resuming it would rewind the run: pass "
                         f"--rewind to move the later checkpoints aside and drop their log rows, or resume "
                         f"{newest}")
    said = []
    if later:
        aside = _free_folder(run / "checkpoints" / f"rewound_to_{iteration:06d}")
        aside.mkdir()
        for p in later:
            os.replace(p, aside / p.name)
        said.append(f"moved {', '.join(sorted(p.name for p in later))} to {aside}")
    dropped = drop_log_rows_after(run, iteration)
    if dropped:
        said.append(f"dropped {plural(dropped, 'log row')} past iteration {iteration}")
    return "; ".join(said) or None


def drop_log_rows_after(run: str | os.PathLike, iteration: int) -> int:
    """Remove the rows of ``run``'s CSV scalars (``logs/scalars/**/*.csv``) logged after ``iteration``;
    returns how many."""
    dropped = 0
    for path in sorted((Path(run) / "logs" / "scalars").rglob("*.csv")):
        rows = list(csv.reader(path.open(newline="")))
        kept = [r for r in rows if not _logged_after(r, iteration)]
        if len(kept) < len(rows):
            dropped += len(rows) - len(kept)
            text = io.StringIO()
            csv.writer(text, lineterminator="\n").writerows(kept)
            tmp = path.with_suffix(".csv.tmp")
            tmp.write_text(text.getvalue())
            os.replace(tmp, path)
    return dropped


def _logged_after(row: list[str], iteration: int) -> bool:
    try:
        return float(row[0]) > iteration
    except (ValueError, IndexError):  # the header row, or an empty one
        return False


def _free_folder(path: Path) -> Path:
    """``path``, or ``path_2``, ``path_3``, ... : the first that does not exist."""
    n, free = 1, path
    while free.exists():
        n += 1
        free = path.with_name(f"{path.name}_{n}")
    return free
