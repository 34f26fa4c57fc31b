"""G1 model composition: joints, sensors, contact pairs with the terrain, PD gains."""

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


def test_bad_arguments():
    with pytest.raises(ValueError, match="timestep"):
        g1.build_model(timestep=0.0)
    with pytest.raises(ValueError, match="iterations"):
        g1.build_model(iterations=0)
    with pytest.raises(ValueError, match="pd_natural_freq_hz"):
        g1.build_model(pd_natural_freq_hz=-1.0)
