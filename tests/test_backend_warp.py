"""MujocoWarpBackend on warp's CPU device, held to MujocoCpuBackend (C MuJoCo) on the same inputs.

Tolerances. On the plane both backends generate the same contacts, so the only difference is
arithmetic: float32 (warp) against float64 (C), and the C backend's cold solver start on every
policy step (mujoco.rollout zeroes the warm start) against warp's warm start. Measured over 20
policy steps (0.4 s) of 4 G1s standing under random PD targets: qpos within 3e-6, qvel within
4e-4 rad/s or m/s, contact forces (up to ~800 N) within 3e-2 N. The bounds below give that a 10x
margin; a wrong index, a missed reset or an unapplied parameter moves these by orders of magnitude
more (checked by each test's "has an effect" assertion).

On a height field the backends differ by design: MuJoCo-Warp keeps at most 4 contacts per
convex-geom/hfield pair (``collision_convex.py``: the deepest, the farthest from it, ...), C MuJoCo
keeps every prism contact (up to 50). That changes the contact forces at once, and the motion
drifts apart within tenths of a second (``test_hfield_statistical_agreement`` below states how far).

Warp compiles its kernels on first use (about 1-2 min per model structure on 2 cores, cached on
disk after), so one model and one backend pair is shared by the whole module.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from glad_rl.envs.backends import PhysicsBackend
from glad_rl.envs.backends.mjcpu import MujocoCpuBackend
from glad_rl.envs.backends.mjwarp import MujocoWarpBackend, default_contact_sizes
from glad_rl.envs.robots.g1 import STAND_QPOS, build_model, terrain_pair_ids
from glad_rl.envs.terrain.grid import HeightGrid

pytestmark = pytest.mark.slow

N, SUBSTEPS = 4, 5
QPOS_TOL, QVEL_TOL, SENSOR_TOL = 3e-5, 4e-3, 0.3


@pytest.fixture(scope="module")
def plane_model():
    return build_model(None)


@pytest.fixture(scope="module")
def backends(plane_model):
    warp = MujocoWarpBackend(plane_model, N, SUBSTEPS, device="cpu")
    cpu = MujocoCpuBackend(plane_model, N, SUBSTEPS)
    yield warp, cpu
    cpu.close()


def _initial_state(model, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Standing pose at random xy, 5 mm up, small random velocities: (N, nq), (N, nv) float64.

    Lifted because the standing pose puts the foot capsules exactly on the surface, where float32
    against float64 decides whether a contact is active in the first substep (seen: 1.6e-3 m).
    """
    qpos = torch.tensor(STAND_QPOS, dtype=torch.float64).repeat(N, 1)
    qpos[:, 2] += 0.005
    qpos[:, :2] += torch.rand(N, 2, generator=gen, dtype=torch.float64)
    qvel = 0.1 * torch.randn(N, model.nv, generator=gen, dtype=torch.float64)
    return qpos, qvel


def _random_ctrl(gen: torch.Generator) -> torch.Tensor:
    return torch.tensor(STAND_QPOS[7:]) + 0.2 * torch.randn(N, 29, generator=gen, dtype=torch.float64)


def _reset_both(backends, seed: int):
    gen = torch.Generator().manual_seed(seed)
    qpos, qvel = _initial_state(backends[1].model, gen)
    everyone = torch.ones(N, dtype=torch.bool)
    for b in backends:
        b.set_friction(torch.ones(N))
        b.set_torso_mass(torch.full((N,), float(b.model.body_mass[b.model.body("torso_link").id])))
        b.set_state(everyone, qpos, qvel)
    return gen


def _assert_close(warp, cpu, what: str):
    for name, tol in (("qpos", QPOS_TOL), ("qvel", QVEL_TOL), ("sensordata", SENSOR_TOL)):
        a, b = getattr(warp, name), getattr(cpu, name)
        err = (a - b).abs().max().item()
        assert err < tol, f"{what}: {name} differs by {err:.3g} (tolerance {tol})"


