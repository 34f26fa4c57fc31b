"""A run's directory: created and marked as a glad_rl run, locked for the whole run, and cleaned of only
what the run wrote.

A run directory holds the marker file :data:`MARKER` (which also carries the lock and the number of the
process that last held it), ``checkpoints/`` and the logs (``logs/`` or ``tb/``). A folder may be a run's
``--out`` when it does not exist yet, is empty, or is a run: marked, or holding checkpoints (runs written
before the marker existed). Any other folder is refused, so a run never deletes a file it did not write.
The lock is an advisory ``fcntl.flock``: the OS drops it when its process ends, however it ends.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
from pathlib import Path

from glad_rl.outputs import listing
from glad_rl.training.checkpoint import checkpoint_dir, last_checkpoint_path

#: The marker of a glad_rl run directory; the run's lock is held on it.
MARKER = ".glad_rl_run"
#: What the loggers write into a run directory (CSV, TensorBoard).
LOG_DIRS = ("logs", "tb")


def checkpoint_in(out: str | os.PathLike) -> Path | None:
    """A checkpoint of the run in ``out`` (``last.pt``, else its first ``iter_*.pt``), or None."""
    last = last_checkpoint_path(out)
    if last.is_file():
        return last
    return next(iter(sorted(checkpoint_dir(out).glob("iter_*.pt"))), None)


def is_run(out: str | os.PathLike) -> bool:
    """Whether ``out`` is a glad_rl run directory: marked, or holding a checkpoint."""
    return (Path(out) / MARKER).is_file() or checkpoint_in(out) is not None


def check_out(out: str | os.PathLike, resuming_it: bool = False) -> None:
    """ValueError naming ``--out`` unless ``out`` can be this run's directory.

    It must be a directory this process can create and write into, new, empty or a run, and hold no
    checkpoint unless ``resuming_it`` (the run continues its own directory).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out} is a file, not a directory; pass a directory")
    existing = next(p for p in (out.absolute(), *out.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise ValueError(f"--out {out}: {existing} is a file, not a directory; pass another --out")
    try:
        tempfile.TemporaryDirectory(dir=existing, prefix=".ppo_glad_probe_").cleanup()
    except OSError as err:
        raise ValueError(f"--out {out}: cannot write into {existing} ({err.strerror or err})") from None
    written = checkpoint_in(out)
    if written is not None and not resuming_it:
        last = last_checkpoint_path(out)
        hint = f"continue it with --resume {last} --iterations N, or " if last.is_file() else ""
        raise ValueError(f"--out {out} already holds a run ({written}); {hint}pass another --out")
    if out.is_dir() and not is_run(out) and any(out.iterdir()):
        raise ValueError(f"--out {out} is a folder that is not a glad_rl run (it holds {listing(out)}); "
                         "pass a new or empty folder")


class RunDirectory:
    """The run directory ``out``, owned by this process between ``__enter__`` and ``__exit__``.

    Entering creates the folders, marks and locks the directory (ValueError naming the process that holds
    it already) and removes the logs a run that saved no checkpoint left. Leaving without a checkpoint in
    the directory removes what this run wrote (logs, an empty ``checkpoints/``, the marker it wrote, the
    folders it created); leaving releases the lock.
    """

    def __init__(self, out: str | os.PathLike):
        self.out = Path(out)
        self._fd: int | None = None
        self._created: list[Path] = []
        self._wrote_marker = False

    def __enter__(self) -> RunDirectory:
        self._created = [p for p in (self.out, *self.out.parents) if not p.exists()]
        self.out.mkdir(parents=True, exist_ok=True)
        marker = self.out / MARKER
        self._wrote_marker = not marker.exists()
        self._fd = os.open(marker, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:  # the holder owns the marker and the folders: nothing to undo
            holder = _holder(self._fd)
            os.close(self._fd)
            raise ValueError(f"--out {self.out} is in use by another run ({holder}); wait for it to end or "
                             "pass another --out") from None
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, f"glad_rl run directory\npid {os.getpid()}\n".encode(), 0)
        if checkpoint_in(self.out) is None:
            self._remove_logs(say=True)
        return self

    def __exit__(self, *exc) -> None:
        if checkpoint_in(self.out) is None:
            self._discard()
        os.close(self._fd)

    def _remove_logs(self, say: bool) -> None:
        stale = [self.out / sub for sub in LOG_DIRS if (self.out / sub).exists()]
        if stale and say:
            print(f"{self.out} holds no checkpoint: removing the logs an earlier run left there "
                  f"({', '.join(p.name + '/' for p in stale)})", flush=True)
        for p in stale:
            shutil.rmtree(p, ignore_errors=True)

    def _discard(self) -> None:
        """Remove what this run wrote (it saved no checkpoint), still holding the lock."""
        self._remove_logs(say=False)
        with contextlib.suppress(OSError):  # a checkpoints/ whose first write was cut short
            checkpoint_dir(self.out).rmdir()
        if self._wrote_marker:
            (self.out / MARKER).unlink(missing_ok=True)
        for p in self._created:
            try:
                p.rmdir()
            except OSError:  # not empty (something else lives there) or gone
                break


def _holder(fd: int) -> str:
    """``process N`` as the lock holder wrote it into the marker, or ``another process``."""
    with contextlib.suppress(OSError, ValueError):
        for line in os.pread(fd, 256, 0).decode().splitlines():
            if line.startswith("pid "):
                return f"process {int(line.split()[1])}"
    return "another process"
