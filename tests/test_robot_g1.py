"""G1 model composition: joints, sensors, contact pairs with the terrain (all, a subset, a tiled terrain),
PD gains."""

import mujoco
import numpy as np
import pytest

from glad_rl.envs.robots import g1
from glad_rl.envs.terrain import HeightGrid


@pytest.fixture(scope="module")
def flat_model():
    return g1.build_model()


def test_joint_order_and_stand_pose(flat_model):
    m = flat_model
    assert m.nu == g1.NUM_JOINTS == 29
    assert [m.actuator(i).name for i in range(m.nu)] == list(g1.JOINT_NAMES)
    # qpos order of the hinge joints is the actuator order (base free joint first).
    assert [m.jnt_qposadr[m.joint(j).id] for j in g1.JOINT_NAMES] == list(range(7, 36))
    assert g1.STAND_QPOS.shape == (m.nq,)
    np.testing.assert_allclose(m.key("knees_bent").qpos, g1.STAND_QPOS)


def test_pd_gains_from_armature(flat_model):
    kp, kd = g1.pd_gains(flat_model)
    knee = g1.JOINT_NAMES.index("left_knee_joint")
    arm = flat_model.dof_armature[flat_model.jnt_dofadr[flat_model.joint("left_knee_joint").id]]
    w = 2 * np.pi * 10.0
    assert kp[knee] == pytest.approx(arm * w**2)
    assert kd[knee] == pytest.approx(4.0 * arm * w)
    np.testing.assert_allclose(flat_model.actuator_gainprm[:, 0], kp)
    np.testing.assert_allclose(flat_model.actuator_biasprm[:, 1], -kp)
    np.testing.assert_allclose(flat_model.actuator_biasprm[:, 2], -kd)
    assert np.all(g1.action_scale(flat_model) > 0)


def test_solver_settings(flat_model):
    assert flat_model.opt.timestep == pytest.approx(0.004)
    assert flat_model.opt.iterations == 10 and flat_model.opt.ls_iterations == 20


def test_every_collider_pairs_with_the_terrain():
    grid = HeightGrid(np.zeros((40, 40)), 0.1, origin=(-2.0, -2.0))
    m = g1.build_model(grid)
    tid = m.geom(g1.TERRAIN_GEOM).id
    assert m.geom_type[tid] == mujoco.mjtGeom.mjGEOM_HFIELD
    partners = {m.geom(int(g)).name for g1_, g2_ in zip(m.pair_geom1, m.pair_geom2, strict=True)
                for g in (g1_, g2_) if tid in (g1_, g2_) and g != tid}
    needed = set(g1.FEET_CONTACT_GEOMS) | set(g1.UNDESIRED_CONTACT_GEOMS) | set(g1.FATAL_CONTACT_GEOMS)
    assert needed <= partners
    assert "floor" not in {m.geom(i).name for i in range(m.ngeom)}


def test_contact_sensors_see_feet_on_the_ground(flat_model):
    m = flat_model
    d = mujoco.MjData(m)
    d.qpos[:] = g1.STAND_QPOS
    d.ctrl[:] = g1.STAND_JOINT_POS
    for _ in range(50):
        mujoco.mj_step(m, d)
    lay = g1.SensorLayout.from_model(m)
    feet = d.sensordata[lay.feet_contact].reshape(2, 4)
    assert np.all(feet[:, 0] >= 1)  # both feet touch
    weight = sum(m.body_mass) * 9.81
    assert np.linalg.norm(feet[:, 1:], axis=-1).sum() == pytest.approx(weight, rel=0.3)
    assert np.all(d.sensordata[lay.fatal_contact] == 0)
    np.testing.assert_allclose(d.sensordata[lay.feet_pos].reshape(2, 3), d.site_xpos[
        [m.site("left_foot").id, m.site("right_foot").id]], atol=0.01)


def _terrain_partners(m) -> dict[str, list[str]]:
    """Robot geom name -> names of the terrain geoms it has an explicit pair with."""
    out: dict[str, list[str]] = {}
    for p in g1.terrain_pair_ids(m):
        a, b = int(m.pair_geom1[p]), int(m.pair_geom2[p])
        robot, terrain = (a, b) if m.geom_bodyid[b] == 0 else (b, a)
        out.setdefault(m.geom(robot).name, []).append(m.geom(terrain).name)
    return out


def _sunk_stand(m) -> mujoco.MjData:
    """The stand pose with the pelvis 0.1 m above the plane: feet, legs, hips, pelvis, wrists and hands in
    the ground (forward pass done)."""
    d = mujoco.MjData(m)
    d.qpos[:] = g1.STAND_QPOS
    d.qpos[2] = 0.1
    mujoco.mj_forward(m, d)
    return d