def test_views_are_float32_state_on_device(backends, plane_model):
    warp, _ = backends
    assert warp.qpos.shape == (N, plane_model.nq) and warp.qpos.dtype == torch.float32
    assert warp.qvel.shape == (N, plane_model.nv)
    assert warp.sensordata.shape == (N, plane_model.nsensordata)
    assert warp.qpos.device == torch.device("cpu")
    # Zero-copy: the tensor is the simulator's memory, so a step changes the same tensor object.
    view = warp.qpos
    before = view.clone()
    warp.step(torch.tensor(STAND_QPOS[7:]).repeat(N, 1))
    assert view.data_ptr() == warp.qpos.data_ptr() and not torch.equal(before, view)


def test_step_parity_with_cpu_backend(backends):
    warp, cpu = backends
    gen = _reset_both(backends, seed=0)
    _assert_close(warp, cpu, "after reset")
    for k in range(20):
        ctrl = _random_ctrl(gen)
        for b in backends:
            b.step(ctrl)
        _assert_close(warp, cpu, f"policy step {k}")


def test_action_delay_parity_with_cpu_backend(plane_model):
    """With action_delay_substeps=2 both backends hold the last targets for two substeps alike (the warp
    backend runs them as their own piece of work), and the delay changes the motion."""
    pair = (MujocoWarpBackend(plane_model, N, SUBSTEPS, device="cpu", action_delay_substeps=2),
            MujocoCpuBackend(plane_model, N, SUBSTEPS, action_delay_substeps=2))
    undelayed = MujocoCpuBackend(plane_model, N, SUBSTEPS)
    gen = _reset_both((*pair, undelayed), seed=3)
    held = _random_ctrl(gen)
    for k in range(10):
        ctrl = _random_ctrl(gen)
        for b in pair:
            b.step(ctrl, held)
        undelayed.step(ctrl)
        held = ctrl
        _assert_close(*pair, f"policy step {k}")
    assert (pair[1].qvel - undelayed.qvel).abs().max() > 100 * QVEL_TOL  # the delay has an effect
    for b in pair[1:]:
        b.close()
    undelayed.close()


def test_partial_set_state_parity_and_isolation(backends):
    warp, cpu = backends
    gen = _reset_both(backends, seed=1)
    for _ in range(5):
        ctrl = _random_ctrl(gen)
        for b in backends:
            b.step(ctrl)
    mask = torch.tensor([True, False, True, False])
    qpos, qvel = _initial_state(cpu.model, gen)
    kept = (warp.qpos[~mask].clone(), warp.qvel[~mask].clone(), warp.sensordata[~mask].clone())
    for b in backends:
        b.set_state(mask, qpos, qvel)
    # Unmasked worlds are untouched bit for bit (sensors included), masked ones take the new state.
    assert torch.equal(warp.qpos[~mask], kept[0]) and torch.equal(warp.qvel[~mask], kept[1])
    assert torch.equal(warp.sensordata[~mask], kept[2])
    assert torch.allclose(warp.qpos[mask], qpos[mask].float(), atol=1e-6)
    _assert_close(warp, cpu, "after partial reset")
    for k in range(5):
        ctrl = _random_ctrl(gen)
        for b in backends:
            b.step(ctrl)
        _assert_close(warp, cpu, f"step {k} after partial reset")


def test_push_through_set_qvel_parity(backends):
    """A push is a change of base velocity through set_qvel (no forward pass); both backends respond alike."""
    warp, cpu = backends
    gen = _reset_both(backends, seed=2)
    mask = torch.tensor([False, True, True, False])
    qpos, qvel = cpu.qpos.double().clone(), cpu.qvel.double().clone()
    qvel[:, 0:2] += torch.tensor([1.0, -0.5], dtype=torch.float64)
    sensors = warp.sensordata.clone()
    for b in backends:
        b.set_qvel(mask, qvel)
    assert torch.equal(warp.sensordata, sensors)  # nothing recomputed until the next step
    assert torch.allclose(warp.qvel, torch.where(mask[:, None], qvel, cpu.qvel.double()).float(), atol=1e-6)
    for _ in range(3):
        ctrl = _random_ctrl(gen)
        for b in backends:
            b.step(ctrl)
    _assert_close(warp, cpu, "after push")
    assert (warp.qpos[mask, 0] - qpos[mask, 0]).abs().min() > 0.03  # the push moved the base


