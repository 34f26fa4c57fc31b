"""MujocoCpuBackend: parity with plain mj_step, masked set_state, per-env friction/mass."""

import mujoco
import numpy as np
import pytest
import torch

from glad_rl.envs.backends import PhysicsBackend, make_backend
from glad_rl.envs.robots import g1


@pytest.fixture(scope="module")
def model():
    return g1.build_model()


def _stand(n, nq):
    return torch.tensor(g1.STAND_QPOS, dtype=torch.float32).expand(n, nq).clone()


def _mj_reference(model, qpos: torch.Tensor, targets: list[list[torch.Tensor]]) -> mujoco.MjData:
    """One MjData from ``qpos`` (nq,) stepped by mj_step through ``targets`` (policy steps x substeps of
    (nu,) ctrl), its warm start cold at each policy step (as rollout does)."""
    d = mujoco.MjData(model)
    d.qpos[:] = qpos.double().numpy()
    mujoco.mj_forward(model, d)
    for step in targets:
        d.qacc_warmstart[:] = 0.0
        for ctrl in step:
            d.ctrl[:] = ctrl.double().numpy()
            mujoco.mj_step(model, d)
    return d


def test_protocol_and_parity_with_mj_step(model):
    n, sub = 3, 5
    b = make_backend("cpu", model, n, sub, nthread=2)
    assert isinstance(b, PhysicsBackend)
    qpos = _stand(n, model.nq)
    qpos[:, 0] = torch.tensor([0.0, 0.1, 0.2])
    b.set_state(torch.ones(n, dtype=torch.bool), qpos, torch.zeros(n, model.nv))
    gen = torch.Generator().manual_seed(0)
    ctrls = [torch.tensor(g1.STAND_JOINT_POS, dtype=torch.float32) + 0.1 * torch.randn(n, 29, generator=gen)
             for _ in range(4)]
    for c in ctrls:
        b.step(c)
    for i in range(n):
        d = _mj_reference(model, qpos[i], [[c[i]] * sub for c in ctrls])
        np.testing.assert_allclose(b.qpos[i].numpy(), d.qpos, atol=1e-5)
        np.testing.assert_allclose(b.qvel[i].numpy(), d.qvel, atol=1e-4)
        np.testing.assert_allclose(b.sensordata[i].numpy(), d.sensordata, atol=1e-3, rtol=1e-5)
    assert b.qpos.dtype == torch.float32 and b.qpos.shape == (n, model.nq)
    b.close()


def test_an_action_delay_holds_the_last_targets_for_the_first_substeps(model):
    """action_delay_substeps=2 of 5: mj_step with ``held`` for two substeps, then ``ctrl`` for three; without
    ``held`` the whole step takes ``ctrl``."""
    n, sub, delay = 2, 5, 2
    b = make_backend("cpu", model, n, sub, nthread=1, action_delay_substeps=delay)
    assert b.action_delay_substeps == delay
    qpos = _stand(n, model.nq)
    b.set_state(torch.ones(n, dtype=torch.bool), qpos, torch.zeros(n, model.nv))
    gen = torch.Generator().manual_seed(1)
    stand = torch.tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
    held, ctrl, last = (stand + 0.3 * torch.randn(n, 29, generator=gen) for _ in range(3))
    b.step(ctrl, held)
    b.step(last)  # no held: all substeps take ``last``
    for i in range(n):
        d = _mj_reference(model, qpos[i], [[held[i]] * delay + [ctrl[i]] * (sub - delay), [last[i]] * sub])
        np.testing.assert_allclose(b.qpos[i].numpy(), d.qpos, atol=1e-5)
        np.testing.assert_allclose(b.qvel[i].numpy(), d.qvel, atol=1e-4)
    with pytest.raises(ValueError, match=r"held must have shape \(2, 29\), got \(2, 28\)"):
        b.step(ctrl, held[:, :28])
    b.close()
    for bad in (-1, 5, True, 1.5):
        with pytest.raises(ValueError, match=rf"action_delay_substeps must be an int in \[0, 5\).* {bad!r}"):
            make_backend("cpu", model, n, sub, action_delay_substeps=bad)


def test_push_through_set_qvel_steps_like_set_state(model):
    """set_qvel writes only the masked envs' velocities, recomputes nothing, and the next step matches a
    push through set_state (rollout starts every policy step from the state alone; set_state here
    re-writes qpos through its float32 view, hence a tolerance, not equality)."""
    n = 3
    mask = torch.tensor([True, False, True])
    pushed = []
    for how in ("set_qvel", "set_state"):
        b = make_backend("cpu", model, n, 2, nthread=1)
        b.set_state(torch.ones(n, dtype=torch.bool), _stand(n, model.nq), torch.zeros(n, model.nv))
        b.step(torch.zeros(n, 29))
        qvel = b.qvel.clone()
        qvel[:, 0] += 1.0
        sensors, untouched = b.sensordata.clone(), b.qvel[1].clone()
        if how == "set_qvel":
            b.set_qvel(mask, qvel)
            assert torch.equal(b.sensordata, sensors) and torch.equal(b.qvel[1], untouched)
            assert torch.equal(b.qvel[mask], qvel[mask])
        else:
            b.set_state(mask, b.qpos, qvel)
        b.step(torch.zeros(n, 29))
        pushed.append((b.qpos.clone(), b.qvel.clone()))
        b.close()
    torch.testing.assert_close(pushed[0][0], pushed[1][0], atol=1e-5, rtol=0)
    torch.testing.assert_close(pushed[0][1], pushed[1][1], atol=1e-4, rtol=0)
    assert (pushed[0][1][mask, 0] - pushed[0][1][1, 0]).abs().min() > 0.5  # the push took


