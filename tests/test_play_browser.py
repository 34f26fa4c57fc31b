"""glad-play's browser page in a real browser (Debian's headless Chromium, driven by playwright): the page
draws the robot and the terrain where the simulator has them, a command set on the page reaches the env,
and closing the page leaves the server and the simulation running.

The page's own camera (as the page reports it to the server) projects the simulator's positions to pixels,
the way three.js does (OpenCV pinhole, vertical field of view), independently of the page's code."""

from __future__ import annotations

import io
import os
import shutil
import threading
import time
import urllib.request

import numpy as np
import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
if not os.path.exists(CHROMIUM) and not os.environ.get("CI"):
    pytest.skip("Debian's chromium is not installed (apt-get install chromium); CI installs it",
                allow_module_level=True)

#: Headless Chromium on a machine without a GPU or network: WebGL through SwiftShader, nothing fetched.
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 800, "height": 480}
SHIPPED = os.path.join(os.path.dirname(__file__), "..", "checkpoints", "g1_stand_cpu.pt")


def wait_for(condition, timeout_s: float, what: str, poll_s: float = 0.1):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value is not None and value is not False:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.fixture(scope="module")
def served():
    """The stand policy on flat ground, paused, served on a free port of 127.0.0.1; the loop on a thread."""
    import torch

    from glad_rl.eval.attention_probe import AttentionProbe
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy
    from glad_rl.viewer.browser import BrowserViewer
    from glad_rl.viewer.loop import Controls, run_loop
    from glad_rl.viewer.session import PlaySession, layout_types

    torch.set_num_threads(1)
    policy = load_policy(SHIPPED)
    cfg = checkpoint_env_config(SHIPPED)
    session = PlaySession(cfg, policy, AttentionProbe(policy), "flat", seed=1)
    controls = Controls(paused=True)  # the browser renders without a GPU: leave it the cores
    # Fewer triangles than for a person's browser, for the same reason (the page's default detail is tested
    # by the same code with other numbers).
    viewer = BrowserViewer(session, controls, "127.0.0.1", 0, layout_types(cfg), mesh_faces=300,
                           terrain_spacing=0.25)
    loop = threading.Thread(target=run_loop, args=(session, viewer, controls), daemon=True)
    loop.start()
    yield viewer, session, controls, loop
    controls.stop.set()
    loop.join(timeout=30)
    viewer.close()
    session.close()


@pytest.fixture(scope="module")
def page(served, tmp_path_factory):
    from playwright.sync_api import sync_playwright

    viewer = served[0]
    with sync_playwright() as pw:
        browser = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium_profile")), executable_path=CHROMIUM, args=CHROMIUM_FLAGS,
            headless=True, viewport=VIEWPORT)
        page = browser.new_page()
        page.goto(viewer.url)
        page.get_by_text("glad_rl play").wait_for(timeout=120_000)  # the server's panel arrived
        yield page
        browser.close()


def screenshot(page) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(page.screenshot())).convert("RGB")).astype(int)


def drawn(image: np.ndarray) -> np.ndarray | None:
    """``image`` once the scene shows: most of the middle of the page (below the browser's notice, left of
    the panel, where the camera looks at the robot) is no longer the empty page's background."""
    h, w = image.shape[:2]
    middle = image[int(0.35 * h):, int(0.25 * w):int(0.55 * w)]
    return image if (~is_background(middle)).mean() > 0.5 else None


def project(camera, points: np.ndarray) -> np.ndarray:
    """World (page) points (P, 3) -> (P, 2) pixel (column, row) through the page's camera: OpenCV axes
    (x right, y down, z forward), ``P_world = R p_camera + t``, vertical field of view ``fov``."""
    from viser import transforms

    rot = transforms.SO3(np.asarray(camera.wxyz)).as_matrix()
    p_cam = (points - np.asarray(camera.position)) @ rot  # R^T (P - t), row-wise
    assert (p_cam[:, 2] > 0).all(), "a point is behind the camera"
    f = 0.5 * camera.image_height / np.tan(0.5 * camera.fov)
    return np.stack((f * p_cam[:, 0] / p_cam[:, 2] + 0.5 * camera.image_width,
                     f * p_cam[:, 1] / p_cam[:, 2] + 0.5 * camera.image_height), -1)


def pixels_at(image: np.ndarray, uv: np.ndarray, radius: int = 2) -> np.ndarray:
    u, v = np.round(uv).astype(int)
    assert 0 <= u < image.shape[1] and 0 <= v < image.shape[0], f"pixel {u, v} is outside the page"
    return image[v - radius:v + radius + 1, u - radius:u + radius + 1].reshape(-1, 3)


def is_terrain(rgb: np.ndarray) -> np.ndarray:
    """The terrain's checker is beige (red over blue by about 45, green between); the G1 is grey."""
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    return (r - b > 20) & (r >= g) & (g >= b)


