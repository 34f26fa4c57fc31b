"""CPU MuJoCo backend: a batch of worlds stepped by ``mujoco.rollout`` on a persistent thread pool.

``mujoco.rollout`` takes the full physics state of every env, rolls ``substeps`` steps under a held
ctrl on ``nthread`` scratch ``MjData`` and writes back the state and sensors. The state of record is
therefore one float64 array ``(num_envs, nstate)`` (``mjSTATE_FULLPHYSICS``), not one ``MjData`` per env.
Rollout zeroes ``qacc_warmstart`` when it is not given (and cannot return the final one), so every
policy step starts the solver cold; this keeps results independent of which thread ran which env
(bit-reproducible) at the cost of a few extra solver iterations on the first substep.

Per-env friction and torso mass need per-env models: rollout accepts a list of ``MjModel``. A model copy
holds its own hfield (e.g. 1000 x 1000 float32 = 4 MB), so copies are made only once a call actually
randomises a value (beyond float32 round-off of the model's own), and are shared (one model) otherwise.
"""

from __future__ import annotations

import copy
import os

import mujoco
import numpy as np
import torch
from mujoco import rollout

from glad_rl.envs.backends.base import check_action_delay, check_targets
from glad_rl.envs.robots.g1 import TORSO_BODY, terrain_pair_ids

__all__ = ["MujocoCpuBackend"]


