"""Rendering without a GPU: the GL backend that works here is picked (or one line names what to install),
and a render owns its --out: a progress bar, the video inside it, an earlier render replaced only with
--force, nothing else touched."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from glad_rl.envs.gl import GL_BACKENDS, choose_gl, gl_failure

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "g1_stand_cpu.pt"


def fake(works: set[str]):
    """A probe under which exactly the backends in ``works`` render; it records what it was asked."""
    asked = []

    def failure(backend):
        asked.append(backend)
        return None if backend in works else f"{backend} library not found"

    failure.asked = asked
    return failure


def test_the_first_backend_that_renders_is_set_egl_first():
    env = {}
    assert choose_gl(env, fake({"egl", "osmesa"})) == "egl"
    assert env == {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    env, probe = {}, fake({"osmesa"})
    assert choose_gl(env, probe) == "osmesa" and probe.asked == ["egl", "osmesa"]
    assert env["MUJOCO_GL"] == env["PYOPENGL_PLATFORM"] == "osmesa"


def test_a_backend_the_user_set_is_kept_or_refused_naming_what_works():
    env = {"MUJOCO_GL": "osmesa"}
    assert choose_gl(env, fake({"egl", "osmesa"})) == "osmesa"
    with pytest.raises(ValueError) as err:
        choose_gl({"MUJOCO_GL": "osmesa"}, fake({"egl"}))
    assert str(err.value) == ("MUJOCO_GL=osmesa cannot render here (osmesa library not found); unset "
                              "MUJOCO_GL (egl renders here)")
    with pytest.raises(ValueError, match=r"MUJOCO_GL=egl cannot .*install its library \(apt-get install "
                                         r"libegl1 libegl-mesa0\)"):
        choose_gl({"MUJOCO_GL": "egl"}, fake(set()))


def test_no_backend_is_one_line_naming_what_to_install():
    with pytest.raises(ValueError) as err:
        choose_gl({}, fake(set()))
    message = str(err.value)
    assert "\n" not in message and GL_BACKENDS == ("egl", "osmesa")
    assert message == ("no offscreen OpenGL renders here (egl: egl library not found; osmesa: osmesa library "
                       "not found); install one: apt-get install libegl1 libegl-mesa0 (egl) or libosmesa6 "
                       "(osmesa)")


def test_the_probe_names_why_a_backend_fails():
    why = gl_failure("no-such-gl")
    assert why.startswith("RuntimeError: invalid value for environment variable MUJOCO_GL"), why


def test_a_machine_without_opengl_gets_one_line_and_no_folder(load_script, tmp_path, monkeypatch, capsys):
    import glad_rl.envs.gl

    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(glad_rl.envs.gl, "gl_failure", lambda backend: f"{backend}: library not found")
    argv = ["--checkpoint", str(SHIPPED), "--out", str(tmp_path / "r")]
    with pytest.raises(SystemExit) as exit_info:
        load_script("recipes/render_policy.py").main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1
    assert err.startswith("render_policy.py: error: no offscreen OpenGL renders here (egl: egl: library not")
    assert err.endswith("install one: apt-get install libegl1 libegl-mesa0 (egl) or libosmesa6 (osmesa)\n")
    assert list(tmp_path.iterdir()) == [] and "MUJOCO_GL" not in os.environ


def test_the_video_is_a_file_inside_out(capsys):
    from glad_rl.commands import render

    argv = ["--checkpoint", "c.pt", "--out", "runs/r"]
    assert render.parse_args([*argv, "--video", "walk.mp4"]).video == Path("walk.mp4")
    with pytest.raises(SystemExit):
        render.parse_args([*argv, "--video", "docs/img/walk.gif"])
    assert capsys.readouterr().err == ("glad-render: error: --video names the video file inside --out, e.g. "
                                       "--video walk.gif; got docs/img/walk.gif (see --help)\n")


@pytest.mark.slow
def test_a_render_without_a_gpu_replaces_only_its_own_earlier_frames(tmp_path):
    """The recipe in a fresh interpreter with no MUJOCO_GL (it picks one), with --force into an --out that
    holds an earlier render of 9 frames beside a file of the user's (without --force that is refused:
    tests/test_command_line.py): the 9 frames go, the user's file stays, the video is inside --out."""
    out = tmp_path / "render"
    out.mkdir()
    stale = [f"frame_{i:05d}.png" for i in range(9)]
    for name in stale:
        (out / name).write_text("old")
    (out / ".glad_rl_render").write_text(json.dumps({"kind": "render", "files": stale}))
    (out / "notes.txt").write_text("mine")
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    cmd = [sys.executable, str(ROOT / "recipes" / "render_policy.py"), "--checkpoint", str(SHIPPED),
           "--command", "0", "--steps", "4", "--every", "2", "--width", "64", "--height", "48",
           "--out", str(out), "--video", "stand.gif"]
    proc = subprocess.run([*cmd, "--force"], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.strip().splitlines()[-1] == f"wrote 2 frames and strip.png and stand.gif to {out}"
    assert "rendering" in proc.stderr and "step" in proc.stderr  # the progress bar
    assert sorted(p.name for p in out.iterdir()) == [".glad_rl_render", "frame_00000.png", "frame_00001.png",
                                                     "notes.txt", "stand.gif", "strip.png"]
    assert (out / "notes.txt").read_text() == "mine"
    import imageio.v3 as iio

    assert iio.imread(out / "stand.gif").shape[:3] == (2, 48, 64)
