"""glad-play's parts without a browser: the held command and the push reach the env, the attention layers sit
where the map and the evaluation put them, the meshes sit where MuJoCo has its geoms, the loop keeps
time, and bad input is refused in one line."""

from __future__ import annotations

import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from glad_rl.commands import play
from glad_rl.envs.config import MapConfig
from glad_rl.envs.elevation_map import ElevationMap
from glad_rl.envs.locomotion import make_env
from glad_rl.envs.terrain import HeightGrid
from glad_rl.viewer.attention import map_in_world, touchdown_footholds, weight_colors
from glad_rl.viewer.loop import Controls, run_loop
from glad_rl.viewer.meshes import terrain_patch, visual_geoms

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "checkpoints" / "g1_stand_cpu.pt"


@pytest.fixture(scope="module")
def flat_env():
    env = make_env(num_envs=2, terrain="flat", seed=0)
    yield env
    env.close()


def test_a_held_command_is_the_policys_input_across_steps_and_resets(flat_env):
    env = flat_env
    env.commands.hold(torch.tensor([0.4, -0.1, 0.3]))
    td = env.reset()
    for _ in range(3):
        _, td = env.step_and_maybe_reset(td.set("action", torch.zeros(2, 29)))
    expected = torch.tensor([[0.4, -0.1, 0.3]] * 2)
    torch.testing.assert_close(td["command"], expected)
    torch.testing.assert_close(td["proprio"][:, 6:9], expected)  # PROPRIO_LAYOUT: command at 6..8
    with pytest.raises(ValueError, match="a held command must be finite"):
        env.commands.hold(torch.tensor([float("nan"), 0.0, 0.0]))
    env.commands.hold(None)
    td = env.reset()
    assert not torch.equal(td["command"], expected)  # the paper preset's sampled commands again


def test_a_kick_adds_to_the_base_velocity_of_the_masked_robots_only(flat_env):
    env = flat_env
    env.reset()
    before = env.backend.qvel.clone()
    env.randomizer.kick(torch.tensor([True, False]), torch.tensor([[0.5, -0.25], [9.0, 9.0]]))
    after = env.backend.qvel
    torch.testing.assert_close(after[0, :2], before[0, :2] + torch.tensor([0.5, -0.25]))
    torch.testing.assert_close(after[1], before[1])
    torch.testing.assert_close(after[0, 2:], before[0, 2:])


def test_the_map_goes_back_to_the_world_where_the_terrain_is():
    """A base at (1, 2, 0.8) m facing +y (yaw pi/2): the cell 0.5 m ahead and 0.1 m to the left of it is at
    world (1 - 0.1, 2 + 0.5); its z is the terrain height there, on a sloped plane z = 0.1 x + 0.2 y."""
    class Slope:
        def sample(self, xy):
            return 0.1 * xy[..., 0] + 0.2 * xy[..., 1]

    cfg = MapConfig(length_points=3, width_points=3, resolution=0.1, x_offset=0.4)
    emap = ElevationMap(cfg, Slope(), torch.device("cpu"))
    base, yaw = torch.tensor([[1.0, 2.0, 0.8]]), torch.tensor([math.pi / 2])
    world = map_in_world(emap(base, yaw), base, yaw, emap)[0]
    cell = world[2, 2]  # x index 2: 0.4 + 0.1 ahead; y index 2: 0.1 to the left
    torch.testing.assert_close(cell[:2], torch.tensor([1.0 - 0.1, 2.0 + 0.5]), atol=1e-6, rtol=0)
    torch.testing.assert_close(world[..., 2], Slope().sample(world[..., :2]), atol=1e-6, rtol=0)


class _Cells:
    """A feature CNN stand-in whose features sit on given base-frame points."""

    def __init__(self, points):
        self.points = points

    def cell_points(self, height_map):
        return self.points


