"""glad-play's desktop viewer: MuJoCo's passive window on a virtual X display (Xvfb, Debian's ``xvfb``)."""

from __future__ import annotations

import os
import shutil
import subprocess
from argparse import Namespace
from pathlib import Path

import pytest

if shutil.which("Xvfb") is None and not os.environ.get("CI"):
    pytest.skip("Xvfb is not installed (apt-get install xvfb); CI installs it", allow_module_level=True)

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "g1_stand_cpu.pt"


@pytest.fixture
def x_display(monkeypatch):
    """A fresh Xvfb display (the server picks a free number), as $DISPLAY for this test."""
    read, write = os.pipe()
    server = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "800x600x24", "-nolisten",
                               "tcp"], pass_fds=(write,), stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as numbers:
        number = numbers.readline().strip()
    assert number, "Xvfb did not start"
    monkeypatch.setenv("DISPLAY", f":{number}")
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    yield f":{number}"
    import glfw

    glfw.terminate()  # GLFW's connection to this display closes before the display goes (else at exit
    server.terminate()  # Xlib finds it broken and exits the test process with status 1)
    server.wait(timeout=30)


def test_mujocos_window_shows_the_robot_and_the_layers_and_its_keys_steer(x_display):
    from glad_rl.commands.play import _choose_viewer
    from glad_rl.eval.attention_probe import AttentionProbe
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy
    from glad_rl.viewer.loop import Controls, run_loop
    from glad_rl.viewer.native import display_failure
    from glad_rl.viewer.session import PlaySession

    assert display_failure() is None
    assert _choose_viewer("glad-play", Namespace(viewer="auto")) == "native"  # a display that works

    from glad_rl.viewer.native import NativeViewer

    policy = load_policy(SHIPPED)
    session = PlaySession(checkpoint_env_config(SHIPPED), policy, AttentionProbe(policy), "flat")
    controls = Controls()
    viewer = NativeViewer(session, controls)
    try:
        assert viewer.is_open()
        assert run_loop(session, viewer, controls, max_steps=5) == 5
        # Drawn into the window's scene: a box per global-attention cell and a sphere per kept local feature
        # (map points are off until M is pressed), plus a disc per foot with a touchdown so far.
        att, frame = session.frame().attention, session.frame()
        holds = sum(h is not None for h in frame.footholds)
        assert viewer._handle.user_scn.ngeom == len(att.global_weights) + len(att.local_weights) + holds
        viewer._on_key(265)  # Up: forward command +0.1 m/s
        viewer._on_key(263)  # Left: yaw rate +0.1 rad/s
        run_loop(session, viewer, controls, max_steps=1)
        assert session.frame().command.tolist() == pytest.approx([0.1, 0.0, 0.1])
        viewer._on_key(32)  # space: pause
        assert controls.apply(session) and controls.paused
    finally:
        viewer.close()
        session.close()
    assert not viewer.is_open() and not any(t.is_alive() for t in viewer._window_threads)
