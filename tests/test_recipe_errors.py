"""Every recipe fails early in one line: a bad file, folder or missing package is refused before the work
starts; --help shows the defaults."""

from __future__ import annotations

import contextlib
import io
import sys

import pytest

from glad_rl.commands import evaluate, render
from glad_rl.eval.memory import check_eval_memory, eval_memory_bytes

GIB = 2**30


@pytest.fixture
def garbage(tmp_path):
    path = tmp_path / "random.pt"
    path.write_bytes(bytes(range(256)) * 8)
    return path


def one_line_refusal(main, argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


@pytest.fixture
def no_env_built(forbid):
    """Building an env fails the test: the refusal must come before any."""
    import glad_rl.envs

    forbid(glad_rl.envs, "make_env")


@pytest.mark.parametrize("script", ["recipes/eval_glad.py", "recipes/plot_attention.py"])
def test_a_random_or_missing_checkpoint_is_one_line(script, load_script, garbage, tmp_path, capsys,
                                                    no_env_built):
    main = load_script(script).main
    out = ["--out", str(tmp_path / ("eval" if "eval" in script else "a.png"))]
    err = one_line_refusal(main, ["--checkpoint", str(garbage), *out], capsys)
    assert f"'{garbage}' is not a glad_rl checkpoint" in err
    err = one_line_refusal(main, ["--checkpoint", str(tmp_path / "absent.pt"), *out], capsys)
    assert f"checkpoint '{tmp_path / 'absent.pt'}' does not exist" in err


def test_eval_glad_refuses_an_out_that_is_a_file(load_script, tmp_path, capsys, no_env_built, monkeypatch):
    recipe = load_script("recipes/eval_glad.py")
    monkeypatch.setattr(evaluate, "training_budget", lambda path: {"path": path})  # any checkpoint will do
    (tmp_path / "results").write_text("a file")
    argv = ["--checkpoint", "ckpt.pt", "--out", str(tmp_path / "results")]
    err = one_line_refusal(recipe.main, argv, capsys)
    assert f"--out {tmp_path / 'results'} is a file, not a directory" in err


def test_eval_glad_refuses_what_memory_cannot_hold_and_says_what_fits(load_script, tmp_path, capsys,
                                                                     no_env_built, monkeypatch):
    recipe = load_script("recipes/eval_glad.py")
    monkeypatch.setattr(evaluate, "training_budget", lambda path: {"path": path})
    monkeypatch.setattr(evaluate, "available_memory_bytes", lambda: 12 * GIB)
    err = one_line_refusal(recipe.main, ["--checkpoint", "ckpt.pt", "--out", str(tmp_path / "eval")], capsys)
    assert "--robots 512 with --instances 64 needs about 45.3 GiB of memory on the cpu backend" in err
    assert "its own 88 MiB copy of the MuJoCo model" in err and "but 12.0 GiB is available here" in err
    fits = int(err.split("about ")[-1].split(" robots fit")[0])
    check_eval_memory(fits, 64, 2, "cpu", 12 * GIB)  # what it says fits, fits
    with pytest.raises(ValueError, match=f"--robots {fits + 1} with"):
        check_eval_memory(fits + 1, 64, 2, "cpu", 12 * GIB)
    check_eval_memory(512, 64, 1, "cpu", 12 * GIB)  # no model per robot at stage 1
    check_eval_memory(512, 64, 2, "warp", 12 * GIB)  # nor on warp: one model for all worlds
    assert eval_memory_bytes(32, 8, True) < 3.5 * GIB  # the README's laptop command
    assert list(tmp_path.iterdir()) == []


def test_plot_training_refuses_a_folder_that_is_not_a_run(load_script, tmp_path, capsys):
    (tmp_path / "notes").mkdir()
    err = one_line_refusal(load_script("recipes/plot_training.py").main,
                           [str(tmp_path / "notes"), "--out", str(tmp_path / "c.png")], capsys)
    assert f"is {str(tmp_path / 'notes')!r} a CSV-logged run directory?" in err
    assert not (tmp_path / "c.png").exists()


def test_eval_walk_refuses_an_out_that_is_a_file_before_evaluating(load_script, tmp_path, capsys):
    (tmp_path / "walk").write_text("a file")
    err = one_line_refusal(load_script("recipes/eval_walk.py").main,
                           ["--checkpoint", "absent.pt", "--out", str(tmp_path / "walk")], capsys)
    assert f"--out {tmp_path / 'walk'} is a file, not a directory" in err


def test_render_policy_refuses_a_video_it_cannot_write_before_rendering(load_script, garbage, tmp_path,
                                                                       capsys, monkeypatch, forbid):
    recipe = load_script("recipes/render_policy.py")
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # not installed
    forbid(render, "render")
    argv = ["--checkpoint", str(garbage), "--out", str(tmp_path / "frames")]
    err = one_line_refusal(recipe.main, [*argv, "--video", "walk.mp4"], capsys)
    assert "--video walk.mp4 needs imageio-ffmpeg: pip install imageio-ffmpeg" in err
    assert f"'{garbage}' is not a glad_rl checkpoint" in one_line_refusal(recipe.main, argv, capsys)
    assert list(tmp_path.iterdir()) == [garbage]


def test_the_strip_shows_each_frame_once_when_it_asks_for_more():
    picks = render.strip_picks
    assert picks(4, 8) == [0, 1, 2, 3]
    assert picks(10, 3) == [0, 4, 9] and picks(1, 8) == [0]


def _help(main) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit):
        main(["--help"])
    return " ".join(buf.getvalue().split())


@pytest.mark.parametrize("script,defaults", [
    ("recipes/eval_walk.py", {"--backend": "cpu", "--device": "cpu", "--robots": "64", "--seed": "0",
                              "--commands": "0.5,1.0,1.5", "--env-stage": "1"}),
    ("recipes/render_policy.py", {"--terrain": "flat", "--steps": "150", "--every": "3",
                                  "--strip": "8", "--seed": "0", "--width": "640", "--height": "480"}),
])
def test_help_shows_the_defaults(load_script, script, defaults):
    text = _help(load_script(script).main if "render" in script else load_script(script).parse_args)
    for flag, default in defaults.items():
        after = text.split(f" {flag} ", 1)[1]
        assert f"(default: {default})" in after.split(" --")[0], (flag, after[:200])
    assert "(default: None)" not in text and "(default: False)" not in text


def test_lidar_courses_refuses_a_bad_course_or_checkpoint_before_simulating(load_script, tmp_path, capsys):
    main = load_script("recipes/lidar_courses.py").main
    assert "unknown course(s) ['ladder']" in one_line_refusal(main, ["--courses", "stones,ladder"], capsys)
    err = one_line_refusal(main, ["--checkpoint", str(tmp_path / "none.pt")], capsys)
    assert "--checkpoint" in err and "not found" in err
    assert "--stand-seconds must be >= 0" in one_line_refusal(main, ["--stand-seconds", "-1"], capsys)