def test_a_touchdown_gets_the_evaluations_alignment_metrics():
    """Two kept features at base-frame (0.3, 0) and (0.5, 0) m with weights 0.25 and 0.75; the right foot
    lands at (0.5, 0) (base at the origin, yaw 0): D_attn = 0.25 * 0.2 = 0.05 m, D_peak = 0, A_peak = 0.75,
    H = -(0.25 ln 0.25 + 0.75 ln 0.75)."""
    cells = torch.tensor([[[0.3, 0.0, 0.0], [0.5, 0.0, 0.0], [9.0, 9.0, 0.0]]])
    attention = {"local_indices": torch.tensor([[0, 1]]), "local_weights": torch.tensor([[0.25, 0.75]])}
    obs = TensorDict({"touchdown": torch.tensor([[False, True]]), "base_pos_w": torch.zeros(1, 3),
                      "base_yaw": torch.zeros(1),
                      "foot_pos_w": torch.tensor([[[0.0, 0.1, 0.0], [0.5, 0.0, 0.02]]])}, batch_size=[1])
    left, right = touchdown_footholds(attention, torch.zeros(1, 3, 3, 3), obs, _Cells(cells))
    assert left is None and right.foot == 1
    np.testing.assert_allclose(right.pos, [0.5, 0.0, 0.02])
    entropy = -(0.25 * math.log(0.25) + 0.75 * math.log(0.75))
    expected = {"D_attn": 0.05, "D_peak": 0.0, "A_peak": 0.75, "H": entropy, "N_eq": math.exp(entropy)}
    assert right.metrics == pytest.approx(expected, abs=1e-6)
    obs["touchdown"] = torch.tensor([[False, False]])
    assert touchdown_footholds(attention, torch.zeros(1, 3, 3, 3), obs, _Cells(cells)) == [None, None]


def test_global_weights_run_from_the_low_to_the_high_colour():
    np.testing.assert_array_equal(weight_colors(np.array([0.0, 0.5, 1.0]) * 0.2),
                                  [[60, 30, 90], [158, 122, 45], [255, 215, 0]])  # halfway, rounded to even


def test_the_terrain_patch_is_the_height_grids_surface():
    """Every vertex is a grid point; every triangle's centre lies on the surface HeightGrid.sample (MuJoCo's
    triangulation, tested against mj_ray) gives there, so the patch splits squares along MuJoCo's diagonal."""
    rng = np.random.default_rng(0)
    grid = HeightGrid(rng.uniform(-0.2, 0.2, (40, 30)), resolution=0.05, origin=(-1.0, -0.5))
    patch = terrain_patch(grid, (0.0, 0.2), half_size=0.5, spacing=0.05)
    i = np.round((patch.vertices[:, 0] - grid.origin[0]) / grid.resolution).astype(int)
    j = np.round((patch.vertices[:, 1] - grid.origin[1]) / grid.resolution).astype(int)
    np.testing.assert_allclose(patch.vertices[:, 2], grid.heights[i, j], atol=1e-6)
    assert patch.vertices[:, 0].min() <= -0.5 + 1e-6 and patch.vertices[:, 0].max() >= 0.5 - 1e-6
    centres = patch.vertices[patch.faces].mean(axis=1)
    surface = grid.sample(torch.as_tensor(centres[:, :2], dtype=torch.float64)).numpy()
    np.testing.assert_allclose(centres[:, 2], surface, atol=1e-5)
    corner = patch.vertices[patch.faces]
    normals = np.cross(corner[:, 1] - corner[:, 0], corner[:, 2] - corner[:, 0])
    assert (normals[:, 2] > 0).all()  # counter-clockwise seen from above: the faces look up
    squares = np.floor(centres[:, 0]) + np.floor(centres[:, 1])
    np.testing.assert_array_equal(patch.light, squares % 2 == 0)
    assert patch.light.any() and not patch.light.all()
    flat = terrain_patch(None, (3.0, -2.0), half_size=1.0, spacing=0.25)
    assert flat.vertices.shape == (81, 3) and not flat.vertices[:, 2].any()
    np.testing.assert_allclose(flat.vertices[:, :2].min(0), [2.0, -3.0])


def test_robot_meshes_posed_by_their_bodies_sit_where_mujoco_has_the_geoms(flat_env):
    model = flat_env.backend.model
    data = mujoco.MjData(model)
    data.qpos[:] = flat_env.backend.qpos[0].double().numpy()
    data.qpos[3:7] = [0.9, 0.1, -0.3, 0.3]  # a tilted base, so the rotations matter
    data.qpos[7:] += 0.2
    mujoco.mj_forward(model, data)
    geoms = visual_geoms(model, max_faces=300)
    assert len(geoms) == 35  # the G1's visual meshes (group 2); the collision shapes (group 3) stay hidden
    for g in geoms:
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, data.xquat[g.body])
        geom_pos = data.xpos[g.body] + rot.reshape(3, 3) @ g.pos
        gid = next(k for k in range(model.ngeom) if model.geom_bodyid[k] == g.body
                   and np.allclose(model.geom_pos[k], g.pos) and model.geom_group[k] == 2)
        np.testing.assert_allclose(geom_pos, data.geom_xpos[gid], atol=1e-9)
        assert g.faces.max() < len(g.vertices)
    # Decimated: quadric decimation stops early on some of these meshes, but the whole drops below 8 %.
    assert sum(len(g.faces) for g in geoms) < 0.08 * model.nmeshface


