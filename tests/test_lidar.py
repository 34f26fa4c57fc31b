"""The simulated Mid-360, the elevation mapper and the perception stage: known answers on small scenes.

One scene serves most tests: a 6 m room (2 m walls) with its floor at 0.3 m, a 12 cm step 0.95 m from the
robot both ahead (+x) and to its left (+y), a 0.5 m box 0.75 m behind it (-x: seen by a robot turned
round), and a 1 m pit beyond y = -1.2 m.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from glad_rl.deploy.lidar import se3
from glad_rl.deploy.lidar.mapping import ElevationMapper, MappingConfig
from glad_rl.deploy.lidar.mid360 import (
    MOUNT_RPY,
    MOUNT_XYZ,
    Mid360,
    Mid360Spec,
    lidar_scene_model,
    sensor_pose,
)
from glad_rl.deploy.lidar.perception import LidarMapping, Recording, SimulatedLidar, base_pose, map_recording
from glad_rl.envs.config import MapConfig
from glad_rl.envs.elevation_map import ElevationMap, map_grid_xy_b
from glad_rl.envs.robots import g1
from glad_rl.envs.terrain import HeightGrid
from glad_rl.modules import fill_map_holes

FLOOR, STEP, STEP_X, BOX_TOP, PIT_Y = 0.3, 0.12, 0.95, 0.5, -1.2
RES = 0.025


def _scene_grid() -> HeightGrid:
    n = 241  # 6 m at 2.5 cm, centred on the origin
    x = -3.0 + RES * np.arange(n)
    gx, gy = np.meshgrid(x, x, indexing="ij")
    h = np.full((n, n), FLOOR)
    raised = ((gx >= STEP_X - 1e-9) & (np.abs(gy) <= 0.6)) | ((gy >= STEP_X - 1e-9) & (np.abs(gx) <= 0.6))
    h[raised] = FLOOR + STEP  # the ramp runs from 0.925 to 0.95 m
    h[(gx >= -0.80 - 1e-9) & (gx <= -0.75 + 1e-9) & (np.abs(gy) <= 0.2 + 1e-9)] = FLOOR + BOX_TOP
    h[gy < PIT_Y - 1e-9] = FLOOR - 1.0
    h[:4], h[-4:], h[:, :4], h[:, -4:] = FLOOR + 2.0, FLOOR + 2.0, FLOOR + 2.0, FLOOR + 2.0
    return HeightGrid(h, RES, (-3.0, -3.0))


@pytest.fixture(scope="module")
def scene():
    grid = _scene_grid()
    model, mask = lidar_scene_model(grid)
    return grid, model, mask


def _standing(model, x=0.0, y=0.0, yaw=0.0, ground=FLOOR) -> mujoco.MjData:
    data = mujoco.MjData(model)
    data.qpos[:] = g1.STAND_QPOS
    data.qpos[:3] = (x, y, g1.STAND_BASE_HEIGHT + ground)
    data.qpos[3:7] = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
    mujoco.mj_forward(model, data)
    return data


def _map(model, mask, data, seconds, noise=False, mixed=False, config=None) -> ElevationMapper:
    """A mapper fed ``seconds`` of scan in 20 ms packets from the true sensor pose."""
    sensor = Mid360(model, mask, noise=noise, mixed_pixels=mixed)
    mapper = ElevationMapper(config)
    pose = sensor_pose(model, data)
    for k in range(int(round(seconds / 0.02))):
        mapper.fuse(sensor.scan(data, 0.02 * (k + 1), 0.02).points, pose, 0.02 * (k + 1))
    return mapper


def test_mount_is_unitrees_upside_down_mid360_on_the_torso(scene):
    _, model, _ = scene
    data = _standing(model, ground=FLOOR)
    pose = sensor_pose(model, data)
    torso = model.body(g1.TORSO_BODY).id
    expect = data.xpos[torso] + data.xmat[torso].reshape(3, 3) @ np.array(MOUNT_XYZ)
    np.testing.assert_allclose(pose[:3, 3], expect, atol=1e-12)
    assert MOUNT_RPY[0] == pytest.approx(math.pi)
    assert pose[2, 2] < -0.99  # its z axis points down: upside down
    assert pose[2, 3] == pytest.approx(FLOOR + 1.226, abs=0.005)  # 1.23 m above the floor standing


def test_pattern_covers_the_field_of_view_at_the_point_rate_and_never_repeats(scene):
    _, model, mask = scene
    spec = Mid360Spec()
    sensor = Mid360(model, mask, spec)
    frame = sensor.pattern(0, int(spec.point_rate_hz / spec.frame_rate_hz))
    assert frame.shape == (20_000, 3)
    elevation = np.degrees(np.arcsin(frame[:, 2]))
    azimuth = np.degrees(np.arctan2(frame[:, 1], frame[:, 0]))
    assert elevation.min() >= -7.0 - 1e-9 and elevation.max() <= 52.0 + 1e-9
    assert elevation.min() < -6.9 and elevation.max() > 51.9
    assert np.histogram(azimuth, bins=36, range=(-180, 180))[0].min() > 0.8 * 20_000 / 36
    # Non-repetitive: frames fall between each other's beams, so coverage grows with integration time.
    def coverage(frames: int) -> int:
        d = sensor.pattern(0, 20_000 * frames)
        cells = np.floor(np.degrees([np.arctan2(d[:, 1], d[:, 0]), np.arcsin(d[:, 2])]) / 0.5)
        return np.unique(cells, axis=1).shape[1]
    assert coverage(2) > 1.5 * coverage(1) and coverage(10) > 1.4 * coverage(2)
    # Not a grid: elevations take (almost) as many distinct values as there are beams.
    assert len(np.unique(np.round(elevation, 3))) > 10_000


def test_no_ray_hits_the_robot(scene):
    _, model, mask = scene
    data = _standing(model)
    directions = Mid360(model, mask).pattern(0, 20_000)
    _, geomid, _ = Mid360(model, mask, noise=False).measure(data, directions)
    hit = geomid[geomid >= 0]
    assert len(hit) > 10_000 and (model.geom_bodyid[hit] == 0).all()
    assert (model.geom_group[hit] == g1.RAY_GROUP).all()
    # Not vacuous: with every geom group the head and arms are in the way.
    _, geomid_all, _ = Mid360(model, np.ones(6, np.uint8), noise=False).measure(data, directions[::10])
    assert (model.geom_bodyid[geomid_all[geomid_all >= 0]] > 0).sum() > 10


def test_ray_blocks_change_nothing_in_the_physics(scene):
    grid, with_rays, _ = scene
    plain = g1.build_model(grid)
    runs = []
    for model in (plain, with_rays):
        data = _standing(model)
        mujoco.mj_step(model, data, nstep=50)
        runs.append(data.qpos.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def test_blocks_are_exactly_the_grid():
    grid = _scene_grid()
    blocks = grid.blocks()
    covered = np.zeros(grid.shape, int)
    for b in blocks:
        i0 = int(round((b.origin[0] - grid.origin[0]) / RES))
        j0 = int(round((b.origin[1] - grid.origin[1]) / RES))
        np.testing.assert_array_equal(b.heights, grid.heights[i0:i0 + b.shape[0], j0:j0 + b.shape[1]])
        covered[i0:i0 + b.shape[0], j0:j0 + b.shape[1]] += 1
        assert np.ptp(b.heights) <= 0.01 or max(b.shape) <= 17
    assert covered.min() >= 1 and len(blocks) < grid.shape[0] * grid.shape[1] / 256


def test_flat_floor_at_a_known_height_maps_within_the_noise(scene):
    grid, model, mask = scene
    data = _standing(model)
    mapper = _map(model, mask, data, 0.3, noise=True)
    centres = mapper.cell_centres()
    x, y = centres[..., 0], centres[..., 1]
    flat = (np.abs(x) < 0.85) & (np.abs(y) < 0.85) & ~((x > -0.9) & (x < -0.65) & (np.abs(y) < 0.3))
    seen = mapper.valid & flat & (mapper.variance < 0.005)  # measured, not the initial guess
    assert seen.sum() > 200
    err = mapper.height[seen] - FLOOR
    # Mid-360: 2-3 cm (1 sigma) a point; a cell fuses one to dozens of points
    assert np.sqrt(np.mean(err**2)) < 0.02 and abs(err.mean()) < 0.01 and np.abs(err).max() < 0.09


@pytest.mark.parametrize("yaw", [0.0, math.pi / 2])
def test_step_edge_lands_in_the_envs_cell(scene, yaw):
    """A 12 cm step 0.95 m ahead (facing +x or +y): the LiDAR map has it in the same cell as the env's
    ElevationMap on the true ground, with the same axes and cell order."""
    grid, model, mask = scene
    data = _standing(model, yaw=yaw)
    mapper = _map(model, mask, data, 0.5)
    pose = base_pose(data)
    lidar = mapper.policy_map(pose)
    cfg = MapConfig()
    truth = ElevationMap(cfg, grid, torch.device("cpu"))(torch.tensor(pose[None, :3, 3], dtype=torch.float32),
                                                         torch.tensor([yaw], dtype=torch.float32))[0].numpy()
    np.testing.assert_array_equal(lidar[..., :2], map_grid_xy_b(cfg).numpy())
    mid = FLOOR + STEP / 2 - pose[2, 3]
    rows = slice(27, 33)  # x from 0.75 to 1.0 m ahead: in view
    valid = np.isfinite(lidar[rows, :, 2])
    assert valid.all(0).sum() >= 15  # columns seen all along
    edge_truth = np.argmax(truth[rows, :, 2] > mid, axis=0)
    edge_lidar = np.argmax(lidar[rows, :, 2] > mid, axis=0)
    cols = valid.all(0)
    assert (edge_truth[cols] == 4).all()  # row 31: x = 0.95 m
    np.testing.assert_array_equal(edge_lidar[cols], edge_truth[cols])
    # Heights agree to a millimetre away from the edge; the two cells either side of it hold points of
    # the hfield's one-cell ramp as well, within the mapper's multi-height window.
    z, z_true = lidar[rows, :, 2], truth[rows, :, 2]
    away = valid & ~np.isin(np.arange(6), [3, 4])[:, None]
    np.testing.assert_allclose(z[away], z_true[away], atol=1e-3)
    assert np.abs(z - z_true)[valid].max() < STEP / 3


def test_box_shadow_becomes_holes_that_fill_from_neighbours(scene):
    _, model, mask = scene
    data = _standing(model, yaw=math.pi)  # facing -x: the box is 0.75-0.80 m ahead
    mapper = _map(model, mask, data, 0.5)
    hmap = mapper.policy_map(base_pose(data))
    x, y, z = hmap[..., 0], hmap[..., 1], hmap[..., 2]
    base_z = base_pose(data)[2, 3]
    shadow = (x > 0.85) & (np.abs(y) < 0.15)  # behind the box, seen over its top only beyond 1.3 m
    beside = (x > 0.75) & (np.abs(y) > 0.3)
    assert np.isnan(z[shadow]).all()
    assert np.isfinite(z[beside]).all() and np.allclose(z[beside], FLOOR - base_z, atol=1e-3)
    box = (x > 0.76) & (x < 0.79) & (np.abs(y) < 0.15)
    assert np.allclose(z[box], FLOOR + BOX_TOP - base_z, atol=1e-3)
    filled = fill_map_holes(torch.from_numpy(hmap), torch.from_numpy(np.isfinite(z))).numpy()
    assert np.isfinite(filled).all()
    lo, hi = FLOOR - base_z, FLOOR + BOX_TOP - base_z
    assert ((filled[..., 2][shadow] >= lo - 1e-6) & (filled[..., 2][shadow] <= hi + 1e-6)).all()
    np.testing.assert_array_equal(filled[np.isfinite(z)], hmap[np.isfinite(z)])


def test_mixed_pixels_only_at_discontinuities(scene):
    grid, model, mask = scene
    data = _standing(model)
    directions = Mid360(model, mask).pattern(0, 40_000)
    plain, _, _ = Mid360(model, mask, noise=False).measure(data, directions)
    mixed_r, _, mixed = Mid360(model, mask, noise=False, mixed_pixels=True).measure(data, directions)
    assert 0 < mixed.sum() < 0.05 * len(mixed)
    np.testing.assert_array_equal(mixed_r[~mixed], plain[~mixed])  # on a single plane: the centre ray's
    pose = sensor_pose(model, data)
    points = se3.transform(pose, directions[mixed] * mixed_r[mixed, None])
    on_surface = grid.sample(torch.tensor(points[:, :2])).numpy()
    off = np.abs(points[:, 2] - on_surface)
    assert (off > 0.05).sum() > 10  # returns in the air at the edges
    lo, hi = FLOOR - 1.0, FLOOR + 2.0
    assert ((points[:, 2] >= lo - 0.01) & (points[:, 2] <= hi + 0.01)).all()  # between the surfaces
    # The plain returns lie on the surface.
    plain_points = se3.transform(pose, directions * np.nan_to_num(plain)[:, None])[np.isfinite(plain)]
    surface = grid.sample(torch.tensor(plain_points[:, :2])).numpy()
    assert np.abs(plain_points[:, 2] - surface).max() < 2e-3


def test_mixed_pixels_leave_a_plane_untouched():
    model, mask = lidar_scene_model(None)
    data = _standing(model, ground=0.0)
    directions = Mid360(model, mask).pattern(0, 20_000)
    plain = Mid360(model, mask, seed=3).measure(data, directions)
    mixed = Mid360(model, mask, seed=3, mixed_pixels=True).measure(data, directions)
    np.testing.assert_array_equal(plain[0], mixed[0])
    assert not mixed[2].any()


# -- the mapper's filter, by hand ---------------------------------------------------------------------

def _one_cell_mapper(**kw) -> ElevationMapper:
    return ElevationMapper(MappingConfig(length_m=1.0, resolution_m=0.1, process_noise=0.0, **kw))


def _down(z: float) -> np.ndarray:
    """A point straight below a sensor at the origin (map frame = sensor frame), at height ``z``."""
    return np.array([[0.0, 0.0, z]])


def test_kalman_update_matches_the_formula():
    cfg = MappingConfig(length_m=1.0, resolution_m=0.1, process_noise=0.0)
    mapper = ElevationMapper(cfg)
    eye = np.eye(4)
    mapper.fuse(_down(-1.00), eye, 0.0)
    var1 = cfg.range_sigma_m**2  # straight down: sigma_p = sigma_r
    assert mapper.height[5, 5] == pytest.approx(-1.0) and mapper.variance[5, 5] == pytest.approx(var1)
    mapper.fuse(_down(-1.02), eye, 0.1)  # a second point 2 cm lower, 1 sigma
    h = (var1 * -1.0 + var1 * -1.02) / (2 * var1)  # (sigma_p^2 h + sigma_h^2 p) / (sigma_p^2 + sigma_h^2)
    assert mapper.height[5, 5] == pytest.approx(h) and mapper.variance[5, 5] == pytest.approx(var1 / 2)
    # Two points of one scan fuse as two updates one after the other.
    batch = ElevationMapper(cfg)
    batch.fuse(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.02]]), eye, 0.0)
    assert batch.height[5, 5] == pytest.approx(h) and batch.variance[5, 5] == pytest.approx(var1 / 2)


def test_outlier_only_inflates_the_variance_and_a_wall_keeps_its_top():
    mapper = _one_cell_mapper()
    eye = np.eye(4)
    mapper.fuse(_down(-1.0), eye, 0.0)
    var = mapper.variance[5, 5]
    mapper.fuse(_down(-0.7), eye, 0.1)  # 30 cm off: beyond 3 sigma of the innovation
    assert mapper.height[5, 5] == pytest.approx(-1.0)
    assert mapper.variance[5, 5] == pytest.approx(var + mapper.config.outlier_variance)
    wall = _one_cell_mapper()
    wall.fuse(np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -0.5]]), eye, 0.0)  # one scan, two heights
    assert wall.height[5, 5] == pytest.approx(-0.5)


def test_process_noise_and_the_grid_follow_the_robot():
    mapper = ElevationMapper(MappingConfig(length_m=1.0, resolution_m=0.1, process_noise=1e-3))
    mapper.fuse(_down(-1.0), np.eye(4), 0.0)
    var = mapper.variance[5, 5]
    mapper.fuse(np.zeros((0, 3)), se3.pose(np.eye(3), (0.2, 0.0, 0.0)), 1.0)  # empty scan: map moves only
    assert mapper.valid.sum() == 1 and mapper.valid[3, 5]  # two cells back
    assert mapper.sample(torch.tensor([[0.0, 0.0]])).item() == pytest.approx(-1.0)
    mapper.fuse(np.array([[-0.2, 0.0, -1.0]]), se3.pose(np.eye(3), (0.2, 0.0, 0.0)), 2.0)
    cfg, uz2 = mapper.config, 1.0 / 1.04  # the point is 0.2 m behind and 1 m below the sensor
    var_p = cfg.range_sigma_m**2 * uz2 + 1.04 * math.radians(cfg.angular_sigma_deg) ** 2 * (1 - uz2)
    expect = 1.0 / (1.0 / (var + 2e-3) + 1.0 / var_p)  # 2 s of process noise, then the update
    assert mapper.variance[3, 5] == pytest.approx(expect)
    assert np.isnan(mapper.sample(torch.tensor([[5.0, 0.0]])).item())  # outside the grid


def test_initialisation_fills_a_square_under_the_feet():
    mapper = ElevationMapper()
    mapper.initialize(np.array([[0.04, 0.12, 0.1], [0.04, -0.12, 0.1]]))
    xy = mapper.cell_centres()[mapper.valid]
    assert np.allclose(mapper.height[mapper.valid], 0.1)
    assert np.abs(xy - (0.04, 0.0)).max() <= 0.25 + 1e-9
    assert mapper.valid.sum() == 20 * 21  # x: cell centres -0.2 .. 0.275, y: -0.25 .. 0.25


@pytest.mark.parametrize("bad, match", [
    (dict(points=np.array([[0.0, 0.0, np.nan]])), "NaN or inf"),
    (dict(points=np.zeros((3, 2))), r"\(N, 3\)"),
    (dict(pose=np.diag([1.0, 2.0, 1.0, 1.0])), "not a rigid transform"),
    (dict(pose=se3.pose(np.eye(3), (1.0, 0.0, 0.0))), "jumped 1.000 m"),
    (dict(stamp=-1.0), "not before the last scan"),
])
def test_bad_scans_are_refused(bad, match):
    mapper = _one_cell_mapper()
    mapper.fuse(_down(-1.0), np.eye(4), 0.0)
    before = mapper.height.copy()
    with pytest.raises(ValueError, match=match):
        mapper.fuse(bad.get("points", _down(-1.0)), bad.get("pose", np.eye(4)), bad.get("stamp", 0.1))
    np.testing.assert_array_equal(mapper.height, before)
    assert mapper.fuse(np.zeros((0, 3)), np.eye(4), 0.2) == 0  # an empty scan is legal


def test_pipeline_refuses_a_missing_pose():
    with pytest.raises(ValueError, match="unknown odometry"):
        LidarMapping("fastlio")
    with pytest.raises(ValueError, match="needs initial_pose"):
        LidarMapping("kiss")
    with pytest.raises(ValueError, match="needs t_map_sensor"):
        LidarMapping("given").update(_down(-1.0), 0.0, np.eye(4))
    with pytest.raises(RuntimeError, match="no map yet"):
        LidarMapping("given").latest()


def test_the_mapping_is_the_bridges_map_source():
    """G1Bridge calls its map source each period: None until a packet came, then the newest map, stamped."""
    mapping = LidarMapping("given")
    assert mapping() is None
    first = mapping.update(_down(-1.0), 12.5, np.eye(4), np.eye(4))
    height_map, stamp = mapping()
    assert height_map is first and stamp == 12.5
    second = mapping.update(_down(-1.0), 12.52, np.eye(4), np.eye(4))
    assert mapping()[0] is second and mapping()[1] == 12.52


# -- transforms ---------------------------------------------------------------------------------------

def test_urdf_rpy_and_constant_velocity_extrapolation():
    np.testing.assert_allclose(se3.rpy_matrix(math.pi, 0.0, 0.0), np.diag([1.0, -1.0, -1.0]), atol=1e-15)
    pitch = se3.rpy_matrix(0.0, 0.3, 0.0)
    np.testing.assert_allclose(pitch @ [1.0, 0.0, 0.0], [math.cos(0.3), 0.0, -math.sin(0.3)])
    yaw = se3.rpy_matrix(0.0, 0.0, 0.4)
    np.testing.assert_allclose(se3.so3_exp(se3.so3_log(yaw)), yaw, atol=1e-12)
    a = se3.pose(np.eye(3), (0.0, 0.0, 0.0))
    b = se3.pose(se3.rpy_matrix(0.0, 0.0, 0.1), (0.05, 0.0, 0.0))
    half = se3.extrapolate(a, b, 0.5)  # half a step more: yaw 0.15, 2.5 cm more along b's x axis
    assert se3.yaw_of(half) == pytest.approx(0.15)
    np.testing.assert_allclose(half[:3, 3], [0.05 + 0.025 * math.cos(0.1), 0.025 * math.sin(0.1), 0.0])


# -- the perception stage: online, recorded, KISS-ICP ---------------------------------------------------

def test_recording_replays_to_the_same_map(scene, tmp_path):
    _, model, mask = scene
    data = _standing(model)
    lidar = SimulatedLidar(model, mask, spec=Mid360Spec(point_rate_hz=50_000), record=True, seed=1)
    for k in range(10):
        data.qpos[0] = 0.01 * k  # carried forward
        online = lidar.step(data, 0.02 * (k + 1), 0.02)
    lidar.save(tmp_path / "rec.npz")
    replay = map_recording(Recording.load(tmp_path / "rec.npz"))
    stored, stamp = replay.latest()
    assert stamp == pytest.approx(0.2)
    np.testing.assert_allclose(stored, online, atol=1e-5)  # points are stored as float32
    assert np.isfinite(online[..., 2]).any() and np.isnan(online[..., 2]).any()
    np.savez(tmp_path / "bad.npz", points=np.zeros((1, 3)))
    with pytest.raises(ValueError, match="not a LiDAR recording"):
        Recording.load(tmp_path / "bad.npz")


def test_kiss_icp_holds_still_and_registers_every_tenth_of_a_second(scene):
    _, model, mask = scene
    data = _standing(model)
    lidar = SimulatedLidar(model, mask, odometry="kiss", spec=Mid360Spec(point_rate_hz=100_000))
    for k in range(25):
        lidar.step(data, 0.02 * (k + 1), 0.02)
    odometry = lidar.pipeline.odometry
    assert [round(t, 2) for t, _ in odometry.poses] == [0.1, 0.2, 0.3, 0.4, 0.5]
    drift = np.linalg.norm(odometry.poses[-1][1][:3, 3] - lidar.true_sensor_poses[-1][:3, 3])
    assert drift < 0.05


def test_example_records_a_course_and_maps_the_recording(load_script, tmp_path, capsys):
    load_script("examples/lidar_map_from_recording.py").main(
        ["--simulate", "gap", "--seconds", "0.3", "--point-rate", "20000", "--recording",
         str(tmp_path / "gap.npz"), "--png", str(tmp_path / "map.png")])
    out = capsys.readouterr().out
    assert "15 packets of the gap course" in out and "policy map at 0.30 s" in out and "holes" in out
    assert (tmp_path / "map.png").stat().st_size > 1000