def test_friction_parity_and_effect(backends):
    warp, cpu = backends
    friction = torch.tensor([0.2, 0.6, 1.0, 1.4])

    def slide():
        gen = _reset_both(backends, seed=3)
        # Every env starts from env 0's state, sliding forward, and gets env 0's ctrl.
        qpos, qvel = cpu.qpos[:1].double().repeat(N, 1), cpu.qvel[:1].double().repeat(N, 1)
        qvel[:, 0] = 1.5
        for b in backends:
            b.set_friction(friction)
            b.set_state(torch.ones(N, dtype=torch.bool), qpos, qvel)
        for _ in range(5):
            ctrl = _random_ctrl(gen)[:1].repeat(N, 1)
            for b in backends:
                b.step(ctrl)
        return warp.qpos[:, 0].clone()

    x = slide()
    _assert_close(warp, cpu, "with per-env friction")
    # Measured: the more grip, the farther the base pitches forward over the feet (6 mm spread over
    # 0.1 s from mu 0.2 to 1.4), monotone in friction and 200x the tolerance.
    assert (x.diff() > 0).all() and x[3] - x[0] > 100 * QPOS_TOL, f"no friction effect: x {x.tolist()}"


def test_torso_mass_parity_and_effect(backends):
    warp, cpu = backends
    gen = _reset_both(backends, seed=4)
    # Every env starts from env 0's state and gets env 0's ctrl: only the torso mass differs.
    qpos, qvel = cpu.qpos[:1].double().repeat(N, 1), cpu.qvel[:1].double().repeat(N, 1)
    nominal = float(cpu.model.body_mass[cpu.model.body("torso_link").id])
    mass = torch.tensor([nominal - 3.0, nominal, nominal + 3.0, nominal + 6.0])
    for b in backends:
        b.set_torso_mass(mass)
        b.set_state(torch.ones(N, dtype=torch.bool), qpos, qvel)
    for _ in range(10):
        ctrl = _random_ctrl(gen)[:1].repeat(N, 1)
        for b in backends:
            b.step(ctrl)
        _assert_close(warp, cpu, "with per-env torso mass")
    spread = (warp.qpos[3] - warp.qpos[0]).abs().max().item()
    assert spread > 100 * QPOS_TOL, f"torso mass had no visible effect (spread {spread:.3g})"


def test_friction_and_torso_mass_together(backends):
    """Both randomisations at once, in either call order: parity with C MuJoCo, and each has an effect."""
    warp, cpu = backends
    nominal = float(cpu.model.body_mass[cpu.model.body("torso_link").id])
    friction = torch.tensor([0.2, 0.6, 1.0, 1.4])
    mass = torch.tensor([nominal + 3.0, nominal - 1.0, nominal, nominal + 2.0])

    def slide(setters) -> dict[str, torch.Tensor]:
        gen = _reset_both(backends, seed=3)
        qpos, qvel = cpu.qpos[:1].double().repeat(N, 1), cpu.qvel[:1].double().repeat(N, 1)
        qvel[:, 0] = 1.5
        for b in backends:
            for set_value in setters:
                set_value(b)
            b.set_state(torch.ones(N, dtype=torch.bool), qpos, qvel)
        for k in range(5):
            ctrl = _random_ctrl(gen)[:1].repeat(N, 1)
            for b in backends:
                b.step(ctrl)
            _assert_close(warp, cpu, f"friction and torso mass, step {k}")
        return {"warp": warp.qpos.clone(), "cpu": cpu.qpos.clone()}

    def set_friction(b):
        b.set_friction(friction)

    def set_mass(b):
        b.set_torso_mass(mass)

    both = slide((set_friction, set_mass))
    swapped = slide((set_mass, set_friction))
    for name in both:  # the order of the calls does not matter, bit for bit
        assert torch.equal(both[name], swapped[name]), name
    friction_only = slide((set_friction,))["cpu"]
    # The mass changed the motion of envs 0, 1 and 3 (env 2 keeps the nominal mass), far beyond parity.
    moved = (both["cpu"] - friction_only).abs().amax(-1)
    assert moved[2] == 0 and (moved[[0, 1, 3]] > 100 * QPOS_TOL).all(), moved.tolist()