class _FakeSession:
    """What run_loop reads of a session: dt, step(), step_count, frame(), touchdown."""

    def __init__(self, touchdown_at=None):
        self.env = type("Env", (), {"dt": 0.02})()
        self.step_count, self.touchdown_at = 0, touchdown_at

    def step(self):
        self.step_count += 1

    @property
    def touchdown(self):
        return self.step_count == self.touchdown_at

    def frame(self):
        return self.step_count


class _FakeViewer:
    def __init__(self):
        self.frames = []

    def show(self, frame, status):
        self.frames.append((frame, status))

    def is_open(self):
        return True

    def close(self):
        pass


class _FakeClock:
    def __init__(self, stop_after, controls):
        self.t, self.stop_after, self.controls = 0.0, stop_after, controls

    def __call__(self):
        return self.t

    def sleep(self, seconds):
        self.t += max(seconds, 1e-3)
        if self.t >= self.stop_after:
            self.controls.stop.set()


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0])
def test_the_loop_runs_speed_times_real_time(speed):
    """1 s of clock at 50 policy steps per simulated second: 50 * speed steps, at most 30 frames."""
    session, viewer, controls = _FakeSession(), _FakeViewer(), Controls(speed=speed)
    clock = _FakeClock(1.0, controls)
    run_loop(session, viewer, controls, clock=clock, sleep=clock.sleep)
    assert abs(session.step_count - 50 * speed) <= 2
    assert 20 <= len(viewer.frames) <= 31


def test_the_loop_pauses_steps_once_and_stops_at_touchdowns_and_max_steps():
    session, viewer, controls = _FakeSession(), _FakeViewer(), Controls(paused=True)
    clock = _FakeClock(0.5, controls)
    controls.request(lambda s: setattr(controls, "single_steps", 2))
    run_loop(session, viewer, controls, clock=clock, sleep=clock.sleep)
    assert session.step_count == 2 and viewer.frames[-1][1].paused
    controls = Controls()
    controls.request(lambda s: (_ for _ in ()).throw(ValueError("no such tile")))
    assert run_loop(session, viewer, controls, max_steps=7) == 7 and controls.message == "no such tile"
    controls, session = Controls(), _FakeSession(touchdown_at=4)
    controls.pause_at_touchdown = True
    clock = _FakeClock(0.5, controls)
    run_loop(session, viewer, controls, clock=clock, sleep=clock.sleep)
    assert session.step_count == 4 and controls.paused
    with pytest.raises(ValueError, match="speed must be > 0"):
        Controls(speed=0.0)


def test_a_session_frame_is_the_backends_state_and_the_probes_attention():
    from glad_rl.eval.attention_probe import AttentionProbe
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy
    from glad_rl.viewer.session import PlaySession

    policy = load_policy(SHIPPED)
    session = PlaySession(checkpoint_env_config(SHIPPED), policy, AttentionProbe(policy), "flat")
    try:
        for _ in range(5):
            session.step()
        frame = session.frame()
        pelvis = session.env.backend.model.body("pelvis").id
        np.testing.assert_allclose(frame.body_pos[pelvis], frame.base_pos, atol=1e-6)  # the free joint's body
        np.testing.assert_allclose(frame.qpos, session.env.backend.qpos[0].numpy(), atol=1e-6)
        assert frame.step == 5 and frame.ground_z == 0.0 and frame.reward_terms
        att = frame.attention
        assert att.map_points.shape == (33 * 21, 3) and att.cell_points.shape == (187, 3)
        every_second = att.map_points.reshape(33, 21, 3)[::2, ::2].reshape(-1, 3)  # the CNN's stride 2
        np.testing.assert_array_equal(att.cell_points, every_second)
        np.testing.assert_allclose(att.map_points[:, 2], 0.0, atol=1e-6)  # flat ground; stage 1: no map noise
        assert att.global_weights.sum() == pytest.approx(1.0, abs=1e-5)
        assert len(att.local_indices) == session.probe.encoder.k
        session.hold_command((0.3, 0.0, -0.2))
        # before the next step the policy's input is still the old command; a viewer's controls start from
        # the held one (glad-play --command), so nudging one axis keeps the others
        assert not np.allclose(session.frame().command, [0.3, 0.0, -0.2])
        np.testing.assert_allclose(session.controls_command(), [0.3, 0.0, -0.2])
        session.push((1.0, 0.0))
        session.step()
        np.testing.assert_allclose(session.frame().command, [0.3, 0.0, -0.2])
        assert session.frame().base_vel[0] > 0.5  # the push: forward, in the robot's heading frame
        with pytest.raises(ValueError, match=r"\(level 10, type 0\) is outside the layout's 10 levels x 9"):
            session.set_terrain("layout", 10)  # refused before the layout is built
        with pytest.raises(ValueError, match="unknown terrain 'e'"):
            session.set_terrain("e")
    finally:
        session.close()


