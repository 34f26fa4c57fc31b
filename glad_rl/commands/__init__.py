"""The command-line programs: one module per command, each with ``main(argv=None) -> int`` (the exit
status) and ``RECIPE``, the ``recipes/`` script of the clone that calls the same function.

Installed as console scripts: pyproject.toml's ``[project.scripts]`` is the one list of them (a new
command is its module here plus one line there), and ``python -m glad_rl`` lists what is installed.
Every module imports only the standard library and torch-free glad_rl modules at the top, so each
``--help`` is fast; the heavy stack is imported once the arguments are valid.
"""

from __future__ import annotations

import importlib
import re
from importlib.metadata import PackageNotFoundError, distribution

__all__ = ["DISTRIBUTION", "command_summary", "describe", "installed_commands"]

DISTRIBUTION = "glad-rl"
_PACKAGE = __name__ + "."


def installed_commands() -> dict[str, str]:
    """Console script name -> its ``glad_rl.commands.<module>:main``, as the installed distribution
    declares them; empty where glad_rl is not installed (run from a source tree on ``PYTHONPATH``)."""
    try:
        points = distribution(DISTRIBUTION).entry_points
    except PackageNotFoundError:
        return {}
    return {p.name: p.value for p in sorted(points, key=lambda p: p.name)
            if p.group == "console_scripts" and p.value.startswith(_PACKAGE)}


def command_summary(target: str) -> tuple[str, str | None]:
    """``(first docstring line, recipe)`` of the command module ``target`` (``glad_rl.commands.x:main``)."""
    module = importlib.import_module(target.split(":")[0])
    paragraph = " ".join((module.__doc__ or "").strip().split("\n\n")[0].split()).replace("``", "")
    return re.split(r"(?<=[.;?!])\s", paragraph)[0].rstrip(";"), getattr(module, "RECIPE", None)


def describe(doc: str, recipe: str | None, prog: str) -> str:
    """``doc`` (a command's docstring, its examples written as ``python RECIPE ...``) for the program
    ``prog``: the examples read ``prog ...`` when it runs as the installed command."""
    if recipe is None or prog == recipe.rsplit("/", 1)[-1]:
        return doc
    return doc.replace(f"python {recipe}", prog)
