"""What the command-line recipes share: strict flag types, one-line errors, quiet third-party output.

Light on purpose (no torch), so a recipe's ``--help`` stays fast. Settings that change how other
libraries print are made here for the recipe's own process only; importing :mod:`glad_rl` changes none.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import sys
from typing import NoReturn

__all__ = ["DefaultsHelpFormatter", "OneLineErrorParser", "error", "fail", "importable", "one_line_errors",
           "parse_bool", "parse_field_value", "plural", "quiet_warp"]

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_bool(text: str) -> bool:
    """argparse type for a boolean flag value: true/1/yes/on or false/0/no/off (any case); else an error."""
    word = text.strip().lower()
    if word in _TRUE:
        return True
    if word in _FALSE:
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def parse_field_value(text: str) -> tuple[str, object]:
    """argparse type for ``FIELD=VALUE``: VALUE as JSON (numbers, true/false, null, lists), else a string."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {text!r}")
    try:
        return name, json.loads(value)
    except json.JSONDecodeError:
        return name, value


def three_numbers(text: str) -> tuple[float, float, float] | None:
    """``"a,b,c"`` as three floats (``inf`` and ``nan`` parse), or None (for the caller's own message)."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        return None
    return values if len(values) == 3 else None


def error(prog: str, message: str) -> int:
    """Print ``prog: error: message`` as one line on stderr; returns 2, the exit status of bad input
    (argparse's), for a ``main`` that returns its exit status."""
    print(f"{prog}: error: {message}", file=sys.stderr)
    return 2


def fail(prog: str, message: str) -> NoReturn:
    """:func:`error`, then exit with status 2."""
    sys.exit(error(prog, message))


@contextlib.contextmanager
def one_line_errors(prog: str, *errors: type[Exception]):
    """Inside the block, a ValueError (and any of ``errors``) ends the program through :func:`fail`."""
    try:
        yield
    except (ValueError, *errors) as err:
        fail(prog, str(err))


class OneLineErrorParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line naming the flag (no usage block), exit status 2."""

    def error(self, message: str) -> NoReturn:
        fail(self.prog, f"{message} (see --help)")


class DefaultsHelpFormatter(argparse.RawDescriptionHelpFormatter):
    """``--help`` with ``(default: X)`` after each optional flag that has a default worth saying (not None,
    not False) and whose help does not already speak of its default; the description keeps its layout."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        says = action.default is not None and action.default is not False  # 0 and 0.0 are worth saying
        if (action.option_strings and not action.required and says and action.default is not argparse.SUPPRESS
                and "default" not in text.lower()):
            text += " (default: %(default)s)"
        return text


def importable(name: str) -> bool:
    """Whether the module ``name`` can be imported here (found, without importing it)."""
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):  # ValueError: a module in sys.modules without a spec (or None)
        return False


def plural(count: int, noun: str) -> str:
    """``"1 iteration"``, ``"5 iterations"``."""
    return f"{count} {noun}{'' if count == 1 else 's'}"


def quiet_warp(device: str = "cuda") -> None:
    """Hide warp's start-up banner and its line per loaded kernel module (about 50 a run); warnings stay.

    On a CPU ``device`` also say once that warp compiles its CPU kernels before the first step, and start
    warp without its warning that no CUDA driver is found (it has nothing to tell a CPU run; a start-up
    that fails still raises).
    """
    import warp

    warp.config.quiet = True
    warp.config.log_level = warp.LOG_WARNING
    if device.split(":")[0] == "cpu":
        print("warp on the CPU: its kernels compile before the first step, about a minute unless an earlier "
              "run left them in warp's kernel cache", flush=True)
        with _native_stderr_silenced():
            warp.init()


@contextlib.contextmanager
def _native_stderr_silenced():
    """File descriptor 2 to /dev/null inside the block: what native code prints there is dropped."""
    sys.stderr.flush()
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
