"""``G1LocomotionEnv``: the perceptive G1 locomotion task as a torchrl ``EnvBase`` over a physics backend.

The env owns no physics: it turns the backend's raw ``qpos``/``qvel``/``sensordata`` into observations,
rewards, terminations and resets with batched torch on ``backend.device`` (no per-env Python, no host
syncs in ``_step`` except the optional non-finite-action check and the any-diverged check), so the CPU
and Warp backends share it.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from glad_rl.envs.backends import check_backend_name, make_backend
from glad_rl.envs.commands import VelocityCommand
from glad_rl.envs.config import COURSE_NAMES, COURSE_VX, EnvConfig, make_config, with_overrides
from glad_rl.envs.elevation_map import ElevationMap
from glad_rl.envs.observations import CRITIC_PROPRIO_DIM, PROPRIO_DIM, actor_proprio, gravity_in_base
from glad_rl.envs.randomization import Randomizer
from glad_rl.envs.rewards import RewardFunction, RewardInputs, swing_peak_update
from glad_rl.envs.robots import g1
from glad_rl.envs.rotations import quat_rotate_inverse, yaw_from_quat
from glad_rl.envs.scene import TerrainScene, make_scene
from glad_rl.envs.terminations import TerminationInputs, episode_ends
from glad_rl.envs.threads import single_threaded_torch

__all__ = ["G1LocomotionEnv", "make_env"]

#: (6, 2) m: where a foot's terrain height is read around its sole site (mjlab's foot height scan: a 3 cm
#: ring of 6 rays, the height above the highest hit).
_FOOT_RING = torch.stack([0.03 * torch.tensor([math.cos(a), math.sin(a)])
                          for a in (k * math.pi / 3 for k in range(6))])

class G1LocomotionEnv(EnvBase):
    """Batched G1 locomotion env (``batch_size=[num_envs]``) on ``backend.device``.

    Args:
        backend: a ``PhysicsBackend`` over ``glad_rl.envs.robots.g1.build_model(scene.hfields)``.
        scene: terrain and spawn slots (:func:`glad_rl.envs.scene.make_scene`).
        cfg: :class:`~glad_rl.envs.config.EnvConfig`.
        seed: seeds the env's ``torch.Generator`` (spawns, commands, noise, randomisation).

    Keys (actor/critic observation keys configurable in ``cfg``): ``proprio`` (N, 96) = base angular
    velocity (base frame) 3, gravity (base frame) 3, command 3, joint positions relative to the stand
    pose 29, joint velocities 29, previous action 29; ``height_map`` (N, 33, 21, 3); ``critic_proprio``
    (N, 99) = base linear velocity (base frame) 3 + the noiseless 96; ``critic_height_map`` noiseless.
    Info keys: ``("reward_terms", name)`` (N, 1) weighted per-term rewards; ``terrain_level`` (N,) int64;
    ``base_pos_w`` (N, 3); ``base_height`` (N,) m, the pelvis above the terrain under it; ``base_yaw`` (N,)
    rad, the heading the map is aligned with; ``foot_pos_w`` (N, 2, 3) left, right;
    ``foot_contact``/``touchdown`` (N, 2) bool; ``undesired_contact``, ``fell``, ``nan_reset`` (N, 1) bool;
    ``command`` (N, 3); ``command_vx_max`` (N,) m/s, the top of the vx range now (the command-range
    curriculum); ``episode_distance`` (N,) m walked (xy) since spawn; ``commanded_distance`` (N,) m the
    command asked. ``terminated``: falls and diverged worlds; ``truncated``: the time limit and leaving the
    layout (``TerminationConfig``).
    On reset, a ``terrain_level`` (N,) entry in the input (e.g. from ``TerrainCurriculum``) sets the
    level of the envs being reset.

    Each operation is two methods. ``_step`` (torchrl's step hook), ``_reset_masked`` (behind torchrl's
    ``_reset`` and the fused :meth:`step_and_maybe_reset`) and ``_respawn`` make the random draws and the
    physics calls; ``_step_math``, ``_reset_math`` and ``_respawn_math`` are the tensor math between
    them, with no generator and no host read, so ``cfg.compile_math`` compiles each into one graph.
    """

    def __init__(self, backend, scene: TerrainScene, cfg: EnvConfig, seed: int = 0):
        super().__init__(device=backend.device, batch_size=torch.Size([backend.num_envs]))
        self.backend, self.scene, self.cfg = backend, scene, cfg
        n, dev = backend.num_envs, backend.device
        self.num_envs = n
        self.dt = cfg.sim.policy_dt
        self.max_episode_steps = int(round(cfg.terminations.episode_length_s / self.dt))
        model = backend.model
        self._layout = g1.SensorLayout.from_model(model)
        f32 = dict(dtype=torch.float32, device=dev)
        self._stand_q = torch.as_tensor(g1.STAND_JOINT_POS, **f32)
        self._action_scale = torch.as_tensor(g1.action_scale(model), **f32)
        kp, kd = (torch.as_tensor(x, **f32) for x in g1.pd_gains(model, cfg.sim.pd_natural_freq_hz))
        self._kp, self._kd = kp, kd
        jids = [model.joint(j).id for j in g1.JOINT_NAMES]
        self._torque_limit = torch.as_tensor(model.jnt_actfrcrange[jids, 1], **f32)
        self._joint_range = torch.as_tensor(model.jnt_range[jids], **f32)
        self._nv = model.nv
        self._qpos0 = torch.as_tensor(model.qpos0, **f32)
        self._foot_ring = _FOOT_RING.to(dev)

        self.map = ElevationMap(cfg.map, scene.sampler, dev)
        if cfg.compile_math:
            # Each *_math method becomes one fused graph; its input size/stride asserts are dropped, since
            # the shapes are fixed (docs/BENCHMARKS.md has what a call costs).
            options = {"size_asserts": False}
            self._step_math = torch.compile(self._step_math, dynamic=False, options=options)
            self._reset_math = torch.compile(self._reset_math, dynamic=False, options=options)
            self._respawn_math = torch.compile(self._respawn_math, dynamic=False, options=options)
        self.commands = VelocityCommand(cfg.commands, n, dev)
        self.randomizer = Randomizer(cfg.randomization, backend, dt=self.dt)
        self.rewards = RewardFunction(cfg.rewards, g1.JOINT_NAMES, dev)
        self.reward_weights = self.rewards.weights
        self._term_scale = torch.tensor([w * self.dt for w in self.reward_weights.values()], **f32)

        nj = g1.NUM_JOINTS
        self.levels = torch.zeros(n, dtype=torch.long, device=dev)
        self.types = torch.arange(n, device=dev) % scene.num_types
        self.prev_action = torch.zeros(n, nj, **f32)
        self.feet_contact = torch.zeros(n, 2, dtype=torch.bool, device=dev)
        self.air_time = torch.zeros(n, 2, **f32)
        self.swing_peak = torch.zeros(n, 2, **f32)  # highest foot height (m) of the current swing
        self.episode_step = torch.zeros(n, dtype=torch.long, device=dev)
        self.spawn_xy = torch.zeros(n, 2, **f32)
        self.commanded_distance = torch.zeros(n, **f32)
        self.nan_reset_count = torch.zeros((), dtype=torch.long, device=dev)
        # step_and_maybe_reset resets (the done envs) every step without reading the done flags: on a GPU,
        # where that read is a host sync; on a CPU only when some env is done (torchrl's stream of draws).
        self.branch_free_reset = dev.type != "cpu"
        # A reset of every env (a run's start, a restart) starts each episode clock at a random step in
        # [0, max_episode_steps), so the time-outs of envs that started together spread out: rsl_rl's
        # OnPolicyRunner.learn(init_at_random_ep_len=True), which legged_gym's train.py passes. Training
        # envs only (make_training_env); off here, so an evaluation's episodes run their full length.
        self.random_episode_clock = False
        self._gen = torch.Generator(device=dev)
        self._set_seed(seed)
        hi = min(cfg.init_level_max, scene.num_levels - 1)
        self.levels = torch.randint(0, hi + 1, (n,), device=dev, generator=self._gen)
        self._make_specs()

    # -- specs -------------------------------------------------------------------------------------------
    def _make_specs(self) -> None:
        n, dev, cfg = self.num_envs, self.device, self.cfg
        bshape = (n,)
        map_shape = (n, *self.map.shape)
        flag = dict(shape=(n, 1), dtype=torch.bool, device=dev)
        self.observation_spec = Composite(
            {cfg.proprio_key: Unbounded((n, PROPRIO_DIM), device=dev),
             cfg.height_map_key: Unbounded(map_shape, device=dev),
             cfg.critic_proprio_key: Unbounded((n, CRITIC_PROPRIO_DIM), device=dev),
             cfg.critic_height_map_key: Unbounded(map_shape, device=dev),
             "reward_terms": Composite({k: Unbounded((n, 1), device=dev) for k in self.reward_weights},
                                       shape=bshape, device=dev),
             "terrain_level": Bounded(0, self.scene.num_levels - 1, shape=bshape, dtype=torch.int64,
                                      device=dev),
             "base_pos_w": Unbounded((n, 3), device=dev),
             "base_yaw": Unbounded(bshape, device=dev),
             "base_height": Unbounded(bshape, device=dev),
             "foot_pos_w": Unbounded((n, 2, 3), device=dev),
             "foot_contact": Categorical(2, shape=(n, 2), dtype=torch.bool, device=dev),
             "touchdown": Categorical(2, shape=(n, 2), dtype=torch.bool, device=dev),
             "undesired_contact": Categorical(2, **flag),
             "fell": Categorical(2, **flag),
             "nan_reset": Categorical(2, **flag),
             "command": Unbounded((n, 3), device=dev),
             "command_vx_max": Unbounded(bshape, device=dev),
             "episode_distance": Unbounded(bshape, device=dev),
             "commanded_distance": Unbounded(bshape, device=dev)},
            shape=bshape, device=dev)
        self.action_spec = Bounded(-cfg.action_clip, cfg.action_clip, shape=(n, g1.NUM_JOINTS), device=dev)
        self.reward_spec = Unbounded((n, 1), device=dev)
        self.done_spec = Composite({k: Categorical(2, **flag) for k in ("done", "terminated", "truncated")},
                                   shape=bshape, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(0 if seed is None else int(seed))

    # -- run state (torchrl's pattern: ``state_dict()`` carries it, as ``VecNorm``'s statistics) ----------
    def get_extra_state(self) -> dict[str, torch.Tensor]:
        """What a resumed run needs of the env, as host tensors: ``generator`` (the state of the generator
        of spawns, commands, noise and randomisation), ``levels`` (N,) int64, each env's terrain level, and
        ``commands``, the command-range curriculum's state (:meth:`VelocityCommand.state_dict`).

        Physics, commands and episode timers are not in it: a resumed run starts fresh episodes.
        """
        return {"generator": self._gen.get_state(), "levels": self.levels.detach().cpu().clone(),
                "commands": self.commands.state_dict()}

    def set_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        """Restore :meth:`get_extra_state` (a state from before ``commands`` existed keeps the configured
        start); ValueError when the levels do not fit this env."""
        levels = state["levels"]
        if tuple(levels.shape) != (self.num_envs,):
            raise ValueError(f"saved terrain levels have shape {tuple(levels.shape)}, this env has "
                             f"({self.num_envs},)")
        self._check_levels(levels, "saved terrain levels")
        self._gen.set_state(state["generator"])
        self.levels = levels.to(self.device, torch.long)
        if "commands" in state:
            self.commands.load_state_dict(state["commands"])

    def _check_levels(self, levels: torch.Tensor, what: str) -> None:
        """ValueError naming ``what`` unless every level is in [0, num_levels) (a host read)."""
        if bool(((levels < 0) | (levels >= self.scene.num_levels)).any()):
            raise ValueError(f"{what} must be in [0, {self.scene.num_levels}), got {levels.tolist()}")

    def close(self, *, raise_if_closed: bool = True) -> None:
        """Release the backend's resources (e.g. the CPU rollout thread pool)."""
        self.backend.close()  # idempotent; EnvBase starts with is_closed=True, so no guard on that
        super().close(raise_if_closed=raise_if_closed)

    # -- physics state -> quantities ---------------------------------------------------------------------
    def _state_from_physics(self, qpos: torch.Tensor, qvel: torch.Tensor, sens: torch.Tensor
                            ) -> dict[str, torch.Tensor]:
        n, lay = self.num_envs, self._layout
        quat = qpos[:, 3:7]
        feet = sens[:, lay.feet_contact].view(n, 2, 4)
        self_contact = sens[:, lay.self_contact]
        return {
            "base_pos_w": qpos[:, :3], "quat": quat, "yaw": yaw_from_quat(quat),
            "base_height": qpos[:, 2] - self.scene.sampler.sample(qpos[:, :2]),
            "lin_vel_b": quat_rotate_inverse(quat, qvel[:, :3]), "ang_vel_b": qvel[:, 3:6],
            "gravity_b": gravity_in_base(quat),
            "q": qpos[:, 7:], "qd": qvel[:, 6:],
            "contact": feet[..., 0] > 0.5, "feet_force": feet[..., 1:],
            "torso_gravity_b": gravity_in_base(sens[:, lay.torso_quat]),
            "torso_ang_vel_w": sens[:, lay.torso_angvel], "angular_momentum": sens[:, lay.angmom],
            "self_contact_force": torch.where(self_contact[:, 0] > 0.5, self_contact[:, 1:].norm(dim=-1),
                                              0.0),
            "foot_pos_w": sens[:, lay.feet_pos].view(n, 2, 3),
            "foot_vel_w": sens[:, lay.feet_linvel].view(n, 2, 3),
            "undesired_count": (sens[:, lay.undesired_contact] > 0.5).sum(-1).float(),
            "fatal_contact": (sens[:, lay.fatal_contact] > 0.5).any(-1),
        }

    def _draws(self, push: bool) -> dict:
        """The random draws of a step (``push``) or a reset, made up front in a fixed order so the tensor
        math after them has no generator: a command resample's U(0, 1) draws (2, N), push kicks (N, 2) m/s,
        observation noise (None for what is switched off)."""
        gen, r = self._gen, self.randomizer
        return {"command": self.commands.draw(gen), "push": r.draw_push(gen) if push else None,
                "proprio_noise": r.draw_proprio_noise(gen),
                "map_noise": r.draw_map_noise(self.map.shape[:2], gen)}

    def _observe(self, s: dict[str, torch.Tensor], draws: dict) -> dict[str, torch.Tensor]:
        cfg, r = self.cfg, self.randomizer
        clean = actor_proprio(s["ang_vel_b"], s["gravity_b"], self.commands.command, s["q"], s["qd"],
                              self.prev_action, self._stand_q)
        critic_map = self.map(s["base_pos_w"], s["yaw"])
        noisy = clean if draws["proprio_noise"] is None else clean + draws["proprio_noise"]
        if r.cfg.map_drift or r.cfg.obs_noise:
            actor_map = self.map(s["base_pos_w"], s["yaw"], *r.map_drift_args())
            actor_map = r.add_map_noise(actor_map, draws["map_noise"])
        else:
            actor_map = critic_map
        return {cfg.proprio_key: noisy, cfg.height_map_key: actor_map,
                cfg.critic_proprio_key: torch.cat((s["lin_vel_b"], clean), dim=-1),
                cfg.critic_height_map_key: critic_map}

    # -- reset -------------------------------------------------------------------------------------------
    def _respawn(self, mask: torch.Tensor) -> None:
        """Put masked envs' robots at their tile's spawn slot in the (noisy) stand pose, at rest."""
        gen = self._gen
        draws = (self.scene.draw_spawn(self.num_envs, gen),
                 torch.rand(self.num_envs, g1.NUM_JOINTS, device=self.device, generator=gen))
        qpos, qvel = self._respawn_math(mask, *draws)
        self.backend.set_state(mask, qpos, qvel)

    def _respawn_math(self, mask: torch.Tensor, spawn_draws, joint_draws: torch.Tensor
                      ) -> tuple[torch.Tensor, torch.Tensor]:
        """Spawn states (qpos (N, nq), qvel (N, nv)) from the draws (:meth:`TerrainScene.draw_spawn`, U(0, 1)
        joint offsets (N, 29)); records the masked envs' spawn xy and lane headings."""
        xy, yaw = self.scene.spawn(self.levels, self.types, spawn_draws)
        z = self.scene.sampler.sample(xy) + g1.STAND_BASE_HEIGHT + g1.SPAWN_CLEARANCE
        half = 0.5 * yaw
        zero = torch.zeros_like(half)
        quat = torch.stack((torch.cos(half), zero, zero, torch.sin(half)), -1)
        joints = self._stand_q + self.cfg.randomization.init_joint_noise * (2.0 * joint_draws - 1.0)
        qpos = torch.cat((xy, z[:, None], quat, joints), dim=-1)
        qvel = torch.zeros(self.num_envs, self._nv, device=self.device)
        self.spawn_xy = torch.where(mask[:, None], xy, self.spawn_xy)
        lane = torch.where(self.scene.directional[self.types], yaw, float("nan"))
        self.commands.lane_heading = torch.where(mask, lane, self.commands.lane_heading)
        return qpos, qvel

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """torchrl's ``step_and_maybe_reset`` (step, ``step_mdp``, reset of the done envs), fused and free of
        host syncs on the GPU.

        torchrl's generic version reads done flags back to the host every step (``any_done``, the reset
        checks), each a host sync on a GPU (docs/BENCHMARKS.md has the profile). Here the done envs are reset
        with a masked, branch-free reset that runs every step on a GPU (the physics' reset ``forward`` runs
        anyway when any of thousands of envs is done); on a CPU, where a host read is free, only when an env
        is done, which makes it equal to torchrl's version bit for bit (tested). Diverged worlds are done, so
        the reset also respawns them. The whole call runs on one CPU thread
        (:func:`~glad_rl.envs.threads.single_threaded_torch`).
        """
        with single_threaded_torch(self.device):
            tensordict, root, done = self._step_and_mdp(tensordict)
            return tensordict, self._reset_done(root, done)

    def _step_and_mdp(self, tensordict: TensorDictBase
                      ) -> tuple[TensorDictBase, TensorDictBase, torch.Tensor]:
        """The fused path's first half: one step, written to ``tensordict["next"]``, and torchrl's
        ``step_mdp`` root; returns (tensordict, root, done (N,) bool)."""
        if tensordict.device != self.device:
            tensordict = tensordict.to(self.device)
        tensordict.set("next", self._step_proc_data(self._step(tensordict, respawn_diverged=False)))
        root = self._step_mdp(tensordict)
        return tensordict, root, tensordict.get(("next", "done")).reshape(self.num_envs)

    def _reset_done(self, root: TensorDictBase, done: torch.Tensor,
                    levels: Callable[[torch.Tensor], torch.Tensor] | None = None) -> TensorDictBase:
        """The fused path's second half: reset the ``done`` (N,) envs into ``root`` (every step on a GPU,
        only when one is done on a CPU). ``levels(done)`` -> (N,) int64, when given, is asked first for the
        levels they respawn on (a :class:`~glad_rl.envs.curriculum.CurriculumEnv`'s decision)."""
        if self.branch_free_reset or bool(done.any()):
            if levels is not None:
                self.levels = torch.where(done, levels(done).to(self.levels), self.levels)
            fresh = self._reset_masked(done)
            root.update(torch.where(done, fresh, root.select(*fresh.keys(True, True))))
        return root

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """torchrl's reset hook: a (partial) reset from torchrl's input, its ``"_reset"`` mask and optional
        ``terrain_level``."""
        with single_threaded_torch(self.device):
            n, dev = self.num_envs, self.device
            mask = torch.ones(n, dtype=torch.bool, device=dev)
            if tensordict is not None and "_reset" in tensordict.keys():
                mask = tensordict.get("_reset").reshape(n).to(torch.bool)
            if tensordict is not None and "terrain_level" in tensordict.keys():
                new = tensordict.get("terrain_level").reshape(n).to(torch.long)
                self._check_levels(new, "terrain_level")
                self.levels = torch.where(mask, new, self.levels)
            out = self._reset_masked(mask)
            if self.random_episode_clock and (tensordict is None or "_reset" not in tensordict.keys()):
                self.episode_step = torch.randint(0, self.max_episode_steps, (n,), device=dev,
                                                  generator=self._gen)
            return out

    def _reset_masked(self, mask: torch.Tensor) -> TensorDict:
        """Reset the ``mask`` (N,) envs (randomisation, respawn, episode state); outputs of every env."""
        self.randomizer.reset(mask, self._gen)
        self._respawn(mask)
        draws = {"resample": self.commands.draw(self._gen), **self._draws(push=False)}
        out = self._reset_math(self.backend.qpos, self.backend.qvel, self.backend.sensordata, mask, draws)
        return self._as_tensordict(out)

    def _reset_math(self, qpos: torch.Tensor, qvel: torch.Tensor, sens: torch.Tensor, mask: torch.Tensor,
                    draws: dict) -> dict:
        """A reset's tensor math after the respawn: episode state and commands of the ``mask`` (N,) envs
        renewed (``draws`` = :meth:`_draws` plus a ``"resample"`` command draw), outputs of every env."""
        n, dev = self.num_envs, self.device
        m2 = mask[:, None]
        self.prev_action = torch.where(m2, 0.0, self.prev_action)
        self.air_time = torch.where(m2, 0.0, self.air_time)
        self.swing_peak = torch.where(m2, 0.0, self.swing_peak)
        self.episode_step = torch.where(mask, 0, self.episode_step)
        self.commanded_distance = torch.where(mask, 0.0, self.commanded_distance)
        self.commands.resample(mask, draws["resample"])
        s = self._state_from_physics(qpos, qvel, sens)
        self.commands.update(s["yaw"], 0.0, draws["command"])
        self.feet_contact = torch.where(m2, s["contact"], self.feet_contact)
        false = torch.zeros(n, 1, dtype=torch.bool, device=dev)
        out = self._outputs(s, {k: torch.zeros(n, device=dev) for k in self.reward_weights},
                            touchdown=torch.zeros(n, 2, dtype=torch.bool, device=dev), fell=false, nan=false,
                            draws=draws)
        out.update(done=false, terminated=false, truncated=false)
        return out

    # -- step --------------------------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase, respawn_diverged: bool = True) -> TensorDictBase:
        """torchrl's step hook: one policy step. ``respawn_diverged``: restart diverged worlds at once (a
        host read on the GPU); False when a reset of the done envs follows anyway
        (:meth:`step_and_maybe_reset`)."""
        with single_threaded_torch(self.device):
            n, cfg = self.num_envs, self.cfg
            action = tensordict.get("action")
            if tuple(action.shape) != (n, g1.NUM_JOINTS):
                raise ValueError(f"action must have shape {(n, g1.NUM_JOINTS)}, got {tuple(action.shape)}")
            if cfg.check_action and not bool(torch.isfinite(action).all()):
                raise ValueError("action contains NaN or inf values")
            action = action.to(self.device, torch.float32).clamp(-cfg.action_clip, cfg.action_clip)
            target = self._stand_q + action * self._action_scale
            # With an actuation delay the last step's targets hold for the first substeps (after a reset:
            # prev_action is zero, the stand pose).
            held = None
            if cfg.sim.action_delay_substeps:
                held = self._stand_q + self.prev_action * self._action_scale
            self.backend.step(target, held)

            b = self.backend
            draws = self._draws(push=True)
            diverged = getattr(b, "diverged", None)  # optional in the PhysicsBackend protocol
            out = self._step_math(b.qpos, b.qvel, b.sensordata, diverged, action, target, draws)
            # Diverged worlds restart now, so the batch never steps NaN; they are done, so torchrl's reset
            # follows. A host sync on GPU, but only once the step's math has been launched.
            if respawn_diverged:
                bad = out["nan_reset"][:, 0]
                if bool(bad.any()):
                    self._respawn(bad)
            self.randomizer.push(draws["push"])  # after the math: it read this step's velocities
            return self._as_tensordict(out)

    def _step_math(self, qpos: torch.Tensor, qvel: torch.Tensor, sens: torch.Tensor,
                   diverged: torch.Tensor | None, action: torch.Tensor, target: torch.Tensor,
                   draws: dict) -> dict:
        """A step's tensor math after the physics: state, contacts, the episode ends
        (:data:`~glad_rl.envs.terminations.TERMINATIONS`), rewards, commands and the outputs, for
        ``action`` (N, 29) clipped, its PD ``target`` (N, 29) rad, the backend's ``diverged`` (N,) flags
        and the step's ``draws`` (:meth:`_draws`).

        Envs whose state is non-finite or exploding (or ``diverged``) are terminated with ``nan_reset``
        set and zero reward; their other outputs are computed from the model's default state instead,
        finite placeholders (the caller respawns them).
        """
        tc = self.cfg.terminations
        # amax propagates NaN, which fails the <=; a row sum is non-finite iff an entry is (or overflows).
        bad = ~((qvel.abs().amax(-1) <= tc.max_joint_vel) & torch.isfinite(qpos.sum(-1)))
        if diverged is not None:
            bad = bad | diverged
        self.nan_reset_count = self.nan_reset_count + bad.sum()
        b2 = bad[:, None]
        qpos = torch.where(b2, self._qpos0, qpos)
        qvel, sens = torch.where(b2, 0.0, qvel), torch.where(b2, 0.0, sens)
        s = self._state_from_physics(qpos, qvel, sens)

        contact = s["contact"]
        touchdown = contact & ~self.feet_contact
        self.air_time = self.air_time + self.dt
        air_at_touchdown = self.air_time * touchdown
        self.air_time = torch.where(contact, 0.0, self.air_time)
        self.feet_contact = contact
        foot = s["foot_pos_w"]
        ring = self.scene.sampler.sample(foot[..., None, :2] + self._foot_ring)  # (N, 2, 6)
        foot_height = foot[..., 2] - ring.amax(-1)
        self.swing_peak, swing_peak = swing_peak_update(self.swing_peak, foot_height, contact, touchdown)

        base = s["base_pos_w"]
        self.episode_step = self.episode_step + 1
        fell, timed_out = episode_ends(TerminationInputs(
            gravity_b=s["gravity_b"], base_height=s["base_height"],
            fatal_contact=s["fatal_contact"], base_xy_w=base[:, :2], episode_step=self.episode_step,
            max_episode_steps=self.max_episode_steps, bounds=self.scene.bounds), tc)
        fell = fell & ~bad
        terminated = fell | bad
        truncated = timed_out & ~terminated

        cmd = self.commands.command
        self.commanded_distance = self.commanded_distance + cmd[:, :2].norm(dim=-1) * self.dt
        q_err = target - s["q"]
        torques = (self._kp * q_err - self._kd * s["qd"]).clamp(-self._torque_limit, self._torque_limit)
        terms = self.rewards(RewardInputs(
            lin_vel_b=s["lin_vel_b"], ang_vel_b=s["ang_vel_b"], gravity_b=s["gravity_b"],
            torso_gravity_b=s["torso_gravity_b"], torso_ang_vel_w=s["torso_ang_vel_w"],
            angular_momentum=s["angular_momentum"], command=cmd, joint_pos=s["q"], joint_vel=s["qd"],
            joint_range=self._joint_range, joint_pos_stand=self._stand_q, torques=torques, action=action,
            prev_action=self.prev_action, feet_contact=contact, touchdown=touchdown,
            air_time=air_at_touchdown, feet_vel_w=s["foot_vel_w"], feet_force=s["feet_force"],
            foot_height=foot_height, swing_peak=swing_peak, self_contact_force=s["self_contact_force"],
            undesired_count=s["undesired_count"], terminated=terminated))
        # (T, N) weighted terms, zero for envs that were respawned after diverging.
        stacked = torch.stack([terms[k] for k in self.reward_weights]) * self._term_scale[:, None] * ~bad
        weighted = dict(zip(self.reward_weights, stacked.unbind(0), strict=True))

        self.prev_action = action
        self.commands.track(s["lin_vel_b"], self.dt)
        self.commands.update(s["yaw"], self.dt, draws["command"])
        out = self._outputs(s, weighted, touchdown=touchdown, fell=fell[:, None], nan=bad[:, None],
                            draws=draws)
        out.update(reward=stacked.sum(0)[:, None], done=(terminated | truncated)[:, None],
                   terminated=terminated[:, None], truncated=truncated[:, None])
        return out

    def _as_tensordict(self, out: dict) -> TensorDict:
        """The step's / reset's output dict as a TensorDict, ``reward_terms`` nested.

        ``TensorDict._new_unsafe`` skips the per-leaf validation of ``TensorDict(...)`` (the leaves are
        built here with the batch shape and device of the specs), as torchrl's own ``GymLikeEnv`` does for
        its step outputs (the checks' cost is in docs/BENCHMARKS.md). The
        device matters: without it torchrl's step re-casts every leaf when it nests this tensordict under
        its own ``"next"``.
        """
        new = TensorDict._new_unsafe
        out["reward_terms"] = new({k: v[:, None] for k, v in out["reward_terms"].items()},
                                  batch_size=self.batch_size, device=self.device)
        return new(out, batch_size=self.batch_size, device=self.device)

    def _outputs(self, s, terms, touchdown, fell, nan, draws) -> dict:
        out = self._observe(s, draws)
        out.update({
            "reward_terms": terms,
            # Copies: on the warp backend these would be views of simulator memory, changing under a
            # caller who keeps the tensordict.
            "terrain_level": self.levels.clone(), "base_pos_w": s["base_pos_w"].clone(), "base_yaw": s["yaw"],
            "base_height": s["base_height"],
            "foot_pos_w": s["foot_pos_w"].clone(),
            "foot_contact": s["contact"], "touchdown": touchdown,
            "undesired_contact": (s["undesired_count"] > 0)[:, None], "fell": fell, "nan_reset": nan,
            "command": self.commands.command.clone(),
            "command_vx_max": self.commands.vx_max.expand(self.num_envs).clone(),
            "episode_distance": (s["base_pos_w"][:, :2] - self.spawn_xy).norm(dim=-1),
            "commanded_distance": self.commanded_distance.clone()})
        return out