# -- the command line ----------------------------------------------------------------------------------------
def refusal(argv, capsys) -> str:
    with pytest.raises(SystemExit) as exit_info:
        play.main(argv)
    err = capsys.readouterr().err
    assert exit_info.value.code == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    return err


def test_bad_input_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    garbage = tmp_path / "random.pt"
    garbage.write_bytes(bytes(range(256)) * 8)
    browser = ["--viewer", "browser", "--port", "0"]
    assert "is not a glad_rl checkpoint" in refusal(["--checkpoint", str(garbage), *browser], capsys)
    assert "does not exist" in refusal(["--checkpoint", str(tmp_path / "absent.pt"), *browser], capsys)
    assert "invalid choice: 'e'" in refusal(["--agent", "zero", "--terrain", "e"], capsys)
    assert "--agent policy needs --checkpoint" in refusal([], capsys)
    err = refusal(["--agent", "zero", "--type", "lava", *browser], capsys)
    assert "--type 'lava' is not a tile type of the stage-1 layout" in err
    assert "--level 10: the layout has levels 0..9" in refusal(["--agent", "zero", "--level", "10", *browser],
                                                                capsys)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        err = refusal(["--agent", "zero", "--viewer", "browser", "--port", str(port)], capsys)
    assert f"port {port} on 127.0.0.1 is in use" in err
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert "no display (DISPLAY and WAYLAND_DISPLAY are unset)" in refusal(["--agent", "zero", "--viewer",
                                                                             "native"], capsys)
    monkeypatch.setenv("DISPLAY", ":97")  # no X server there
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    assert "display ':97': GLFW cannot start on this display" in refusal(["--agent", "zero", "--viewer",
                                                                          "native"], capsys)


def test_help_is_fast_it_imports_neither_torch_nor_mujoco_nor_viser():
    code = ("import sys\nfrom glad_rl.commands import play\ntry:\n    play.main(['--help'])\n"
            "except SystemExit:\n    pass\nprint(sorted({'torch', 'mujoco', 'viser'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "--viewer {auto,native,browser}" in out and out.strip().splitlines()[-1] == "[]"


def test_the_readmes_command_lines_parse():
    readme = (ROOT / "README.md").read_text()
    lines = [line.split("#")[0] for line in readme.splitlines() if line.strip().startswith("glad-play ")]
    assert len(lines) >= 3
    for line in lines:
        play._parser("glad-play").parse_args(shlex.split(line)[1:])  # SystemExit on a bad flag


def test_the_server_outlives_its_pages_and_ctrl_c_stops_it_cleanly(capsys):
    """The command itself on this process's main thread: a page fetched and its websocket closed leave it
    serving; a real SIGINT ends it with status 130 and one line, no traceback."""
    import viser
    from websockets.sync.client import connect

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    url, seen = f"http://127.0.0.1:{port}", {}

    def visit_then_interrupt():
        try:
            deadline = time.monotonic() + 120
            while "page" not in seen and time.monotonic() < deadline:
                try:
                    with urllib.request.urlopen(url, timeout=5) as page:
                        seen["page"] = page.status, page.read(2000).lower()
                except OSError:
                    time.sleep(0.2)
            protocol = f"viser-v{viser.__version__}"
            with connect(url.replace("http", "ws"), subprotocols=[protocol], open_timeout=30):
                pass  # a page that opens and closes
            time.sleep(1.0)
            with urllib.request.urlopen(url, timeout=30) as page:
                seen["again"] = page.status
        finally:
            os.kill(os.getpid(), signal.SIGINT)  # whatever happened, the command must stop

    visitor = threading.Thread(target=visit_then_interrupt, daemon=True)
    visitor.start()
    status = play.main(["--agent", "zero", "--viewer", "browser", "--port", str(port), "--speed", "0.2"])
    visitor.join(timeout=30)
    out, err = capsys.readouterr()
    assert status == 130 and "Traceback" not in err, err
    assert seen["page"][0] == 200 and b"<html" in seen["page"][1] and seen["again"] == 200
    assert out.strip().splitlines()[-1] == "glad-play: stopped by Ctrl-C", out
