"""MuJoCo-Warp backend: ``num_envs`` worlds of one model stepped by ``mujoco_warp`` on a GPU (or warp's CPU).

State lives in warp arrays and is exposed to torch as zero-copy views (``wp.to_torch``). On CUDA
the ``substeps`` physics steps of one policy step, and the ``forward`` pass of a reset, are each
captured once in a CUDA graph and replayed; on warp's CPU device there is no graph capture and
the same calls run in a plain loop (this is the device the CI parity tests use).

Per-env friction and torso mass are written into model fields that are allocated per world up
front (``put_model(batch_sizes=...)``), so the graphs, which hold pointers to those arrays, stay
valid and never need recapturing; mass changes also refresh the quantities derived from mass
(``mujoco_warp.set_const``, the counterpart of ``mj_setConst``).

Contact buffers: ``nconmax`` contacts per world on average (pooled: ``naconmax = nconmax *
num_envs``) and ``njmax`` constraint rows per world. Every substep writes overflow flags
(``Data.overflow``) and the peak contact/constraint counts on the device; the host reads them
only every ``overflow_check_every`` policy steps (one small sync), warns with the counts and
adds to :attr:`overflow_count`.
"""

from __future__ import annotations

import math
import warnings

import mujoco
import numpy as np
import torch

from glad_rl.envs.backends.base import check_action_delay, check_targets
from glad_rl.envs.robots.g1 import TORSO_BODY, terrain_pair_ids

try:
    import mujoco_warp as mjw
    import warp as wp
except ImportError as err:  # pragma: no cover - exercised only where the wheels are missing
    raise ImportError(
        "the 'warp' physics backend needs warp-lang and mujoco-warp: "
        "pip install warp-lang==1.19.0 mujoco-warp==4.0.0, or use the CPU backend (--backend cpu)"
    ) from err

__all__ = ["MujocoWarpBackend", "default_contact_sizes"]

# Model fields stored once per world so that mass and pair friction can differ between envs, and the
# fields ``set_const`` derives from body mass (they must be per world too, or every world would
# write its own value into one shared row).
_PER_WORLD_FIELDS = ("pair_friction", "body_mass", "body_subtreemass",
                     "body_invweight0", "dof_invweight0", "tendon_invweight0", "actuator_acc0")

# Data.overflow bits: buffers too small (contacts or constraints dropped: warned, counted), solver
# iteration caps reached (the solution is less converged: counted only), and height-field pairs with
# more than MJ_MAXCONPAIR (50) prisms in contact (counted only: MuJoCo C caps the prism search the same
# way, picking the pair's contacts from the first 50; no buffer size changes it). Fallen robots lying on
# fine height-field cells set the HFIELD bit routinely, with the contact buffers far from full
# (docs/BENCHMARKS.md, "Warp backend benchmarks"), so a warning there would only be noise.
_SOLVER_LIMITS = int(mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS)
_HFIELD_CAP = int(mjw.OverflowType.HFIELD)
_BUFFER_OVERFLOWS = int(mjw.OverflowType.ALL) & ~(_SOLVER_LIMITS | _HFIELD_CAP)

# Peak counters written on the device every substep: total contacts (all worlds), broadphase
# candidates (all worlds), largest constraint-row count of any one world.
_PEAK_NACON, _PEAK_NCOLLISION, _PEAK_NEFC = 0, 1, 2


@wp.kernel
def _track_peaks(nacon: wp.array(dtype=int), ncollision: wp.array(dtype=int), nefc: wp.array(dtype=int),
                 peaks: wp.array(dtype=int)):
    world = wp.tid()
    if world == 0:
        wp.atomic_max(peaks, _PEAK_NACON, nacon[0])
        wp.atomic_max(peaks, _PEAK_NCOLLISION, ncollision[0])
    wp.atomic_max(peaks, _PEAK_NEFC, nefc[world])


# Terrain blocks (hfield geoms) one robot geom can touch at once: four where block corners meet, since
# blocks (tiles, type strips, borders) are wider than any robot geom.
_MAX_TERRAIN_BLOCKS_TOUCHED = 4