def make_env(backend: str = "cpu", num_envs: int = 4, stage: int | None = None, terrain=None,
             device: str = "cpu", seed: int = 0, config: EnvConfig | None = None,
             **config_overrides) -> G1LocomotionEnv:
    """Build the env: terrain scene -> MuJoCo model -> backend -> :class:`G1LocomotionEnv`.

    Args:
        backend: ``"cpu"`` (MuJoCo C + rollout threads) or ``"warp"`` (MuJoCo-Warp).
        num_envs: parallel robots (>= 1).
        stage: 1 (perfect perception) or 2 (noise and randomisation on); selects the training layout.
            None: 1, or ``config``'s stage.
        terrain: None = the stage's curriculum ``TerrainLayout``; ``"flat"``; a test-course name
            ``"a".."d"`` (eval mode: robots over ``course_instances`` instances facing +x, fixed command
            ``(COURSE_VX[name], 0, 0)`` unless ``fixed_command`` is given); or a ``HeightGrid``.
        device: torch device of the state and every tensor the env returns.
        seed: seeds the layout / courses' generation and the env's generator.
        config: a resolved :class:`~glad_rl.envs.config.EnvConfig` (a run's, a checkpoint's); None:
            ``make_config(stage, preset, ...)`` from ``preset`` and the overrides.
        **config_overrides: ``preset`` (without ``config``) and any env config field by name
            (:func:`~glad_rl.envs.config.with_overrides`), e.g. ``episode_length_s=10``, ``pushes=False``,
            ``fixed_command=(0.5, 0, 0)``; applied to a copy of ``config`` when given.
    """
    check_backend_name(backend)  # before the (slow) scene build
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
    if config is None:
        cfg = make_config(1 if stage is None else stage, **config_overrides)
    elif stage is not None and stage != config.stage:
        raise ValueError(f"stage {stage} is not the config's stage {config.stage}; pass one of them "
                         "(glad_rl.envs.config.with_stage makes a config of another stage)")
    else:
        cfg = with_overrides(config, **config_overrides)
    if isinstance(terrain, str) and terrain in COURSE_NAMES and cfg.commands.fixed_command is None:
        cfg.commands.fixed_command = (COURSE_VX[terrain], 0.0, 0.0)
    dev = torch.device(device)
    scene = make_scene(terrain, cfg, seed, dev)
    model = g1.build_model(scene.hfields, timestep=cfg.sim.timestep, iterations=cfg.sim.iterations,
                           ls_iterations=cfg.sim.ls_iterations, pd_natural_freq_hz=cfg.sim.pd_natural_freq_hz,
                           terrain_colliders=cfg.sim.terrain_colliders)
    kwargs = {"nthread": cfg.sim.nthread} if backend == "cpu" else {}
    phys = make_backend(backend, model, num_envs, cfg.sim.decimation, device=dev,
                        action_delay_substeps=cfg.sim.action_delay_substeps, **kwargs)
    return G1LocomotionEnv(phys, scene, cfg, seed=seed)
