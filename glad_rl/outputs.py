"""What a command writes: a file is never overwritten unless asked (``--force``); a folder of outputs is
owned by the command that wrote it, and cleaned only of what that command wrote.

Light on purpose (no torch), so a command checks its outputs before anything heavy is imported. The rule,
one for every command-line program: an output file that exists is refused in one line naming it, unless
``--force``; a training run's ``--out`` follows :mod:`glad_rl.training.run_dir`; a folder of frames
(``render_policy.py``) is an :class:`OwnedFolder`.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

__all__ = ["FORCE_HELP", "OwnedFolder", "listing", "refuse_existing"]

#: The ``--force`` flag's help, the same in every command.
FORCE_HELP = "overwrite outputs that exist (without it an existing output is refused)"


def listing(folder: str | os.PathLike, shown: int = 3) -> str:
    """What ``folder`` holds, for an error line: ``"a, b, c and 4 more"``."""
    names = sorted(p.name for p in Path(folder).iterdir())
    return ", ".join(names[:shown]) + (f" and {len(names) - shown} more" if len(names) > shown else "")


def refuse_existing(flag: str, value: str | os.PathLike, paths: Iterable[str | os.PathLike],
                    force: bool) -> None:
    """ValueError naming ``flag value`` and the first of ``paths`` that exists, unless ``force``; a path
    that is a directory is refused even with ``force`` (an output file cannot replace it)."""
    paths = [Path(p) for p in paths]
    for p in paths:
        if p.is_dir():
            raise ValueError(f"{flag} {value}: {p} is a directory, not a file; pass a file name")
    existing = next((p for p in paths if p.exists()), None)
    if existing is not None and not force:
        said = "" if str(existing) == str(value) else f": {existing}"
        raise ValueError(f"{flag} {value}{said} exists; pass --force to overwrite it, or another {flag}")


class OwnedFolder:
    """``path``, the output folder of one kind of command (``kind``, e.g. ``"render"``), owned between
    ``__enter__`` and ``__exit__``.

    The folder may be new, empty, or an earlier output of the same kind: its marker ``.glad_rl_<kind>``
    lists the files that output wrote. An earlier output is refused unless ``force``; with it, exactly
    the files it lists are removed (nothing else in the folder is touched). :meth:`file` names each file
    written, and the marker lists it at once. Leaving on an exception removes what this use wrote, the
    marker and the folders it created, so a command that fails or is interrupted leaves nothing behind.
    """

    def __init__(self, path: str | os.PathLike, kind: str, force: bool = False, flag: str = "--out"):
        self.path, self.kind, self.force, self.flag = Path(path), kind, force, flag
        self.marker = self.path / f".glad_rl_{kind}"
        self._written: list[str] = []
        self._created: list[Path] = []

    def check(self) -> None:
        """ValueError naming the flag unless the folder can be this output's (creates nothing)."""
        where = f"{self.flag} {self.path}"
        if self.path.exists() and not self.path.is_dir():
            raise ValueError(f"{where} is a file, not a directory; pass a directory")
        if not self.path.is_dir() or not any(self.path.iterdir()):
            return
        if not self.marker.is_file():
            raise ValueError(f"{where} is a folder that is not a {self.kind} output (it holds "
                             f"{listing(self.path)}); pass a new or empty folder")
        if not self.force:
            raise ValueError(f"{where} holds an earlier {self.kind} ({len(self._listed())} files); pass "
                             f"--force to replace it, or another {self.flag}")

    def file(self, name: str) -> Path:
        """The path of output file ``name`` inside the folder, listed in the marker before it is written."""
        self._written.append(name)
        self._write_marker()
        return self.path / name

    def __enter__(self) -> OwnedFolder:
        self.check()
        self._created = [p for p in (self.path, *self.path.parents) if not p.exists()]
        self.path.mkdir(parents=True, exist_ok=True)
        for name in self._listed():  # the earlier output (check() let it through: force)
            if Path(name).name == name:  # a name inside the folder, never a path out of it
                (self.path / name).unlink(missing_ok=True)
        self._write_marker()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            return
        for name in self._written:
            (self.path / name).unlink(missing_ok=True)
        self.marker.unlink(missing_ok=True)
        for p in self._created:
            try:
                p.rmdir()
            except OSError:  # not empty (something else lives there) or gone
                break

    def _listed(self) -> list[str]:
        with contextlib.suppress(OSError, ValueError):
            return [str(name) for name in json.loads(self.marker.read_text())["files"]]
        return []

    def _write_marker(self) -> None:
        tmp = self.marker.with_name(self.marker.name + ".tmp")
        tmp.write_text(json.dumps({"kind": self.kind, "files": self._written}) + "\n")
        os.replace(tmp, self.marker)
