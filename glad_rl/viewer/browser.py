"""The browser viewer: a Viser page with the robot, the terrain, GLAD's attention, controls and plots.

Layout of the scene: everything sits under one frame, ``/world``, which the viewer moves so that the
ground under the robot's pelvis stays at the page's origin while "follow" is on (mjlab's approach: moving
the scene, not the camera, leaves the person's orbit controls alone). Each body of the robot is a frame
posed from MuJoCo's ``xpos`` / ``xquat``, its visual geoms fixed inside it; the terrain is a patch of the
physics' height grid around the robot, rebuilt when the robot walks away from its centre.
"""

from __future__ import annotations

import errno
import math
import socket
import time

import numpy as np

from glad_rl.viewer.attention import LAYER_COLORS as COLORS
from glad_rl.viewer.attention import AttentionLayers, weight_colors
from glad_rl.viewer.loop import Controls, LoopStatus
from glad_rl.viewer.meshes import terrain_patch, visual_geoms
from glad_rl.viewer.session import TERRAINS, Frame, PlaySession

__all__ = ["CAMERA", "BrowserViewer", "check_port"]

#: The page's first camera (page coordinates: the robot's ground point at the origin, z up): from behind
#: the robot's right, looking at its pelvis.
CAMERA = {"position": (-2.2, -2.6, 1.7), "look_at": (0.0, 0.0, 0.7), "fov_deg": 50.0}
#: The terrain patch: half its side (m), and how far (m) the robot may walk from its centre before it is
#: rebuilt around the robot.
PATCH_HALF_M, PATCH_RECENTRE_M = 6.0, 2.5
#: Points kept in each plot (policy steps; 10 s at 50 Hz), and how often the panels are redrawn (Hz).
PLOT_POINTS, PANEL_RATE_HZ = 500, 5.0
#: Triangles per robot mesh on the page (the G1's 35 meshes: about 50,000 in all), and metres between the
#: terrain patch's vertices (the map's resolution; the layout's grid is 0.025 m).
MESH_FACES, TERRAIN_SPACING_M = 1500, 0.05
#: The terrain's 1 m checker (RGB), beige: red over blue, unlike the grey G1.
TERRAIN_RGB = {"light": (196, 178, 150), "dark": (160, 142, 116)}
PUSH_DIRECTIONS = {"forward": (1.0, 0.0), "back": (-1.0, 0.0), "left": (0.0, 1.0), "right": (0.0, -1.0)}


