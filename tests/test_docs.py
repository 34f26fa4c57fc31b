"""The docs say what the code does: signatures with their defaults, files that exist, the keys a reader
needs. (Their code blocks run in tests/test_api_docs.py.)"""

from __future__ import annotations

import ast
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Where a name written in docs/API.md is looked up.
NAMESPACES = ("glad_rl.modules", "glad_rl.envs", "glad_rl.envs.config", "glad_rl.training",
              "glad_rl.collectors", "glad_rl.eval", "glad_rl.deploy")
#: The docs a reader meets first, and the text of the commands (their docstrings are their --help).
READER_FACING = ["README.md", "docs/USAGE.md", "docs/API.md", *sorted(str(p.relative_to(ROOT)) for p in (
    *ROOT.glob("recipes/*.py"), *ROOT.glob("glad_rl/commands/*.py")))]


def _resolve(name: str):
    if name.startswith("glad_rl."):
        module, _, attr = name.rpartition(".")
        return getattr(importlib.import_module(module), attr, None)
    for namespace in NAMESPACES:
        found = getattr(importlib.import_module(namespace), name, None)
        if callable(found):
            return found
    return None


def _split(params: str) -> list[str]:
    """Top-level comma-separated parameters of a written signature."""
    out, depth, token = [], 0, ""
    for ch in params:
        depth += ch in "([{" and 1 or (-1 if ch in ")]}" else 0)
        if ch == "," and depth == 0:
            out.append(token.strip())
            token = ""
        else:
            token += ch
    return [t for t in (*out, token.strip()) if t]


def _written_signatures():
    text = (ROOT / "docs" / "API.md").read_text()
    for match in re.finditer(r"`((?:glad_rl\.[\w.]+\.)?[A-Za-z_]\w*)\(([^`]*?)\)`", text, flags=re.S):
        func = _resolve(match.group(1))
        if func is not None:
            yield match.group(1), func, _split(" ".join(match.group(2).split()))


def test_api_signatures_show_the_codes_defaults():
    """Every parameter docs/API.md writes exists, and one with a default is written with that default."""
    checked = 0
    for name, func, params in _written_signatures():
        real = inspect.signature(func).parameters
        takes_kwargs = any(p.kind in (p.VAR_KEYWORD, p.VAR_POSITIONAL) for p in real.values())
        for token in params:
            key, eq, value = token.partition("=")
            if not key.isidentifier():
                continue  # "*", "**kwargs", or prose such as "stage or 1"
            assert key in real or takes_kwargs, f"{name}: no parameter {key!r}"
            if key not in real or real[key].default is inspect.Parameter.empty:
                continue
            assert eq, f"{name}({key}) is written without its default {real[key].default!r}"
            try:
                written = ast.literal_eval(value)
            except (ValueError, SyntaxError):
                continue
            assert written == real[key].default, f"{name}({token}): the code has {real[key].default!r}"
            checked += 1
    assert checked >= 20  # make_actor_critic, make_env, terrain_encoder_module, load_policy, ...


@pytest.mark.parametrize("doc", READER_FACING)
def test_the_files_a_reader_is_shown_exist(doc):
    """A shipped checkpoint named in a doc or a command's help exists, and so does every picture linked."""
    text = (ROOT / doc).read_text()
    for name in re.findall(r"(?<![\w/.-])checkpoints/[\w-]+\.pt", text):
        assert (ROOT / name).is_file(), f"{doc} names {name}, which is not shipped"
    for link in re.findall(r"!\[[^]]*\]\(([^)]+)\)", text):
        assert (ROOT / Path(doc).parent / link).is_file(), f"{doc} shows {link}, which does not exist"


def test_the_readme_names_the_keys_the_modules_read():
    from glad_rl.modules import make_actor_critic

    readme = (ROOT / "README.md").read_text()
    read = ("proprio_key", "map_key", "critic_proprio_key", "critic_map_key", "action_key", "value_key")
    keys = {k: p.default for k, p in inspect.signature(make_actor_critic).parameters.items() if k in read}
    assert len(keys) == len(read)
    for key in keys.values():
        assert f"`{key}`" in readme, key
