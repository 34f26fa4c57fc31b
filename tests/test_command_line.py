"""Every command-line program follows one set of rules: a fast ``--help`` (no torch, no MuJoCo), one error
prefix ``<prog>: error:``, no output overwritten without ``--force``; the installed commands are the
recipes' own functions, listed by ``python -m glad_rl``."""

from __future__ import annotations

import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from glad_rl.commands import command_summary, installed_commands

ROOT = Path(__file__).resolve().parents[1]
RECIPES = sorted(ROOT.glob("recipes/*.py"))
SCRIPTS = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
SHIPPED = ROOT / "checkpoints" / "g1_stand_cpu.pt"
#: What a --help must not import (each costs seconds on a busy machine).
HEAVY = ("torch", "mujoco", "warp", "torchrl", "tensordict", "onnxruntime", "matplotlib", "imageio")

#: One interpreter runs every program's ``--help`` and a bad flag, then ``python -m glad_rl``, and reports
#: per program: the heavy modules its --help imported, its bad-flag stderr, and the help text.
_HARNESS = r"""
import contextlib, importlib, io, json, runpy, sys
heavy, report = HEAVY, {}

def call(kind, target, argv, prog):
    out, err = io.StringIO(), io.StringIO()
    code = None
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            if kind == "recipe":
                sys.argv = [target, *argv]
                runpy.run_path(target, run_name="__main__")
            else:
                module, func = target.split(":")
                code = getattr(importlib.import_module(module), func)(argv, prog=prog)
        except SystemExit as stop:
            code = stop.code
    return code, out.getvalue(), err.getvalue()

for kind, target, prog in PROGRAMS:
    before = {m for m in heavy if m in sys.modules}
    code, text, _ = call(kind, target, ["--help"], prog)
    imported = sorted(m for m in heavy if m in sys.modules and m not in before)
    bad_code, _, bad_err = call(kind, target, ["--no-such-flag"], prog)
    report[prog] = {"help_code": code, "help": text, "imported": imported, "bad_code": bad_code,
                    "bad_err": bad_err}
out = io.StringIO()
with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
    runpy.run_module("glad_rl", run_name="__main__")
report["python -m glad_rl"] = {"listing": out.getvalue(),
                               "imported": sorted(m for m in heavy if m in sys.modules)}
print(json.dumps(report))
"""


@pytest.fixture(scope="module")
def programs() -> dict:
    """The harness's report: recipes by file name, console scripts by their name."""
    progs = [("recipe", str(p), p.name) for p in RECIPES]
    progs += [("script", target, name) for name, target in SCRIPTS.items()]
    code = f"HEAVY = {HEAVY!r}\nPROGRAMS = {progs!r}\n" + _HARNESS
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


def test_every_help_is_fast_and_says_what_it_does(programs):
    """No --help imports torch, MuJoCo, warp, torchrl, onnxruntime or matplotlib (checked in sys.modules
    of a fresh interpreter; the first program to import one is named)."""
    names = [p.name for p in RECIPES] + list(SCRIPTS)
    first_heavy = next(((n, programs[n]["imported"]) for n in names if programs[n]["imported"]), None)
    assert first_heavy is None, f"{first_heavy[0]} --help imported {first_heavy[1]}"
    for name in names:
        assert programs[name]["help_code"] == 0 and f"usage: {name}" in programs[name]["help"], name


def test_every_program_errs_in_one_line_with_its_name_as_prefix(programs):
    for name in [p.name for p in RECIPES] + list(SCRIPTS):
        err = programs[name]["bad_err"]
        assert programs[name]["bad_code"] == 2, (name, err)
        assert err.startswith(f"{name}: error: ") and err.count("\n") == 1, (name, err)


def test_the_console_scripts_are_the_recipes_functions_and_python_m_lists_them(programs):
    """pyproject's [project.scripts] is the one list: each entry is ``glad_rl.commands.<module>:main``,
    each module there has one, its RECIPE exists and calls the same module; ``python -m glad_rl`` lists
    what is installed (a stale install is named)."""
    modules = sorted(p.stem for p in (ROOT / "glad_rl" / "commands").glob("*.py") if p.stem != "__init__")
    assert sorted(t.split(":")[0].rsplit(".", 1)[1] for t in SCRIPTS.values()) == modules
    assert {"glad-train", "glad-eval", "glad-stand-check", "glad-render", "glad-export",
            "glad-rehearse"} <= set(SCRIPTS)
    for name, target in SCRIPTS.items():
        assert target.endswith(":main"), name
        summary, recipe = command_summary(target)
        module = target.split(":")[0].rsplit(".", 1)[1]
        assert summary and f"glad_rl.commands import {module} as command" in (ROOT / recipe).read_text()
    assert installed_commands() == SCRIPTS, "the installed commands are stale: pip install -e ."
    listing = programs["python -m glad_rl"]["listing"]
    for name, target in SCRIPTS.items():
        summary, recipe = command_summary(target)
        assert any(line.split()[:2] == [name, recipe] and line.endswith(summary)
                   for line in listing.splitlines()), (name, listing)
    assert programs["python -m glad_rl"]["imported"] == []