def test_set_state_touches_only_masked_envs(model):
    n = 4
    b = make_backend("cpu", model, n, 2)
    b.set_state(torch.ones(n, dtype=torch.bool), _stand(n, model.nq), torch.zeros(n, model.nv))
    for _ in range(3):
        b.step(torch.zeros(n, 29))
    before = b.qpos.clone()
    new = _stand(n, model.nq)
    new[:, 0] = 5.0
    mask = torch.tensor([True, False, True, False])
    b.set_state(mask, new, torch.zeros(n, model.nv))
    assert torch.equal(b.qpos[~mask], before[~mask])
    assert torch.allclose(b.qpos[mask, 0], torch.tensor(5.0))
    # sensors are recomputed: foot site x follows the base
    lay = g1.SensorLayout.from_model(model)
    assert torch.all(b.sensordata[mask][:, lay.feet_pos][:, 0] > 4.5)


def test_per_env_friction_and_torso_mass(model):
    n = 2
    b = make_backend("cpu", model, n, 1)
    base_mass = float(model.body_mass[model.body(g1.TORSO_BODY).id])
    b.set_torso_mass(torch.full((n,), base_mass))
    assert b._models[0] is b._models[1] is model  # nothing randomised: one shared model
    b.set_friction(torch.tensor([0.5, 1.1]))
    b.set_torso_mass(torch.tensor([base_mass + 2.0, base_mass]))
    m0, m1 = b._models
    assert m0 is not m1 and m0 is not model
    pairs = b._terrain_pairs
    np.testing.assert_allclose(m0.pair_friction[pairs, :2], 0.5)
    np.testing.assert_allclose(m1.pair_friction[pairs, :2], 1.1, rtol=1e-6)
    assert m0.body_mass[model.body(g1.TORSO_BODY).id] == pytest.approx(base_mass + 2.0)
    assert m0.body_subtreemass[0] == pytest.approx(model.body_subtreemass[0] + 2.0)  # mj_setConst ran
    assert np.all(model.pair_friction[pairs, 0] == 1.0)  # host model untouched
    b.step(torch.zeros(n, 29))
    assert torch.isfinite(b.qpos).all()


def test_bad_input(model):
    with pytest.raises(ValueError, match="num_envs"):
        make_backend("cpu", model, 0, 5)
    with pytest.raises(ValueError, match="substeps"):
        make_backend("cpu", model, 1, 0)
    with pytest.raises(ValueError, match="unknown backend"):
        make_backend("bullet", model, 1, 1)
    b = make_backend("cpu", model, 2, 1)
    with pytest.raises(ValueError, match="ctrl must have shape"):
        b.step(torch.zeros(3, 29))
    with pytest.raises(ValueError, match="friction"):
        b.set_friction(torch.tensor([1.0, -1.0]))
    with pytest.raises(ValueError, match="env_mask"):
        b.set_state(torch.ones(3, dtype=torch.bool), torch.zeros(2, model.nq), torch.zeros(2, model.nv))


def test_diverged_flags_mujoco_auto_reset(model):
    n = 2
    b = make_backend("cpu", model, n, 3)
    b.set_state(torch.ones(n, dtype=torch.bool), _stand(n, model.nq), torch.zeros(n, model.nv))
    qvel = torch.zeros(n, model.nv)
    qvel[1, 0] = float("nan")
    b.set_state(torch.tensor([False, True]), b.qpos, qvel)
    b.step(torch.zeros(n, 29))
    assert b.diverged.tolist() == [False, True]
    assert torch.isfinite(b.qpos).all()  # MuJoCo reset the bad world itself
    b.step(torch.zeros(n, 29))
    assert not b.diverged.any()


def test_results_do_not_depend_on_thread_count(model):
    n = 5
    outs = []
    for nthread in (1, 2):
        b = make_backend("cpu", model, n, 3, nthread=nthread)
        b.set_state(torch.ones(n, dtype=torch.bool), _stand(n, model.nq), torch.zeros(n, model.nv))
        gen = torch.Generator().manual_seed(0)
        stand = torch.tensor(g1.STAND_JOINT_POS, dtype=torch.float32)
        for _ in range(3):
            b.step(stand + 0.2 * torch.randn(n, 29, generator=gen))
        outs.append((b.qpos.clone(), b.sensordata.clone()))
    assert torch.equal(outs[0][0], outs[1][0]) and torch.equal(outs[0][1], outs[1][1])