def test_both_backends_implement_the_protocol_and_close_for_good(plane_model):
    cpu = MujocoCpuBackend(plane_model, 1, 1)
    warp = MujocoWarpBackend(plane_model, 1, 1, device="cpu")
    ctrl = torch.tensor(STAND_QPOS[7:])[None]
    for b in (cpu, warp):
        assert isinstance(b, PhysicsBackend)
        b.step(ctrl)
        b.close()
        b.close()  # idempotent
    with pytest.raises(RuntimeError, match="shutdown"):
        cpu.step(ctrl)
    with pytest.raises(RuntimeError, match="closed"):
        warp.step(ctrl)
    with pytest.raises(RuntimeError, match="closed"):
        warp.set_state(torch.ones(1, dtype=torch.bool), warp.qpos, warp.qvel)


@pytest.mark.parametrize("quiet", [False, True])
def test_quiet_warp_hides_the_module_load_lines(quiet):
    """What the recipes call for warp runs: warp prints a line per kernel module it loads (~50 a run), and
    on a machine without CUDA a driver warning; on the CPU the recipes say once that kernels compile."""
    code = ("import torch\nfrom glad_rl.cli import quiet_warp\n"
            + ("quiet_warp('cpu')\n" if quiet else "")
            + "from glad_rl.envs.backends.mjwarp import MujocoWarpBackend\n"
            "from glad_rl.envs.robots.g1 import STAND_QPOS, build_model\n"
            "b = MujocoWarpBackend(build_model(None), 1, 1, device='cpu')\n"
            "b.step(torch.tensor(STAND_QPOS[7:])[None])\nprint('stepped')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    text = out.stdout + out.stderr
    loads = [line for line in text.splitlines() if line.startswith("Module ")]
    assert "stepped" in text
    assert (loads == [] and "initialized" not in text) if quiet else len(loads) > 10, text[-2000:]
    if quiet:
        assert "CUDA driver" not in text and text.count("warp on the CPU: its kernels compile") == 1, text


def test_overflow_is_reported(plane_model):
    warp = MujocoWarpBackend(plane_model, 2, 1, device="cpu", njmax=16)
    qpos = torch.tensor(STAND_QPOS).repeat(2, 1)
    warp.set_state(torch.ones(2, dtype=torch.bool), qpos, torch.zeros(2, plane_model.nv))
    with pytest.warns(RuntimeWarning, match=r"overflow in 2 of 2 worlds.*njmax=16"):
        warp.step(qpos[:, 7:])
    assert warp.overflow_count == 2 and warp.peak_nefc > 16
    assert warp.check_overflow() == 0  # flags were cleared after the report


def test_default_contact_sizes_cover_standing(backends, plane_model):
    warp, _ = backends
    nconmax, njmax = default_contact_sizes(plane_model)
    assert (warp.nconmax, warp.njmax) == (nconmax, njmax)
    assert warp.check_overflow() == 0 and 0 < warp.peak_nefc <= njmax
    assert 0 < warp.peak_nacon <= warp.naconmax


def test_contact_sizes_count_at_most_four_terrain_blocks_per_geom(plane_model):
    """A tiled terrain pairs every collider with every block; the buffers count four blocks per collider
    (where block corners meet), not all of them."""
    heights = np.zeros((91, 91))
    blocks = [HeightGrid(heights[i:i + 31, j:j + 31], 0.05, origin=(i * 0.05, j * 0.05))
              for i in (0, 30, 60) for j in (0, 30, 60)]
    tiled = build_model(blocks)
    nterrain = len(terrain_pair_ids(plane_model))
    assert len(terrain_pair_ids(tiled)) == 9 * nterrain
    nself = plane_model.npair - nterrain
    assert default_contact_sizes(tiled)[0] == 4 * (nself + 4 * nterrain)
    assert default_contact_sizes(plane_model)[0] == 4 * plane_model.npair


def test_bad_input(backends, plane_model):
    warp, _ = backends
    with pytest.raises(ValueError, match="num_envs"):
        MujocoWarpBackend(plane_model, 0, 1, device="cpu")
    with pytest.raises(ValueError, match="substeps"):
        MujocoWarpBackend(plane_model, 1, 0, device="cpu")
    with pytest.raises(ValueError, match="torso_body 'nope'"):
        MujocoWarpBackend(plane_model, 1, 1, device="cpu", torso_body="nope")
    with pytest.raises(ValueError, match="ctrl must have shape"):
        warp.step(torch.zeros(N, 3))
    with pytest.raises(ValueError, match="env_mask"):
        warp.set_state(torch.ones(N), warp.qpos, warp.qvel)
    with pytest.raises(ValueError, match="friction must have shape"):
        warp.set_friction(torch.ones(N + 1))
    with pytest.raises(ValueError, match="mass_kg must have shape"):
        warp.set_torso_mass(torch.ones(2, N))


@pytest.mark.parametrize("missing", ["torch", "warp"])
def test_missing_cuda_says_which_flag(plane_model, monkeypatch, missing):
    """Either library without CUDA (simulated, so this runs on GPU machines too): one error naming both
    ways out."""
    import warp as wp

    monkeypatch.setattr(torch.cuda, "is_available", lambda: missing != "torch")
    monkeypatch.setattr(wp, "is_cuda_available", lambda: missing != "warp")
    with pytest.raises(RuntimeError, match=r"device='cpu'.*--backend cpu"):
        MujocoWarpBackend(plane_model, 1, 1, device="cuda")


@pytest.mark.parametrize("tiled", [False, True])
def test_hfield_statistical_agreement(tiled):
    """On a flat height field the backends' contact sets differ (see module docstring), not the physics.

    Measured (4 G1s standing under random PD targets on a flat 81x81 hfield): the base drifts
    apart by about 1 cm over 20 policy steps, joint angles by about 0.015 rad. Bounds: 3x that. Tiled:
    the same ground as 2 x 2 hfields whose corner is at the origin (the robots spawn in [0, 1]^2 m of it);
    afterwards the pairs with every block take the per-env friction.
    """
    heights = np.zeros((41, 41))
    grid = HeightGrid(heights, 0.05, (-1.0, -1.0))
    blocks = [HeightGrid(heights[i:i + 21, j:j + 21], 0.05, grid.world_xy(i, j))
              for i in (0, 20) for j in (0, 20)]
    model = build_model(blocks if tiled else grid)
    warp, cpu = MujocoWarpBackend(model, N, SUBSTEPS, device="cpu"), MujocoCpuBackend(model, N, SUBSTEPS)
    gen = _reset_both((warp, cpu), seed=5)
    for _ in range(20):
        ctrl = _random_ctrl(gen)
        for b in (warp, cpu):
            b.step(ctrl)
    cpu.close()
    base_err = (warp.qpos[:, :3] - cpu.qpos[:, :3]).abs().max().item()
    joint_err = (warp.qpos[:, 7:] - cpu.qpos[:, 7:]).abs().max().item()
    assert base_err < 0.03 and joint_err < 0.05, (base_err, joint_err)
    assert (cpu.qpos[:, 2] > 0.6).all() and (warp.qpos[:, 2] > 0.6).all()  # both still standing
    pairs = terrain_pair_ids(model)
    assert len(pairs) == (4 if tiled else 1) * 23
    friction = torch.linspace(0.6, 0.9, N)
    expected = friction.view(N, 1, 1).expand(N, len(pairs), 2)
    for b in (warp, cpu):
        b.set_friction(friction)
    torch.testing.assert_close(warp._pair_friction[:, pairs, :2], expected)
    np.testing.assert_allclose([m.pair_friction[pairs, :2] for m in cpu._models], expected.numpy(), rtol=1e-6)