class MujocoCpuBackend:
    """Batched CPU MuJoCo physics implementing :class:`~glad_rl.envs.backends.base.PhysicsBackend`.

    Args:
        model: compiled robot + terrain model (e.g. from ``glad_rl.envs.robots.g1.build_model``).
        num_envs: number of worlds (>= 1).
        substeps: physics steps per :meth:`step` (>= 1).
        device: torch device of the exposed tensors (CPU physics; tensors are copied there).
        nthread: rollout threads; default ``min(num_envs, os.cpu_count())``.
    """

    def __init__(self, model: mujoco.MjModel, num_envs: int, substeps: int,
                 device: str | torch.device = "cpu", nthread: int | None = None,
                 action_delay_substeps: int = 0):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.model = model
        self.num_envs = int(num_envs)
        self.substeps = int(substeps)
        self.action_delay_substeps = check_action_delay(action_delay_substeps, self.substeps)
        self.device = torch.device(device)
        self.nthread = max(1, min(self.num_envs, nthread or os.cpu_count() or 1))
        self._pool = rollout.Rollout(nthread=self.nthread)
        self._datas = [mujoco.MjData(model) for _ in range(self.nthread)]
        self._models: list[mujoco.MjModel] = [model] * self.num_envs
        self._per_env_models = False
        self._scratch = mujoco.MjData(model)

        self._nstate = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._qpos_sl = slice(1, 1 + model.nq)  # FULLPHYSICS = [time, qpos, qvel, act, ...]
        self._qvel_sl = slice(1 + model.nq, 1 + model.nq + model.nv)
        self._state = np.empty((self.num_envs, self._nstate))
        self._state_out = np.empty((self.num_envs, self.substeps, self._nstate))
        self._sensor_out = np.empty((self.num_envs, self.substeps, model.nsensordata))
        self._sensordata = np.empty((self.num_envs, model.nsensordata))
        self._diverged = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._ctrl = np.zeros((self.num_envs, self.substeps, model.nu))

        self._terrain_pairs = terrain_pair_ids(model)
        self._base_friction = model.pair_friction[self._terrain_pairs, 0].copy()
        self._torso_id = model.body(TORSO_BODY).id
        self._base_torso_mass = float(model.body_mass[self._torso_id])

        # Initial state: the model's qpos0 at rest, everywhere.
        mujoco.mj_resetData(model, self._scratch)
        mujoco.mj_getState(model, self._scratch, self._state[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        self._state[1:] = self._state[0]
        self._forward_into(np.arange(self.num_envs))
        self._refresh_tensors()

    # -- state -------------------------------------------------------------------------------------
    @property
    def qpos(self) -> torch.Tensor:
        return self._qpos

    @property
    def qvel(self) -> torch.Tensor:
        return self._qvel

    @property
    def sensordata(self) -> torch.Tensor:
        return self._sensors

    @property
    def diverged(self) -> torch.Tensor:
        """(num_envs,) bool: MuJoCo flagged the world unstable during the last :meth:`step`.

        MuJoCo C does not propagate NaNs: on a bad qpos/qvel/qacc it resets that ``MjData`` to
        ``qpos0`` (time 0) with a warning, and rollout stops stepping it. A world whose time did not
        advance by ``substeps * timestep`` was reset that way.
        """
        return self._diverged

    def _refresh_tensors(self) -> None:
        def to_torch(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a.astype(np.float32)).to(self.device)

        self._qpos = to_torch(self._state[:, self._qpos_sl])
        self._qvel = to_torch(self._state[:, self._qvel_sl])
        self._sensors = to_torch(self._sensordata)

    # -- stepping ----------------------------------------------------------------------------------
    def step(self, ctrl: torch.Tensor, held: torch.Tensor | None = None) -> None:
        """Advance ``substeps`` steps holding ``ctrl`` (num_envs, nu) position targets (rad); the first
        ``action_delay_substeps`` hold ``held`` instead when given (:class:`PhysicsBackend`)."""
        check_targets(ctrl, held, (self.num_envs, self.model.nu))
        self._ctrl[:] = ctrl.detach().to("cpu", torch.float64).numpy()[:, None, :]
        d = self.action_delay_substeps
        if d and held is not None:  # rollout takes a control per substep
            self._ctrl[:, :d] = held.detach().to("cpu", torch.float64).numpy()[:, None, :]
        self._pool.rollout(self._models, self._datas, self._state, self._ctrl, skip_checks=True,
                           nstep=self.substeps, state=self._state_out, sensordata=self._sensor_out)
        expected_time = self._state[:, 0] + self.substeps * self.model.opt.timestep
        self._state[:] = self._state_out[:, -1]
        diverged = np.abs(self._state[:, 0] - expected_time) > 0.5 * self.model.opt.timestep
        self._diverged = torch.from_numpy(diverged).to(self.device)
        self._sensordata[:] = self._sensor_out[:, -1]
        self._refresh_tensors()

    def _masked_rows(self, env_mask: torch.Tensor) -> np.ndarray:
        """Indices of the envs set in ``env_mask`` (num_envs,)."""
        mask = env_mask.detach().to("cpu").numpy().astype(bool).reshape(-1)
        if mask.shape != (self.num_envs,):
            raise ValueError(f"env_mask must have shape ({self.num_envs},), got {tuple(env_mask.shape)}")
        return np.flatnonzero(mask)

    def set_state(self, env_mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite masked envs' qpos/qvel, zero their time/act, and recompute their sensors."""
        idx = self._masked_rows(env_mask)
        if idx.size == 0:
            return
        qpos_np = qpos.detach().to("cpu", torch.float64).numpy()
        qvel_np = qvel.detach().to("cpu", torch.float64).numpy()
        self._state[idx] = 0.0
        self._state[idx, self._qpos_sl] = qpos_np[idx]
        self._state[idx, self._qvel_sl] = qvel_np[idx]
        self._forward_into(idx)
        self._refresh_tensors()

    def set_qvel(self, env_mask: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite masked envs' qvel (num_envs, nv) only; sensors catch up at the next :meth:`step`."""
        idx = self._masked_rows(env_mask)
        if idx.size == 0:
            return
        self._state[idx, self._qvel_sl] = qvel.detach().to("cpu", torch.float64).numpy()[idx]
        self._refresh_tensors()

    def _forward_into(self, idx: np.ndarray) -> None:
        # Per-env loop over the reset envs only (resets are rare); the step path has no Python per env.
        d = self._scratch
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        for i in idx:
            m = self._models[i]
            mujoco.mj_resetData(m, d)
            mujoco.mj_setState(m, d, self._state[i], full)
            mujoco.mj_forward(m, d)
            mujoco.mj_getState(m, d, self._state[i], full)
            self._sensordata[i] = d.sensordata

    # -- per-env parameters ------------------------------------------------------------------------
    def _ensure_per_env_models(self) -> None:
        if not self._per_env_models:
            self._models = [copy.copy(self.model) for _ in range(self.num_envs)]
            self._per_env_models = True

    def _check_per_env(self, name: str, values: torch.Tensor) -> np.ndarray:
        v = values.detach().to("cpu", torch.float64).numpy().reshape(-1)
        if v.shape != (self.num_envs,):
            raise ValueError(f"{name} must have shape ({self.num_envs},), got {tuple(values.shape)}")
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise ValueError(f"{name} must be finite and > 0, got {v}")
        return v

    def set_friction(self, friction: torch.Tensor) -> None:
        """Sliding friction (num_envs,) of every robot–terrain contact pair (pairs override geom friction)."""
        f = self._check_per_env("friction", friction)
        if not self._per_env_models and np.allclose(f[:, None], self._base_friction[None], rtol=1e-6, atol=0):
            return
        self._ensure_per_env_models()
        for m, fi in zip(self._models, f, strict=True):
            if m.pair_friction[self._terrain_pairs[0], 0] != fi:
                m.pair_friction[self._terrain_pairs, :2] = fi

    def set_torso_mass(self, mass_kg: torch.Tensor) -> None:
        """Mass (num_envs,) kg of the torso body (inertia unchanged).

        Changed models get ``mj_setConst`` so mass-derived constants (subtree masses, inverse weights
        that scale contact softness) follow, as ``mujoco_warp.set_const`` does in the Warp backend.
        """
        mass = self._check_per_env("mass_kg", mass_kg)
        if not self._per_env_models and np.allclose(mass, self._base_torso_mass, rtol=1e-6, atol=0):
            return
        self._ensure_per_env_models()
        for m, mi in zip(self._models, mass, strict=True):
            if m.body_mass[self._torso_id] != mi:
                m.body_mass[self._torso_id] = mi
                mujoco.mj_setConst(m, self._scratch)

    def close(self) -> None:
        """Shut the rollout thread pool down."""
        self._pool.close()