def default_contact_sizes(model: mujoco.MjModel, contacts_per_pair: int = 4) -> tuple[int, int]:
    """Contact (``nconmax``, per world on average) and constraint-row (``njmax``, per world) capacity.

    Sized from the model rather than ``mujoco_warp``'s generic heuristic (which gives 192 / 1536
    for the G1 on a height field and makes the solver work on mostly empty rows): every explicit
    contact pair and every geom pair that passes the contype/conaffinity filter may hold
    ``contacts_per_pair`` contacts (a box or capsule on a height-field cell gives up to 4), each
    contact takes ``2 * (condim - 1)`` pyramidal rows (``condim`` rows for an elliptic cone), plus
    one row per limited joint and per equality constraint. A tiled terrain pairs each robot geom with
    every terrain block, but a geom touches at most :data:`_MAX_TERRAIN_BLOCKS_TOUCHED` blocks at once, so
    its terrain pairs count that many times at most. An undersized buffer is never silent: the backend
    warns with the measured peak counts.
    """
    if contacts_per_pair < 1:
        raise ValueError(f"contacts_per_pair must be >= 1, got {contacts_per_pair}")
    geom_pairs = 0
    for i in range(model.ngeom):
        for j in range(i + 1, model.ngeom):
            if model.geom_bodyid[i] == model.geom_bodyid[j]:
                continue
            ci, ai, cj, aj = (model.geom_contype[i], model.geom_conaffinity[i],
                              model.geom_contype[j], model.geom_conaffinity[j])
            geom_pairs += bool((ci & aj) or (cj & ai))
    terrain = terrain_pair_ids(model)
    robot_geom = np.where(model.geom_bodyid[model.pair_geom1[terrain]] == 0, model.pair_geom2[terrain],
                          model.pair_geom1[terrain])
    touched = np.minimum(np.unique(robot_geom, return_counts=True)[1], _MAX_TERRAIN_BLOCKS_TOUCHED).sum()
    npairs = model.npair - len(terrain) + int(touched) + geom_pairs
    condim = int(max(model.pair_dim.max(initial=1), model.geom_condim.max(initial=1)))
    elliptic = model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    rows_per_contact = condim if elliptic else max(2 * (condim - 1), 1)
    nconmax = max(contacts_per_pair * npairs, 8)
    njmax = nconmax * rows_per_contact + int(model.jnt_limited.sum()) + model.neq
    return nconmax, int(math.ceil(njmax / 16) * 16)


def _wp_device(device: torch.device) -> str:
    if device.type == "cpu":
        return "cpu"
    if device.type != "cuda":
        raise ValueError(f"the warp backend runs on 'cuda' or 'cpu' (warp's CPU device), got device={device}")
    if not torch.cuda.is_available() or not wp.is_cuda_available():
        raise RuntimeError(
            f"device={device} asked for the warp backend on CUDA, but no CUDA device is available "
            "to torch and warp: pass device='cpu' to run warp on the CPU, or use --backend cpu"
        )
    return f"cuda:{device.index if device.index is not None else torch.cuda.current_device()}"