def _refusal(main, argv, capsys) -> str:
    """The one line a refused ``main(argv)`` printed (exit status 2, raised or returned)."""
    try:
        code = main(argv)
    except SystemExit as stop:
        code = stop.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def nothing_runs(forbid):
    """Building an env, exporting or rendering fails the test: a refusal comes before any work."""
    import glad_rl.deploy
    import glad_rl.envs
    from glad_rl.commands import render

    forbid(glad_rl.envs, "make_env", glad_rl.deploy, "export_policy", render, "render")


#: recipe -> (argv with {tmp} for the test folder, outputs made first). Every recipe with --out is here
#: or in NOT_FILES.
OVERWRITE_CASES = {
    "eval_stand.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/stand.json"], ["stand.json"]),
    "export_policy.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/policy.onnx"], ["policy.json"]),
    "eval_walk.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/walk"], ["walk/walk.md"]),
    "eval_glad.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/eval"], ["eval/success.md"]),
    "plot_attention.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/a.png"], ["a.png"]),
    "plot_training.py": (["{tmp}", "--out", "{tmp}/curves.png"], ["curves.png"]),
    "ship_checkpoint.py": (["--checkpoint", str(SHIPPED), "--name", "g1", "--out", "{tmp}"], ["g1.json"]),
    "render_policy.py": (["--checkpoint", str(SHIPPED), "--out", "{tmp}/r"], ["r/.glad_rl_render"]),
}
#: Recipes whose --out is not a file they could overwrite, and the test of what it is.
NOT_FILES = {"ppo_glad.py": "a run directory (tests/test_run_dir.py)"}


@pytest.mark.parametrize("recipe", sorted(OVERWRITE_CASES))
def test_no_recipe_overwrites_an_output_without_force(recipe, load_script, tmp_path, capsys, nothing_runs):
    argv, made = OVERWRITE_CASES[recipe]
    for name in made:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text('{"files": []}')
    before = sorted(tmp_path.rglob("*"))
    err = _refusal(load_script(f"recipes/{recipe}").main, [a.format(tmp=tmp_path) for a in argv], capsys)
    assert err.startswith(f"{recipe}: error: ") and "pass --force to" in err, err
    assert sorted(tmp_path.rglob("*")) == before and all(
        (tmp_path / name).read_text() == '{"files": []}' for name in made)


def test_every_recipe_with_an_out_is_held_to_the_rule(programs):
    for path in RECIPES:
        flags = {line.split()[0] for line in programs[path.name]["help"].splitlines()
                 if line.startswith("  -")}  # the options list, not the description's examples
        if "--out" in flags and path.name not in NOT_FILES:
            assert path.name in OVERWRITE_CASES and "--force" in flags, path.name


@pytest.mark.parametrize("recipe,argv,says", [
    ("eval_walk.py", ["--checkpoint", "{tmp}/none.pt", "--out", "{tmp}/w"], "does not exist"),
    ("export_policy.py", ["--checkpoint", "{tmp}/none.pt", "--out", "{tmp}/p.onnx"], "does not exist"),
    ("rehearse_policy.py", ["--policy", "{tmp}/none.onnx"], "--policy {tmp}/none.onnx: no such file"),
    ("render_policy.py", ["--checkpoint", "{tmp}/none.pt", "--out", "{tmp}/r"], "does not exist"),
    ("ship_checkpoint.py", ["--checkpoint", "{tmp}/none.pt", "--name", "x", "--out", "{tmp}"],
     "does not exist"),
    ("chain_piece.py", ["--name", "x", "--piece", "{tmp}", "--command", "c", "--card", "cpu"], "not found"),
])
def test_a_bad_value_is_one_line_with_the_same_prefix(recipe, argv, says, load_script, tmp_path, capsys):
    err = _refusal(load_script(f"recipes/{recipe}").main, [a.format(tmp=tmp_path) for a in argv], capsys)
    assert err.startswith(f"{recipe}: error: ") and says.format(tmp=tmp_path) in err, err
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_a_name_that_is_not_onnx_and_leaves_nothing(load_script, tmp_path, capsys):
    err = _refusal(load_script("recipes/export_policy.py").main,
                   ["--checkpoint", str(SHIPPED), "--out", str(tmp_path / "policy.onx")], capsys)
    assert "--out must end in .onnx, got" in err and list(tmp_path.iterdir()) == []


def test_compile_math_says_what_it_compiles_before_the_pause(load_script, tmp_path, monkeypatch, capsys):
    import glad_rl.training.build as build
    from glad_rl.training.flags import COMPILE_MATH_NOTE

    def interrupted(*args, **kwargs):  # the env build, where the compile pause begins
        raise KeyboardInterrupt

    monkeypatch.setattr(build, "make_training_env", interrupted)
    argv = ["--compile-math", "--num-envs", "2", "--out", str(tmp_path / "run")]
    assert load_script("recipes/ppo_glad.py").main(argv) == "interrupted"
    assert COMPILE_MATH_NOTE in capsys.readouterr().out.splitlines()
    assert "torch.compile compiles the env's step math" in COMPILE_MATH_NOTE and "minute" in COMPILE_MATH_NOTE
    assert list(tmp_path.iterdir()) == []
