"""docs/API.md and the README stay true: their python blocks run, their command lines parse."""

import importlib
import importlib.util
import re
import shlex
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow  # trains one tiny iteration and runs one tiny course evaluation


def _blocks(path: Path, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", path.read_text(), flags=re.S | re.M)


def test_api_doc_python_blocks_run_in_order(tmp_path, monkeypatch, one_torch_thread):
    blocks = _blocks(ROOT / "docs" / "API.md", "python")
    assert len(blocks) >= 12
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    for i, code in enumerate(blocks):
        exec(compile(code, f"docs/API.md python block {i}", "exec"), namespace)


def test_readme_python_blocks_run(tmp_path, monkeypatch, one_torch_thread):
    monkeypatch.chdir(tmp_path)
    blocks = _blocks(ROOT / "README.md", "python")
    assert len(blocks) >= 2
    for i, code in enumerate(blocks):
        exec(compile(code, f"README.md python block {i}", "exec"), {})


def _parser_of(script: str):
    if script.startswith("recipes/"):
        return importlib.import_module(script[:-3].replace("/", ".")).parse_args
    spec = importlib.util.spec_from_file_location("example", ROOT / script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.parse_args


def test_api_doc_command_lines_parse():
    lines = [line for block in _blocks(ROOT / "docs" / "API.md", "bash") for line in block.splitlines()]
    assert lines
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "python", line
        _parser_of(words[1])(words[2:])  # argparse exits (SystemExit) on an unknown or malformed flag