class MujocoWarpBackend:
    """``num_envs`` worlds of ``model`` on ``mujoco_warp``; implements :class:`PhysicsBackend`.

    Args:
        model: host model (robot + terrain); copied, not modified.
        num_envs: number of worlds (``nworld``).
        substeps: physics steps per :meth:`step` (the decimation under PD control).
        device: ``"cuda"`` / ``"cuda:i"`` (CUDA graphs) or ``"cpu"`` (warp's CPU device, no graphs).
        nconmax: contacts per world on average; default from :func:`default_contact_sizes`.
        njmax: constraint rows per world; default from :func:`default_contact_sizes`.
        torso_body: name of the body :meth:`set_torso_mass` changes (Menagerie G1: ``torso_link``).
        overflow_check_every: policy steps between host reads of the overflow flags; default 1 on
            the CPU (a read costs nothing there) and 50 (1 s of simulated time at 50 Hz) on CUDA,
            where each read synchronises the host with the GPU.
        action_delay_substeps: the first this many substeps of a :meth:`step` hold the ``held`` targets
            (their own CUDA graph, then the rest's); 0: one graph of all substeps.
    """

    def __init__(self, model: mujoco.MjModel, num_envs: int, substeps: int,
                 device: str | torch.device = "cuda", nconmax: int | None = None, njmax: int | None = None,
                 torso_body: str = TORSO_BODY, overflow_check_every: int | None = None,
                 action_delay_substeps: int = 0):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.device = torch.device(device)
        self._wp_device = wp.get_device(_wp_device(self.device))
        if self.device.type == "cuda" and self.device.index is None:
            self.device = torch.device("cuda", self._wp_device.ordinal)
        torso_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, torso_body)
        if torso_id < 0:
            raise ValueError(f"torso_body {torso_body!r} is not a body of the model")
        default_ncon, default_nj = default_contact_sizes(model)
        self.nconmax = default_ncon if nconmax is None else int(nconmax)
        self.njmax = default_nj if njmax is None else int(njmax)
        if self.nconmax < 1 or self.njmax < 1:
            raise ValueError(f"nconmax and njmax must be >= 1, got nconmax={nconmax}, njmax={njmax}")
        check_every = overflow_check_every or (1 if self.device.type == "cpu" else 50)
        if check_every < 1:
            raise ValueError(f"overflow_check_every must be >= 1, got {overflow_check_every}")

        self.model = model
        self.num_envs = int(num_envs)
        self.substeps = int(substeps)
        self.action_delay_substeps = check_action_delay(action_delay_substeps, self.substeps)
        self.overflow_check_every = int(check_every)
        self._torso_id = torso_id
        pairs = terrain_pair_ids(model).tolist()
        if not pairs:
            raise ValueError("the model has no explicit contact pair with a terrain (world-body) geom; "
                             "set_friction changes the robot-terrain <pair> friction")
        batch = {name: self.num_envs for name in _PER_WORLD_FIELDS if _field_size(model, name) > 0}
        with wp.ScopedDevice(self._wp_device):
            self._m = mjw.put_model(model, batch_sizes=batch)
            # Overflows are reported once, in Python, with counts (below); the kernels' own printf
            # would print once per world and substep.
            self._m.opt.warn_overflow = 0
            self._d = mjw.put_data(model, mujoco.MjData(model), nworld=self.num_envs,
                                   nconmax=self.nconmax, njmax=self.njmax)
            self._peaks = wp.zeros(3, dtype=int)
        d, m = self._d, self._m
        t = wp.to_torch
        self._qpos, self._qvel, self._ctrl = t(d.qpos), t(d.qvel), t(d.ctrl)
        self._sensordata, self._warmstart, self._time = t(d.sensordata), t(d.qacc_warmstart), t(d.time)
        self._overflow, self._peaks_t = t(d.overflow), t(self._peaks)
        self._body_mass, self._pair_friction = t(m.body_mass), t(m.pair_friction)
        self._terrain_pairs = torch.tensor(pairs, device=self.device)

        self._stream = None
        if self.device.type == "cuda":
            # Warp work runs on its own stream (graph capture cannot use torch's legacy default
            # stream) ordered against torch's current stream with events: no host synchronisation.
            self._torch_stream = torch.cuda.Stream(self.device)
            self._stream = wp.stream_from_torch(self._torch_stream)
        self._no_divergence = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)
        self._graphs: dict[str, object] = {}  # CUDA graphs by the name of the work they replay
        self._steps_since_check = 0
        self.overflow_count = 0
        self.solver_limit_count = 0
        self.hfield_cap_count = 0
        self.peak_nacon = 0
        self.peak_nefc = 0
        # Sensors (and poses) of the initial state, so sensordata is valid before the first step.
        self._run(self._forward)

    # -- state -----------------------------------------------------------------------------------
    @property
    def qpos(self) -> torch.Tensor:
        """(num_envs, nq) float32 view of the simulator's positions (aliases the state: clone to keep)."""
        return self._qpos

    @property
    def qvel(self) -> torch.Tensor:
        """(num_envs, nv) float32 view of the simulator's velocities."""
        return self._qvel

    @property
    def sensordata(self) -> torch.Tensor:
        """(num_envs, nsensordata) float32 view; as in ``mj_step``, computed before the last integration."""
        return self._sensordata

    @property
    def diverged(self) -> torch.Tensor:
        """(num_envs,) bool, all False: MuJoCo-Warp does not reset unstable worlds itself (C MuJoCo
        does); their state turns non-finite, which the env detects from :attr:`qpos` / :attr:`qvel`."""
        return self._no_divergence

    @property
    def naconmax(self) -> int:
        """Contact capacity shared by all worlds (``nconmax * num_envs``)."""
        return self._d.naconmax

    # -- stepping --------------------------------------------------------------------------------
    def step(self, ctrl: torch.Tensor, held: torch.Tensor | None = None) -> None:
        """Advance ``substeps`` physics steps holding ``ctrl`` (num_envs, nu): position targets (rad); the
        first ``action_delay_substeps`` hold ``held`` instead when given (:class:`PhysicsBackend`)."""
        check_targets(ctrl, held, self._ctrl.shape)
        if self.action_delay_substeps and held is not None:
            self._ctrl.copy_(held)
            self._run(self._held_substeps)
            self._ctrl.copy_(ctrl)  # in stream order: after the held substeps, before the rest
            self._run(self._later_substeps)
        else:
            self._ctrl.copy_(ctrl)
            self._run(self._substeps)
        self._steps_since_check += 1
        if self._steps_since_check >= self.overflow_check_every:
            self.check_overflow()

    def set_state(self, env_mask: torch.Tensor, qpos: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite qpos/qvel where ``env_mask`` (num_envs,) bool is set; see :class:`PhysicsBackend`.

        Masked envs get zero ctrl, warm start and time. ``forward`` runs on all worlds (one batched
        pass, graph-captured on CUDA), and only the masked envs take its sensor readings: the others
        keep those of their last step, exactly as with ``mj_forward`` on the masked ``MjData`` only.
        No host round trip: masked writes are ``torch.where`` on the views.
        """
        mask = self._check_mask(env_mask)
        if qpos.shape != self._qpos.shape or qvel.shape != self._qvel.shape:
            raise ValueError(f"qpos/qvel must have shapes {tuple(self._qpos.shape)} / "
                             f"{tuple(self._qvel.shape)}, got {tuple(qpos.shape)} / {tuple(qvel.shape)}")
        self._qpos.copy_(torch.where(mask, qpos.to(self._qpos), self._qpos))
        self._qvel.copy_(torch.where(mask, qvel.to(self._qvel), self._qvel))
        self._ctrl.masked_fill_(mask, 0.0)
        self._warmstart.masked_fill_(mask, 0.0)
        self._time.masked_fill_(env_mask.to(self.device), 0.0)
        kept = self._sensordata.clone()
        self._run(self._forward)
        self._sensordata.copy_(torch.where(mask, self._sensordata, kept))

    def set_qvel(self, env_mask: torch.Tensor, qvel: torch.Tensor) -> None:
        """Overwrite qvel (num_envs, nv) where ``env_mask`` is set; no forward pass, no host sync."""
        mask = self._check_mask(env_mask)
        if qvel.shape != self._qvel.shape:
            raise ValueError(f"qvel must have shape {tuple(self._qvel.shape)}, got {tuple(qvel.shape)}")
        self._qvel.copy_(torch.where(mask, qvel.to(self._qvel), self._qvel))

    def _check_mask(self, env_mask: torch.Tensor) -> torch.Tensor:
        """``env_mask`` (num_envs,) bool as a (num_envs, 1) column on the device."""
        n = self.num_envs
        if env_mask.shape != (n,) or env_mask.dtype != torch.bool:
            raise ValueError(f"env_mask must be a ({n},) bool tensor, got {tuple(env_mask.shape)} "
                             f"{env_mask.dtype}")
        return env_mask.to(self.device).unsqueeze(1)

    # -- per-env physical parameters ---------------------------------------------------------------
    def set_friction(self, friction: torch.Tensor) -> None:
        """Sliding friction of every robot-terrain contact pair, per env: (num_envs,).

        Menagerie's G1 collides through explicit ``<pair>`` contacts, whose friction overrides the
        geoms'; as in the CPU backend, both tangential entries of ``pair_friction`` of the pairs
        with a terrain geom are set (self-collision pairs keep theirs).
        """
        friction = self._per_env(friction, "friction")
        value = friction.view(-1, 1, 1).expand(-1, len(self._terrain_pairs), 2)
        self._pair_friction[:, self._terrain_pairs, 0:2] = value

    def set_torso_mass(self, mass_kg: torch.Tensor) -> None:
        """Mass of the torso body per env, (num_envs,) kg; refreshes subtree mass and inverse weights.

        ``mujoco_warp.set_const`` (all groups, as ``mj_setConst``) recomputes body_subtreemass,
        body/dof invweight0 and actuator_acc0 per world; it launches kernels without a host sync.
        """
        mass_kg = self._per_env(mass_kg, "mass_kg")
        self._body_mass[:, self._torso_id] = mass_kg
        self._run(self._set_const)

    # -- contact-buffer overflow -------------------------------------------------------------------
    def check_overflow(self) -> int:
        """Read the device's overflow flags and peak counts (one host sync); warn on overflow.

        Returns the number of worlds whose buffers overflowed since the last check; :attr:`overflow_count`
        accumulates it, :attr:`solver_limit_count` counts worlds whose solver or line search hit its
        iteration cap and :attr:`hfield_cap_count` worlds with a height-field pair over MuJoCo's prism
        cap (neither warns), :attr:`peak_nacon` / :attr:`peak_nefc` hold the largest counts seen.
        """
        self._steps_since_check = 0
        self._sync_torch_to_warp()
        flags = self._overflow.clone()
        peaks = self._peaks_t.tolist()
        self.peak_nacon = max(self.peak_nacon, peaks[_PEAK_NACON])
        self.peak_nefc = max(self.peak_nefc, peaks[_PEAK_NEFC])
        self.solver_limit_count += int(((flags & _SOLVER_LIMITS) != 0).sum())
        self.hfield_cap_count += int(((flags & _HFIELD_CAP) != 0).sum())
        buffer_flags = flags & _BUFFER_OVERFLOWS
        n_over = int((buffer_flags != 0).sum())
        if n_over:
            kinds = mjw.OverflowType(_or_reduce(buffer_flags))
            warnings.warn(
                f"mujoco_warp buffer overflow in {n_over} of {self.num_envs} worlds ({kinds!r}): peak "
                f"contacts {peaks[_PEAK_NACON]} (broadphase {peaks[_PEAK_NCOLLISION]}) of "
                f"naconmax={self.naconmax}, peak constraint rows {peaks[_PEAK_NEFC]} of njmax={self.njmax}; "
                "contacts or constraints were dropped: raise nconmax / njmax", RuntimeWarning, stacklevel=2)
            self.overflow_count += n_over
        self._overflow.zero_()
        return n_over

    def close(self) -> None:
        """Drop the CUDA graphs and the warp model and data (their memory goes with the last view);
        idempotent. Later physics calls raise a RuntimeError."""
        self._graphs.clear()
        self._m = self._d = None

    # -- internals ---------------------------------------------------------------------------------
    def _per_env(self, value: torch.Tensor, name: str) -> torch.Tensor:
        if value.shape != (self.num_envs,):
            raise ValueError(f"{name} must have shape ({self.num_envs},), got {tuple(value.shape)}")
        return value.to(self.device, torch.float32)

    def _substeps(self, count: int | None = None) -> None:
        for _ in range(self.substeps if count is None else count):
            mjw.step(self._m, self._d)
            d = self._d
            wp.launch(_track_peaks, dim=self.num_envs, inputs=[d.nacon, d.ncollision, d.nefc],
                      outputs=[self._peaks])

    # Two more pieces of work, each its own CUDA graph (graphs are kept by the work's name).
    def _held_substeps(self) -> None:
        self._substeps(self.action_delay_substeps)

    def _later_substeps(self) -> None:
        self._substeps(self.substeps - self.action_delay_substeps)

    def _forward(self) -> None:
        mjw.forward(self._m, self._d)

    def _set_const(self) -> None:
        mjw.set_const(self._m, self._d)

    def _launch(self, work) -> None:
        """Run the warp calls of ``work`` (a bound method): replay its CUDA graph, captured on first use.

        On warp's CPU device the calls run directly. The graphs hold pointers to the model and
        data arrays, which are never reallocated (per-world fields are written in place), so a
        graph stays valid for the life of the backend.
        """
        if self._stream is None:
            work()
            return
        graph = self._graphs.get(work.__name__)
        if graph is None:
            with wp.ScopedCapture(device=self._wp_device, stream=self._stream) as capture:
                work()
            graph = self._graphs[work.__name__] = capture.graph
        wp.capture_launch(graph, stream=self._stream)

    def _sync_torch_to_warp(self) -> None:
        """On CUDA, make torch's current stream wait for the warp stream (an event, not a host sync)."""
        if self._stream is not None:
            torch.cuda.current_stream(self.device).wait_stream(self._torch_stream)

    def _run(self, work) -> None:
        """Run warp ``work`` (see :meth:`_launch`) after pending torch work and before later torch work."""
        if self._d is None:
            raise RuntimeError("this MujocoWarpBackend is closed")
        if self._stream is None:
            with wp.ScopedDevice(self._wp_device):
                self._launch(work)
            return
        self._torch_stream.wait_stream(torch.cuda.current_stream(self.device))
        with wp.ScopedDevice(self._wp_device), wp.ScopedStream(self._stream):
            self._launch(work)
        self._sync_torch_to_warp()


def _field_size(model: mujoco.MjModel, name: str) -> int:
    """Size of the MuJoCo model array behind a per-world warp field (0: nothing to batch)."""
    sizes = {"geom": model.ngeom, "pair": model.npair, "body": model.nbody, "dof": model.nv,
             "tendon": model.ntendon, "actuator": model.nu}
    return sizes[name.split("_")[0]]


def _or_reduce(flags: torch.Tensor) -> int:
    """Bitwise OR of all overflow bitmasks (torch has no OR reduction); host side, on overflow only."""
    out = 0
    for v in flags.unique().tolist():
        out |= int(v)
    return out
