"""The desktop viewer: MuJoCo's passive viewer window, with the attention layers drawn as extra geoms.

MuJoCo renders the robot and the terrain from the env's own model; each frame copies the backend's
``qpos`` into the window's ``MjData`` and runs MuJoCo's forward pass. Keys (besides MuJoCo's own mouse
controls): space pause / play, N one step, Enter reset, Up / Down forward command +- 0.1 m/s, Left /
Right yaw rate +- 0.1 rad/s, comma / period lateral command +- 0.1 m/s, 0 zero command, P push forward,
minus / equal slower / faster, G global attention, L local features, M map points, F footholds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import numpy as np

from glad_rl.viewer.attention import LAYER_COLORS, weight_colors
from glad_rl.viewer.loop import Controls, LoopStatus
from glad_rl.viewer.session import Frame, PlaySession

__all__ = ["NativeViewer", "display_failure"]

_PROBE = """
import glfw, sys
glfw.ERROR_REPORTING = "ignore"
if not glfw.init():
    sys.exit("GLFW cannot start on this display")
glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
window = glfw.create_window(8, 8, "probe", None, None)
if not window:
    sys.exit("GLFW cannot open an OpenGL window on this display")
glfw.terminate()
"""

# GLFW key codes (glfw.KEY_*), so that this module imports without a display.
_KEY = {"space": 32, "comma": 44, "minus": 45, "period": 46, "zero": 48, "equal": 61, "f": 70, "g": 71,
        "l": 76, "m": 77, "n": 78, "p": 80, "enter": 257, "right": 262, "left": 263, "down": 264, "up": 265}
_SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 4.0)
_RGBA = {name: (*(np.array(rgb) / 255.0), 1.0) for name, rgb in LAYER_COLORS.items()}


def display_failure(environ=os.environ) -> str | None:
    """None when a MuJoCo window can open here, else why not (one line)."""
    if not (environ.get("DISPLAY") or environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset); use --viewer browser on a headless " \
               "machine"
    gl = environ.get("MUJOCO_GL", "glfw").lower()
    if gl != "glfw":
        return f"MuJoCo's window needs MUJOCO_GL=glfw (or unset), not {gl!r}"
    proc = subprocess.run([sys.executable, "-c", _PROBE], capture_output=True, text=True, timeout=60,
                          env=dict(environ))
    if proc.returncode == 0:
        return None
    lines = [line for line in proc.stderr.strip().splitlines() if line.strip()]
    return f"display {environ.get('DISPLAY') or environ.get('WAYLAND_DISPLAY')!r}: " + (
        lines[-1] if lines else f"exit status {proc.returncode}")


class NativeViewer:
    """MuJoCo's passive viewer on ``session``'s model."""

    def __init__(self, session: PlaySession, controls: Controls):
        import mujoco
        import mujoco.viewer

        self.session, self.controls = session, controls
        self._model = session.env.backend.model
        self._data = mujoco.MjData(self._model)
        self.layers = {"global": True, "local": True, "map": False, "foothold": True}
        self._command = session.controls_command()
        before = set(threading.enumerate())
        self._handle = mujoco.viewer.launch_passive(self._model, self._data, key_callback=self._on_key,
                                                    show_left_ui=False, show_right_ui=False)
        self._window_threads = set(threading.enumerate()) - before  # MuJoCo's window thread
        self._handle.cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        self._handle.cam.trackbodyid = self._model.body("pelvis").id
        self._handle.cam.distance, self._handle.cam.elevation, self._handle.cam.azimuth = 3.0, -20.0, 135.0

    def _on_key(self, key: int) -> None:
        """On MuJoCo's window thread: queue what the key asks for."""
        c, k = self.controls, _KEY
        nudges = {k["up"]: (0, 0.1), k["down"]: (0, -0.1), k["period"]: (1, 0.1), k["comma"]: (1, -0.1),
                  k["left"]: (2, 0.1), k["right"]: (2, -0.1)}
        if key in nudges:
            axis, delta = nudges[key]
            self._command[axis] = round(self._command[axis] + delta, 3)
            command = tuple(self._command)
            c.request(lambda s: s.hold_command(command))
        elif key == k["zero"]:
            self._command[:] = 0.0
            c.request(lambda s: s.hold_command((0.0, 0.0, 0.0)))
        elif key == k["space"]:
            c.request(lambda s: setattr(c, "paused", not c.paused))
        elif key == k["n"]:
            c.request(lambda s: (setattr(c, "paused", True), setattr(c, "single_steps", c.single_steps + 1)))
        elif key == k["enter"]:
            c.request(lambda s: s.reset())
        elif key == k["p"]:
            c.request(lambda s: s.push((0.5, 0.0)))
        elif key in (k["minus"], k["equal"]):
            i = min(range(len(_SPEEDS)), key=lambda j: abs(_SPEEDS[j] - c.speed))
            i = max(0, min(len(_SPEEDS) - 1, i + (1 if key == k["equal"] else -1)))
            c.request(lambda s: setattr(c, "speed", _SPEEDS[i]))
        for name, code in (("global", k["g"]), ("local", k["l"]), ("map", k["m"]), ("foothold", k["f"])):
            if key == code:
                self.layers[name] = not self.layers[name]

    def show(self, frame: Frame, status: LoopStatus) -> None:
        import mujoco

        h = self._handle
        with h.lock():
            self._data.qpos[:] = frame.qpos
            mujoco.mj_forward(self._model, self._data)
            self._draw_layers(h.user_scn, frame)
        h.sync()

    def _draw_layers(self, scn, frame: Frame) -> None:
        import mujoco

        scn.ngeom = 0
        att = frame.attention

        def add(kind, size, pos, rgba):
            if scn.ngeom >= scn.maxgeom:
                return
            f64 = np.float64
            mujoco.mjv_initGeom(scn.geoms[scn.ngeom], kind, np.asarray(size, f64), np.asarray(pos, f64),
                                np.eye(3).reshape(-1), np.asarray(rgba, np.float32))
            scn.ngeom += 1

        box, sphere = mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE
        if att is not None and self.layers["map"]:
            for p in att.map_points:
                add(sphere, (0.008, 0, 0), p + (0, 0, 0.01), _RGBA["map"])
        if att is not None and self.layers["global"] and att.global_weights is not None:
            colours = weight_colors(att.global_weights) / 255.0
            for p, rgb in zip(att.cell_points, colours, strict=True):
                add(box, (0.045, 0.045, 0.004), p + (0, 0, 0.005), (*rgb, 0.85))
        if att is not None and self.layers["local"] and att.local_weights is not None:
            w = att.local_weights / max(float(att.local_weights.max()), 1e-12)
            for p, wi in zip(att.cell_points[att.local_indices], w, strict=True):
                add(sphere, (0.012 + 0.03 * np.sqrt(wi), 0, 0), p + (0, 0, 0.03), _RGBA["local"])
        if self.layers["foothold"]:
            for hold in frame.footholds:
                if hold is not None:
                    add(mujoco.mjtGeom.mjGEOM_CYLINDER, (0.06, 0.004, 0), hold.pos + (0, 0, 0.004),
                        _RGBA["foothold"])

    def is_open(self) -> bool:
        return self._handle.is_running()

    def close(self) -> None:
        """Close the window and wait for MuJoCo's window thread to end (it still talks to the display)."""
        if self._handle.is_running():
            self._handle.close()
        for thread in self._window_threads:
            thread.join(timeout=30)