def is_background(rgb: np.ndarray) -> np.ndarray:
    return (rgb > 235).all(-1)


def test_the_page_draws_the_robot_and_the_terrain_where_the_simulator_has_them(served, page):
    viewer, session, _, _ = served
    image = wait_for(lambda: drawn(screenshot(page)), 120, "the canvas to draw")
    client = wait_for(lambda: next((c for c in viewer.server.get_clients().values()
                                    if c.camera.update_timestamp), None), 30, "the page's camera")
    if os.environ.get("GLAD_PLAY_SHOT"):
        from PIL import Image

        Image.fromarray(image.astype(np.uint8)).save(os.environ["GLAD_PLAY_SHOT"])
    camera = client.camera
    assert (camera.image_width, camera.image_height) == (VIEWPORT["width"], VIEWPORT["height"])
    frame = session.frame()
    offset = viewer.offset  # the page shows the world moved by this (follow mode)
    np.testing.assert_allclose(offset, [-frame.base_pos[0], -frame.base_pos[1], -frame.ground_z], atol=1e-6)
    model = session.env.backend.model
    bodies = [model.body(name).id for name in ("pelvis", "torso_link", "left_knee_link", "right_knee_link")]
    robot = [pixels_at(image, uv) for uv in project(camera, frame.body_pos[bodies] + offset)]
    for name, px in zip(("pelvis", "torso", "left knee", "right knee"), robot, strict=True):
        grey = (~is_terrain(px) & ~is_background(px)).mean()
        assert grey > 0.5, f"the {name} is not drawn where the simulator has it: {px.tolist()}"
    # Terrain 2 m from the robot (beyond the attention layers) on the camera's left (the panel covers the
    # right), and the page's background past the 6 m patch, high above the horizon.
    ground = frame.base_pos[:2] + np.array([[-1.5, 1.5], [0.0, 2.0], [-2.0, 0.5]])
    ground_points = np.column_stack((ground, np.full(3, frame.ground_z))) + offset
    for uv in project(camera, ground_points):
        px = pixels_at(image, uv)
        assert is_terrain(px).mean() > 0.8, f"no terrain drawn at pixel {uv}: {px.tolist()}"
    ahead = np.asarray(camera.look_at) - np.asarray(camera.position)
    ahead = np.array([ahead[0], ahead[1], 0.0]) / np.hypot(ahead[0], ahead[1])
    sky = project(camera, (np.asarray(camera.position) + 100.0 * ahead + [0.0, 0.0, 3.0])[None])[0]
    assert is_background(pixels_at(image, sky)).all(), "the page's background is not where the sky is"


def test_a_command_set_on_the_page_reaches_the_env(served, page):
    _, session, controls, _ = served
    # The number box beside the "vx (m/s)" slider (Viser lays a labelled slider out as one row).
    vx = page.locator("xpath=//label[starts-with(., 'vx (m/')]/ancestor::div[2]//input[@inputmode='decimal']")
    vx.fill("0.4")
    vx.press("Enter")
    wait_for(lambda: np.allclose(session.env.commands.command[0].numpy(), [0.4, 0.0, 0.0]), 30,
             "the page's vx to reach the env's command")
    steps = session.step_count
    page.get_by_role("button", name="Step").click()  # one policy step: the observation carries it
    wait_for(lambda: session.step_count == steps + 1, 30, "the page's Step to run one policy step")
    np.testing.assert_allclose(session.frame().command, [0.4, 0.0, 0.0], atol=1e-6)
    assert controls.paused


def test_the_pages_command_sliders_start_at_a_held_command():
    """glad-play --command holds a command before the page is built: its sliders show it (not the env's
    sampled command), so moving one slider keeps the other two axes."""
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy
    from glad_rl.viewer.browser import BrowserViewer
    from glad_rl.viewer.loop import Controls
    from glad_rl.viewer.session import PlaySession, layout_types

    policy = load_policy(SHIPPED)
    cfg = checkpoint_env_config(SHIPPED)
    session = PlaySession(cfg, policy, None, "flat", seed=1)
    session.hold_command((1.0, 0.0, 0.25))
    viewer = BrowserViewer(session, Controls(paused=True), "127.0.0.1", 0, layout_types(cfg), mesh_faces=300,
                           terrain_spacing=0.5)
    try:
        assert [slider.value for slider in viewer._gui_command] == [1.0, 0.0, 0.25]
    finally:
        viewer.close()
        session.close()


def test_closing_the_page_leaves_the_server_and_the_simulation_running(served, page):
    viewer, session, controls, loop = served
    page.close()
    wait_for(lambda: not viewer.server.get_clients(), 30, "the server to see the page go")
    controls.request(lambda s: setattr(controls, "paused", False))
    steps = session.step_count
    wait_for(lambda: session.step_count >= steps + 5, 30, "the simulation to go on")
    assert loop.is_alive()
    with urllib.request.urlopen(viewer.url, timeout=30) as again:
        assert again.status == 200