def test_collider_groups_cover_every_terrain_pair_once():
    groups = [g for geoms in g1.COLLIDER_GROUPS.values() for g in geoms]
    assert len(groups) == len(set(groups)) == 23
    assert set(_terrain_partners(g1.build_model())) == set(groups)
    needed = set(g1.FEET_CONTACT_GEOMS) | set(g1.UNDESIRED_CONTACT_GEOMS) | set(g1.FATAL_CONTACT_GEOMS)
    assert needed == set(groups)


def test_terrain_colliders_drop_the_other_pairs_and_their_contacts():
    legs_and_trunk = ("feet", "shins", "thighs", "hips", "pelvis", "torso", "head")
    full, reduced = g1.build_model(), g1.build_model(terrain_colliders=legs_and_trunk)
    kept = {g for group in legs_and_trunk for g in g1.COLLIDER_GROUPS[group]}
    assert set(_terrain_partners(reduced)) == kept
    # Self-collision pairs and the sensor layout are unchanged.
    assert reduced.npair - len(g1.terrain_pair_ids(reduced)) == full.npair - len(g1.terrain_pair_ids(full))
    assert reduced.nsensordata == full.nsensordata
    assert g1.SensorLayout.from_model(reduced) == g1.SensorLayout.from_model(full)
    lay = g1.SensorLayout.from_model(full)
    hands = [g1.UNDESIRED_CONTACT_GEOMS.index(f"{s}_hand_collision") for s in ("left", "right")]
    pelvis = g1.FATAL_CONTACT_GEOMS.index("pelvis_collision")
    d_full, d_reduced = _sunk_stand(full), _sunk_stand(reduced)
    touching = {reduced.geom(int(c.geom[i])).name for c in d_reduced.contact[:d_reduced.ncon] for i in (0, 1)}
    assert not touching & {"left_hand_collision", "right_hand_collision", "left_wrist_collision"}
    assert np.all(d_full.sensordata[lay.undesired_contact][hands] > 0)
    assert np.all(d_reduced.sensordata[lay.undesired_contact][hands] == 0)  # the hands pass through
    assert d_reduced.sensordata[lay.fatal_contact][pelvis] > 0  # a kept fatal contact still shows


def test_tiled_terrain_pairs_every_collider_with_every_block_and_sensors_see_all():
    """A flat 4 m x 4 m grid split into 2 x 2 blocks: a G1 standing on the point where the four meet feels
    the same ground as on the single grid."""
    heights = np.zeros((81, 81))
    single = HeightGrid(heights, 0.05, origin=(-2.0, -2.0))
    blocks = [HeightGrid(heights[i:i + 41, j:j + 41], 0.05, origin=single.world_xy(i, j))
              for i in (0, 40) for j in (0, 40)]
    tiled = g1.build_model(blocks)
    assert [tiled.geom(g).name for g in range(tiled.ngeom) if tiled.geom_bodyid[g] == 0] == [
        "terrain", "terrain_1", "terrain_2", "terrain_3"]
    partners = _terrain_partners(tiled)
    assert len(partners) == 23 and all(sorted(v) == ["terrain", "terrain_1", "terrain_2", "terrain_3"]
                                       for v in partners.values())
    lay = g1.SensorLayout.from_model(tiled)
    feet = []
    for m in (g1.build_model(single), tiled):
        d = mujoco.MjData(m)
        d.qpos[:] = g1.STAND_QPOS
        d.ctrl[:] = g1.STAND_JOINT_POS
        for _ in range(50):
            mujoco.mj_step(m, d)
        feet.append(d.sensordata[lay.feet_contact].reshape(2, 4))
    assert np.all(feet[1][:, 0] >= 1)
    weight = sum(tiled.body_mass) * 9.81
    assert np.linalg.norm(feet[1][:, 1:], axis=-1).sum() == pytest.approx(weight, rel=0.3)
    np.testing.assert_allclose(feet[1][:, 1:], feet[0][:, 1:], rtol=0.05, atol=5.0)


def test_bad_arguments():
    with pytest.raises(ValueError, match="timestep"):
        g1.build_model(timestep=0.0)
    with pytest.raises(ValueError, match="iterations"):
        g1.build_model(iterations=0)
    with pytest.raises(ValueError, match="pd_natural_freq_hz"):
        g1.build_model(pd_natural_freq_hz=-1.0)
    with pytest.raises(ValueError, match=r"unknown terrain collider group.*'knees'"):
        g1.build_model(terrain_colliders=("feet", "knees"))
    with pytest.raises(ValueError, match=r"\('shins',\).*must include 'feet'"):
        g1.build_model(terrain_colliders=("shins",))
    with pytest.raises(ValueError, match="string 'feet'"):
        g1.build_model(terrain_colliders="feet")
    with pytest.raises(ValueError, match="non-empty sequence"):
        g1.build_model([])
