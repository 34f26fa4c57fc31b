"""Offscreen OpenGL for MuJoCo's renderer: the first backend that renders on this machine.

MuJoCo binds its GL platform (``MUJOCO_GL``) when it is first imported, and PyOpenGL binds its own
(``PYOPENGL_PLATFORM``) likewise, so a backend that fails cannot be swapped for another in the same
process. :func:`choose_gl` therefore tries each candidate in a short child process that renders one 8 x 8
frame, before this process imports MuJoCo, and sets the one that works. Light (no torch, no MuJoCo).
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable, MutableMapping

__all__ = ["GL_BACKENDS", "GL_PACKAGES", "choose_gl", "gl_failure"]

#: Headless backends, in the order tried: EGL (a GPU driver's, or Mesa's on the CPU), then OSMesa.
GL_BACKENDS = ("egl", "osmesa")
#: What provides each backend on the CPU, as Debian / Ubuntu packages (a GPU driver's libEGL serves too).
GL_PACKAGES = {"egl": "libegl1 libegl-mesa0", "osmesa": "libosmesa6"}
_PROBE = """
import mujoco
model = mujoco.MjModel.from_xml_string('<mujoco><worldbody><geom size=".1"/></worldbody></mujoco>')
with mujoco.Renderer(model, 8, 8) as renderer:
    renderer.update_scene(mujoco.MjData(model))
    renderer.render()
"""


def gl_failure(backend: str) -> str | None:
    """None when MuJoCo renders a frame with ``MUJOCO_GL=backend`` here, else the last line of its error."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        proc = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True,
                              timeout=120)
    except subprocess.TimeoutExpired:
        return "no frame within 120 s"
    if proc.returncode == 0:
        return None
    lines = [line.strip() for line in proc.stderr.splitlines() if line.strip()]
    return lines[-1] if lines else f"exit status {proc.returncode}"


def choose_gl(environ: MutableMapping[str, str] | None = None,
              failure: Callable[[str], str | None] | None = None) -> str:
    """The ``MUJOCO_GL`` to render with, set in ``environ`` (default ``os.environ``; with
    ``PYOPENGL_PLATFORM``).

    A ``MUJOCO_GL`` already set is kept when it renders; otherwise (or unset) the first of
    :data:`GL_BACKENDS` that renders is taken, as ``failure`` (default :func:`gl_failure`) finds. Raises
    ValueError, one line naming what to install, when none does. Call it before MuJoCo is imported: the
    choice binds at that import.
    """
    environ = os.environ if environ is None else environ
    failure = gl_failure if failure is None else failure
    given = environ.get("MUJOCO_GL", "").strip().lower()
    tried = {}
    for backend in dict.fromkeys([given] if given else [*GL_BACKENDS]):
        tried[backend] = failure(backend)
        if tried[backend] is None:
            environ["MUJOCO_GL"] = environ["PYOPENGL_PLATFORM"] = backend
            return backend
    if given:
        others = [b for b in GL_BACKENDS if b != given and failure(b) is None]
        hint = f"unset MUJOCO_GL ({others[0]} renders here)" if others else \
            f"install its library (apt-get install {GL_PACKAGES.get(given, 'the GL driver')})"
        raise ValueError(f"MUJOCO_GL={given} cannot render here ({tried[given]}); {hint}")
    said = "; ".join(f"{b}: {why}" for b, why in tried.items())
    install = " or ".join(f"{GL_PACKAGES[b]} ({b})" for b in GL_BACKENDS)
    raise ValueError(f"no offscreen OpenGL renders here ({said}); install one: apt-get install {install}")