def check_port(host: str, port: int) -> None:
    """OSError naming ``host:port`` unless a server could listen there now (0: any free port)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as err:
            reason = "is in use" if err.errno == errno.EADDRINUSE else f"cannot be bound ({err.strerror})"
            raise OSError(f"port {port} on {host} {reason}") from None


class BrowserViewer:
    """Serve ``session`` on ``http://host:port`` (port 0: a free one, see :attr:`url`).

    Args:
        session: what is shown (read on the loop's thread only, in :meth:`show`).
        controls: where the page's requests go.
        type_names: names of the training layout's tile types (for the terrain panel).
        mesh_faces: triangles per robot mesh; ``terrain_spacing``: metres between terrain vertices. Fewer
            for a browser that renders without a GPU.
    """

    def __init__(self, session: PlaySession, controls: Controls, host: str = "127.0.0.1", port: int = 8080,
                 type_names: tuple[str, ...] = (), mesh_faces: int = MESH_FACES,
                 terrain_spacing: float = TERRAIN_SPACING_M):
        import viser

        self.session, self.controls = session, controls
        self._mesh_faces, self._terrain_spacing = mesh_faces, terrain_spacing
        self.server = viser.ViserServer(host=host, port=port, label="glad_rl play", verbose=False)
        self.url = f"http://{host}:{self.server.get_port()}"
        scene = self.server.scene
        scene.set_up_direction("+z")
        cam = self.server.initial_camera
        cam.position, cam.look_at, cam.fov = CAMERA["position"], CAMERA["look_at"], math.radians(
            CAMERA["fov_deg"])
        # Viser's default lights without shadows and no environment map: a shadow pass or an image-based
        # light costs a browser without a GPU several times the frame time.
        scene.configure_default_lights(True, cast_shadow=False)
        scene.configure_environment_map(None)
        scene.add_light_ambient("/light/ambient", intensity=0.8)  # walls facing away from the lights show
        self._world = scene.add_frame("/world", show_axes=False)
        self._bodies = self._add_robot(session.env.backend.model)
        self._terrain_key = None
        self._add_layers()
        self._add_gui(type_names, session.config.num_levels, session.reward_names)
        self._open = True

    # -- scene -------------------------------------------------------------------------------------------
    def _add_robot(self, model) -> dict:
        scene = self.server.scene
        bodies = {}
        for i, g in enumerate(visual_geoms(model, self._mesh_faces)):
            if g.body not in bodies:
                bodies[g.body] = scene.add_frame(f"/world/robot/b{g.body}", show_axes=False)
            scene.add_mesh_simple(f"/world/robot/b{g.body}/g{i}", g.vertices, g.faces,
                                  color=tuple(int(255 * c) for c in g.rgba[:3]), position=g.pos, wxyz=g.quat,
                                  cast_shadow=False, receive_shadow=False)
        return bodies

    def _add_layers(self) -> None:
        scene = self.server.scene
        empty = np.zeros((1, 3), np.float32)
        self.layers = {
            "map": scene.add_point_cloud("/world/attention/map", empty, COLORS["map"], point_size=0.018,
                                         point_shape="circle"),
            "global": scene.add_point_cloud("/world/attention/global", empty, COLORS["global_high"],
                                            point_size=0.095, point_shape="square", point_shading="flat"),
            "local": scene.add_point_cloud("/world/attention/local", empty, COLORS["local"], point_size=0.06,
                                           point_shape="circle", point_shading="flat"),
            "foothold": scene.add_point_cloud("/world/attention/foothold", empty, COLORS["foothold"],
                                              point_size=0.12, point_shape="diamond", point_shading="flat"),
        }
        for layer in self.layers.values():
            layer.visible = False  # until there is something to show
        self._peak_label = scene.add_label("/world/attention/peak", "", visible=False, font_screen_scale=0.8)

    def _update_terrain(self, frame: Frame) -> None:
        """(Re)build the terrain patch when the terrain changed or the robot left the patch's middle."""
        key = self.session.terrain_version
        if self._terrain_key == key and np.hypot(*(frame.base_pos[:2] - self._terrain_center)) \
                < PATCH_RECENTRE_M:
            return
        patch = terrain_patch(self.session.grid, tuple(frame.base_pos[:2]), PATCH_HALF_M,
                              self._terrain_spacing)
        for name, faces in (("light", patch.faces[patch.light]), ("dark", patch.faces[~patch.light])):
            self.server.scene.add_mesh_simple(f"/world/terrain/{name}", patch.vertices, faces,
                                              color=TERRAIN_RGB[name], flat_shading=True, side="double",
                                              cast_shadow=False, receive_shadow=False)
        self._terrain_key, self._terrain_center = key, np.asarray(patch.center)

    def _update_layers(self, frame: Frame) -> None:
        att: AttentionLayers | None = frame.attention
        show = {name: self._gui_layers[name].value for name in self.layers}
        lift = np.array([0.0, 0.0, 0.01], np.float32)  # just above the terrain it marks
        if att is not None:
            self.layers["map"].points = (att.map_points + lift).astype(np.float32)
            if att.global_weights is not None:
                self.layers["global"].points = (att.cell_points + 0.5 * lift).astype(np.float32)
                self.layers["global"].colors = weight_colors(att.global_weights)
            if att.local_weights is not None:
                w = att.local_weights / max(float(att.local_weights.max()), 1e-12)
                pts = att.cell_points[att.local_indices]
                self.layers["local"].points = (pts + 2 * lift + np.array([0, 0, 0.02]) * w[:, None]).astype(
                    np.float32)
                self.layers["local"].colors = np.tile(np.array(COLORS["local"], np.uint8), (len(w), 1))
                top = int(np.argmax(att.local_weights))
                self._peak_label.position = pts[top] + np.array([0.0, 0.0, 0.08])
                self._peak_label.text = f"local peak {att.local_weights[top]:.2f}"
        holds = [h for h in frame.footholds if h is not None]
        if holds:
            self.layers["foothold"].points = np.stack([h.pos for h in holds]).astype(np.float32) + lift
        present = {"map": att is not None, "global": att is not None and att.global_weights is not None,
                   "local": att is not None and att.local_weights is not None, "foothold": bool(holds)}
        for name, layer in self.layers.items():
            layer.visible = show[name] and present[name]
        self._peak_label.visible = show["local"] and present["local"]

    def show(self, frame: Frame, status: LoopStatus) -> None:
        """Draw ``frame`` (on the loop's thread)."""
        with self.server.atomic():
            self._update_terrain(frame)
            follow = self._gui_follow.value
            self._world.position = (-frame.base_pos[0], -frame.base_pos[1], -frame.ground_z) if follow \
                else (0.0, 0.0, 0.0)
            for body, handle in self._bodies.items():
                handle.position, handle.wxyz = frame.body_pos[body], frame.body_quat[body]
            self._update_layers(frame)
            self._update_panels(frame, status)
        self.server.flush()

    # -- panels ------------------------------------------------------------------------------------------
    def _add_gui(self, type_names: tuple[str, ...], num_levels: int, reward_names: list[str]) -> None:
        import viser

        gui, controls = self.server.gui, self.controls
        tabs = gui.add_tab_group()
        with tabs.add_tab("Controls", icon=viser.Icon.SETTINGS):
            self._status = gui.add_html("")
            self._gui_pause = gui.add_button("Pause", icon=viser.Icon.PLAYER_PAUSE)
            self._gui_pause.on_click(lambda _: controls.request(lambda s: _toggle_pause(controls)))
            step = gui.add_button("Step", icon=viser.Icon.PLAYER_TRACK_NEXT, hint="one policy step (paused)")
            step.on_click(lambda _: controls.request(lambda s: _single_step(controls)))
            reset = gui.add_button("Reset", icon=viser.Icon.REFRESH, hint="respawn the robot")
            reset.on_click(lambda _: controls.request(lambda s: s.reset()))
            speed = gui.add_slider("Speed (x real time)", min=0.1, max=4.0, step=0.1,
                                   initial_value=controls.speed)
            speed.on_update(lambda _: controls.request(
                lambda s, v=float(speed.value): setattr(controls, "speed", v)))
            self._gui_follow = gui.add_checkbox("Follow the robot", initial_value=True)
            touch = gui.add_checkbox("Pause at each touchdown", initial_value=False)
            touch.on_update(lambda _: setattr(controls, "pause_at_touchdown", bool(touch.value)))
            with gui.add_folder("Velocity command"):
                cmd = self.session.controls_command()
                self._gui_command = [
                    gui.add_slider("vx (m/s)", min=-1.5, max=1.5, step=0.05, initial_value=float(cmd[0])),
                    gui.add_slider("vy (m/s)", min=-1.0, max=1.0, step=0.05, initial_value=float(cmd[1])),
                    gui.add_slider("yaw rate (rad/s)", min=-1.5, max=1.5, step=0.05,
                                   initial_value=float(cmd[2]))]
                for slider in self._gui_command:
                    slider.on_update(lambda _: controls.request(
                        lambda s, c=tuple(float(x.value) for x in self._gui_command): s.hold_command(c)))
                release = gui.add_button("Config's commands", hint="let go: the env's own commands again")
                release.on_click(lambda _: controls.request(lambda s: s.hold_command(None)))
            with gui.add_folder("Terrain"):
                terrain = gui.add_dropdown("Terrain", options=TERRAINS, initial_value=self.session.terrain)
                level = gui.add_slider("Level (layout)", min=0, max=num_levels - 1, step=1,
                                       initial_value=self.session.level)
                kinds = tuple(f"{i}: {name}" for i, name in enumerate(type_names)) or ("0",)
                kind = gui.add_dropdown("Tile type (layout)", options=kinds,
                                        initial_value=kinds[self.session.tile_type])
                load = gui.add_button("Load", hint="build the terrain (the layout takes a few seconds)")
                def load_terrain(_):
                    t, lv, k = terrain.value, int(level.value), kinds.index(kind.value)
                    controls.request(lambda s: s.set_terrain(t, lv, k))

                load.on_click(load_terrain)
            with gui.add_folder("Push"):
                strength = gui.add_slider("Push (m/s)", min=0.1, max=2.0, step=0.1, initial_value=0.5)
                push = gui.add_button_group("Push the pelvis", options=tuple(PUSH_DIRECTIONS))
                push.on_click(lambda event: controls.request(
                    lambda s, d=PUSH_DIRECTIONS[event.target.value], v=float(strength.value):
                    s.push((v * d[0], v * d[1]))))
            with gui.add_folder("Attention layers"):
                self._gui_layers = {
                    "map": gui.add_checkbox("Map points (33 x 21)", initial_value=True),
                    "global": gui.add_checkbox("Global attention (cells)", initial_value=True),
                    "local": gui.add_checkbox("Local features (top-K, MHA weight)", initial_value=True),
                    "foothold": gui.add_checkbox("Latest touchdown footholds", initial_value=True)}
                self._alignment = gui.add_html("")
        with tabs.add_tab("Plots", icon=viser.Icon.CHART_LINE):
            self._plots = {}
            for axis, label in enumerate(("vx (m/s)", "vy (m/s)", "yaw rate (rad/s)")):
                self._plots[f"vel{axis}"] = self._add_plot(f"{label}: command and measured",
                                                           ("command", "measured"))
            for name in reward_names:
                self._plots[name] = self._add_plot(f"reward {name}", (name,))
        self._history: dict[str, list[list[float]]] = {k: [] for k in self._plots}
        self._steps: list[int] = []
        self._panel_state, self._panel_time = None, 0.0

    def _add_plot(self, title: str, labels: tuple[str, ...]):
        import viser.uplot as uplot

        colours = ("#1f77b4", "#d62728")
        series = (uplot.Series(label="step"),
                  *(uplot.Series(label=lab, stroke=colours[i % 2], width=2) for i, lab in enumerate(labels)))
        empty = tuple(np.zeros(0) for _ in range(len(labels) + 1))
        return self.server.gui.add_uplot(empty, series, title=title, aspect=2.2,
                                         scales={"x": uplot.Scale(time=False, auto=True),
                                                 "y": uplot.Scale(auto=True)})

    def _update_panels(self, frame: Frame, status: LoopStatus) -> None:
        """Record the frame in the plots' history; redraw the panels at most :data:`PANEL_RATE_HZ` times a
        second (and at once when the loop's state changes)."""
        if not self._steps or frame.step > self._steps[-1]:  # a paused loop shows the same step again
            self._steps.append(frame.step)
            for axis in range(3):
                self._history[f"vel{axis}"].append([frame.command[axis], frame.base_vel[axis]])
            for name in self._plots:
                if not name.startswith("vel"):
                    self._history[name].append([frame.reward_terms.get(name, 0.0)])
        state = (status.paused, status.message)
        now = time.monotonic()
        if state == self._panel_state and now - self._panel_time < 1.0 / PANEL_RATE_HZ:
            return
        self._panel_state, self._panel_time = state, now
        self._gui_pause.label = "Play" if status.paused else "Pause"
        self._status.content = _status_html(frame, status, self.session)
        lines = [f"<b>{'left' if h.foot == 0 else 'right'} foot:</b> "
                 + ", ".join(f"{k} {v:.3f}" for k, v in h.metrics.items())
                 for h in frame.footholds if h is not None and h.metrics]
        self._alignment.content = ('<div style="font-size:0.8em;padding:0 1em">'
                                   + ("<br/>".join(lines) or "no touchdown yet this episode") + "</div>")
        del self._steps[:-PLOT_POINTS]
        xs = np.asarray(self._steps, np.float64)
        for name, plot in self._plots.items():
            del self._history[name][:-PLOT_POINTS]
            plot.data = (xs, *np.asarray(self._history[name], np.float64).T)

    @property
    def offset(self) -> np.ndarray:
        """(3,) m: where the page draws a world point P is P + offset (the robot's ground point at the page's
        origin while "follow" is on, zero otherwise)."""
        return np.asarray(self._world.position, np.float64)

    # -- lifetime ----------------------------------------------------------------------------------------
    def is_open(self) -> bool:
        return self._open  # the page may close and open again; only the process ends the server

    def close(self) -> None:
        if self._open:
            self._open = False
            self.server.stop()


def _status_html(frame: Frame, status: LoopStatus, session: PlaySession) -> str:
    achieved = "-" if status.achieved is None else f"{status.achieved:.2f}x"
    x, y, z = frame.base_pos
    cmd, vel = frame.command, frame.base_vel
    message = f"<br/><b>refused:</b> {status.message}" if status.message else ""
    return (f'<div style="font-size:0.85em;line-height:1.3;padding:0 1em">'
            f"<b>{'paused' if status.paused else 'running'}</b> at {status.speed:.1f}x (achieved {achieved})"
            f"<br/>{session.terrain} terrain, level {session.level}, type {session.tile_type}"
            f"<br/>step {frame.step}, t = {frame.time_s:.2f} s, episode {frame.episode}"
            f" ({frame.episode_step} steps){' - fell' if frame.fell else ''}"
            f"<br/>base ({x:.2f}, {y:.2f}, {z:.2f}) m"
            f"<br/>command ({cmd[0]:.2f}, {cmd[1]:.2f}, {cmd[2]:.2f})"
            f"<br/>measured ({vel[0]:.2f}, {vel[1]:.2f}, {vel[2]:.2f}){message}</div>")


def _toggle_pause(controls: Controls) -> None:
    controls.paused = not controls.paused


def _single_step(controls: Controls) -> None:
    controls.paused = True
    controls.single_steps += 1
