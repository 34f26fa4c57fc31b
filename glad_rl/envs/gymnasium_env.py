"""Gymnasium face of :class:`~glad_rl.envs.locomotion.G1LocomotionEnv` (numpy in, numpy out).

- :class:`G1TerrainGymEnv`: one robot as a ``gymnasium.Env`` (wraps a ``num_envs=1`` native env).
- :class:`G1TerrainVectorEnv`: a batch of robots as a ``gymnasium.vector.VectorEnv`` (wraps one batched
  native env; the physics steps all robots in one call, no sub-env processes).

Both wrap the torchrl env itself (no second implementation), so a seeded rollout through them equals
the native env's rollout for the same actions, bit for bit. ``gymnasium.make("glad_rl/G1Terrain-v0")``
and ``gymnasium.make_vec(..., num_envs=N)`` build them (registered on ``import glad_rl``; see
:mod:`glad_rl.registration`).

Spaces are derived from the native specs: observation ``Dict(proprio: Box(96,), height_map:
Box(33, 21, 3))`` (float32, unbounded like the native ``Unbounded`` specs), action ``Box(-3, 3, (29,))``
(the native action clip). ``info`` holds every other native output: ``reward_terms`` (dict of the
weighted per-term rewards, summing to the reward), ``critic_proprio`` (99,), ``critic_height_map``,
``terrain_level``, ``base_pos_w``, ``foot_pos_w``, ``foot_contact``, ``touchdown``,
``undesired_contact``, ``fell``, ``nan_reset``, ``command``, ``episode_distance``,
``commanded_distance``; per-env shape ``(1,)`` entries become scalars.

Seeding: the ``seed`` of the factory seeds terrain generation and the env's generator;
``reset(seed=s)`` re-seeds the generator only (the terrain is built once).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import gymnasium
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Unbounded
from torchrl.data.utils import torch_to_numpy_dtype_dict

from glad_rl.envs.config import EnvConfig
from glad_rl.envs.locomotion import G1LocomotionEnv, make_env

__all__ = ["G1TerrainGymEnv", "G1TerrainVectorEnv", "make_gym_env", "make_gym_vector_env",
           "observation_space", "action_space"]

_FLAGS = ("done", "terminated", "truncated")
_RESET_OPTIONS = {"terrain_level", "reset_mask"}


def _box(spec) -> spaces.Box:
    """Unbatched float torchrl spec -> Box (Unbounded: infinite bounds, Bounded: its low / high)."""
    dtype = torch_to_numpy_dtype_dict[spec.dtype]
    if isinstance(spec, Bounded):
        return spaces.Box(spec.space.low.cpu().numpy(), spec.space.high.cpu().numpy(), dtype=dtype)
    if isinstance(spec, Unbounded):
        return spaces.Box(-np.inf, np.inf, tuple(spec.shape), dtype=dtype)
    raise TypeError(f"no Box for spec {type(spec).__name__}")


def _obs_keys(env: G1LocomotionEnv) -> tuple[str, str]:
    return env.cfg.proprio_key, env.cfg.height_map_key


def observation_space(env: G1LocomotionEnv) -> spaces.Dict:
    """One robot's observation space: ``Dict`` of the actor's proprio (96,) and height map (33, 21, 3)."""
    return spaces.Dict({k: _box(env.observation_spec[k][0]) for k in _obs_keys(env)})


def action_space(env: G1LocomotionEnv) -> spaces.Box:
    """One robot's action space: ``Box(-action_clip, action_clip, (29,), float32)``."""
    return _box(env.action_spec[0])


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A fresh host copy (native tensors may alias simulator memory, e.g. the warp backend's qpos)."""
    return t.detach().to("cpu", copy=True).numpy()


def _per_env(t: torch.Tensor) -> torch.Tensor:
    """(N, *shape) -> (N, *shape) with a trailing per-env shape of (1,) dropped (flags, reward terms)."""
    return t.reshape(t.shape[0]) if tuple(t.shape[1:]) == (1,) else t


def _info(td: TensorDictBase, skip: set[str], masks: np.ndarray | None) -> dict[str, Any]:
    """Native outputs not in ``skip`` as an info dict: batched arrays plus ``_key`` masks (vector form,
    ``masks`` (N,) bool), or robot 0's values with scalars as Python numbers (``masks`` None)."""
    info: dict[str, Any] = {}
    for key, value in td.items():
        if key in skip or key.startswith("_"):
            continue
        if isinstance(value, TensorDictBase):
            info[key] = _info(value, set(), masks)
        elif masks is None:
            a = _numpy(_per_env(value)[0])
            info[key] = a.item() if a.ndim == 0 else a
        else:
            info[key] = _numpy(_per_env(value))
        if masks is not None:
            info[f"_{key}"] = masks.copy()
    return info


def _reset_input(env: G1LocomotionEnv, options: dict | None, previous: TensorDictBase | None) -> TensorDict:
    """Native reset input from gymnasium ``options`` (``terrain_level``: (N,) ints; ``reset_mask``: (N,) bool,
    vector form only, needs a previous reset)."""
    options = dict(options or {})
    unknown = set(options) - _RESET_OPTIONS
    if unknown:
        raise ValueError(f"unknown reset options {sorted(unknown)}; valid: {sorted(_RESET_OPTIONS)}")
    n, dev = env.num_envs, env.device
    td = TensorDict({}, batch_size=[n], device=dev)
    if "reset_mask" in options:
        mask = np.asarray(options["reset_mask"])
        if mask.shape != (n,) or mask.dtype != np.bool_:
            raise ValueError(f"reset_mask must be a ({n},) bool array, got shape {mask.shape} "
                             f"dtype {mask.dtype}")
        if previous is None:
            raise ValueError("reset_mask needs a previous full reset (call reset() without it first)")
        td = previous.exclude("action", *_FLAGS)
        td.set("_reset", torch.as_tensor(mask, device=dev)[:, None])
    if "terrain_level" in options:
        level = np.asarray(options["terrain_level"], dtype=np.int64).reshape(-1)
        if level.shape != (n,):
            raise ValueError(f"terrain_level must hold {n} level(s), got {options['terrain_level']!r}")
        td.set("terrain_level", torch.as_tensor(level, device=dev))
    return td


def _action(env: G1LocomotionEnv, action, shape: tuple[int, ...]) -> torch.Tensor:
    a = np.asarray(action, dtype=np.float32)
    if a.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {a.shape}")
    return torch.as_tensor(a, device=env.device).reshape(env.num_envs, -1)


class G1TerrainGymEnv(gymnasium.Env):
    """One G1 on terrain as a ``gymnasium.Env`` around a native env with ``num_envs == 1``.

    ``reset(seed=None, options=None)``: ``seed`` re-seeds the native env's generator;
    ``options={"terrain_level": l}`` picks the curriculum level to spawn on (default: keep the level).
    ``step(action (29,))`` -> ``(obs, reward, terminated, truncated, info)`` from the native
    ``terminated`` / ``truncated`` flags (fall or leaving the terrain / the 20 s time limit); call
    ``reset()`` after either. A step after either without a reset warns, as gymnasium's own envs do
    (what follows is undefined: the fallen robot simply goes on).
    """

    metadata = {"render_modes": []}

    def __init__(self, env: G1LocomotionEnv):
        if env.num_envs != 1:
            raise ValueError(f"G1TerrainGymEnv wraps one robot, got num_envs={env.num_envs}; "
                             "use G1TerrainVectorEnv for a batch")
        self.env = env
        self.observation_space = observation_space(env)
        self.action_space = action_space(env)
        self._obs_keys = _obs_keys(env)
        self._info_skip = {*self._obs_keys, *_FLAGS, "reward", "action"}
        self._episode_over = False

    def _observation(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        return {k: _numpy(td.get(k)[0]) for k in self._obs_keys}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(seed)
        td = self.env.reset(_reset_input(self.env, options, None))
        self._episode_over = False
        return self._observation(td), _info(td, self._info_skip, None)

    def step(self, action):
        if self._episode_over:
            gymnasium.logger.warn("step() called after the episode returned terminated or truncated = True; "
                                  "call reset() first: any further step is undefined behaviour")
        td = TensorDict({"action": _action(self.env, action, self.action_space.shape)}, batch_size=[1],
                        device=self.env.device)
        nxt = self.env.step(td).get("next")
        reward = float(nxt.get("reward").item())
        terminated, truncated = bool(nxt.get("terminated").item()), bool(nxt.get("truncated").item())
        self._episode_over = terminated or truncated
        return self._observation(nxt), reward, terminated, truncated, _info(nxt, self._info_skip, None)

    def close(self) -> None:
        self.env.close(raise_if_closed=False)


class G1TerrainVectorEnv(VectorEnv):
    """``num_envs`` G1s as a ``gymnasium.vector.VectorEnv`` around one batched native env.

    Autoreset (``metadata["autoreset_mode"]``):

    - ``SAME_STEP`` (default): a robot that terminates or truncates is reset inside the same ``step``
      (torchrl's ``step_and_maybe_reset``, exactly what the native collectors do); the returned obs/info
      are the fresh episode's, the last obs of the ended episode is in ``info["final_obs"]`` (object array,
      one obs dict where ``info["_final_obs"]``), its info in ``info["final_info"]`` (masks: the done robots).
      Reward and flags are those of the ended episode's last step.
    - ``DISABLED``: nothing is reset by ``step``; reset robots with ``reset(options={"reset_mask": m})``.

    ``NEXT_STEP`` (gymnasium's default for its own vector envs) is refused: the robots share one physics
    call, so a robot cannot sit out a step while the others move.

    ``reset(seed=s)`` re-seeds the one generator of the whole batch (not one seed per robot);
    ``options``: ``reset_mask`` (N,) bool (partial reset), ``terrain_level`` (N,) ints. Info entries are
    (N, ...) arrays, each with its ``_key`` mask (all True).
    """

    def __init__(self, env: G1LocomotionEnv, autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP):
        mode = AutoresetMode(autoreset_mode)
        if mode == AutoresetMode.NEXT_STEP:
            raise ValueError(f"autoreset_mode {mode.value!r} is not supported: the robots share one physics "
                             "call; use 'SameStep' or 'Disabled'")
        self.env = env
        self.num_envs = env.num_envs
        self.metadata = {"autoreset_mode": mode, "render_modes": []}
        self.single_observation_space = observation_space(env)
        self.single_action_space = action_space(env)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs_keys = _obs_keys(env)
        self._info_skip = {*self._obs_keys, *_FLAGS, "reward", "action"}
        self._all = np.ones(self.num_envs, dtype=np.bool_)
        self._td: TensorDictBase | None = None  # the last observation, input of the next step

    def _observation(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        return {k: _numpy(td.get(k)) for k in self._obs_keys}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and not isinstance(seed, int | np.integer):
            raise ValueError(f"seed must be an int (one generator for the batch), got {seed!r}")
        super().reset(seed=seed)
        if seed is not None:
            self.env.set_seed(int(seed))
        self._td = self.env.reset(_reset_input(self.env, options, self._td))
        return self._observation(self._td), _info(self._td, self._info_skip, self._all)

    def step(self, actions):
        if self._td is None:
            raise RuntimeError("call reset() before step()")
        td = self._td.set("action", _action(self.env, actions, self.action_space.shape))
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP:
            out, nxt = self.env.step_and_maybe_reset(td)
            step = out.get("next")
        else:
            step = nxt = self.env.step(td).get("next")
        self._td = nxt.exclude("action", *_FLAGS, "reward")
        reward = _numpy(step.get("reward").reshape(-1))
        terminated = _numpy(step.get("terminated").reshape(-1))
        truncated = _numpy(step.get("truncated").reshape(-1))
        info = _info(nxt, self._info_skip, self._all)
        done = terminated | truncated
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and done.any():
            final = self._observation(step)
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in np.flatnonzero(done):
                final_obs[i] = {k: v[i] for k, v in final.items()}
            info.update(final_obs=final_obs, _final_obs=done.copy(),
                        final_info=_info(step, self._info_skip, done), _final_info=done.copy())
        return self._observation(nxt), reward, terminated, truncated, info

    def close_extras(self, **kwargs) -> None:
        self.env.close(raise_if_closed=False)


def _check_overrides(overrides: dict) -> None:
    """TypeError (Python's convention, which ``torchrl.envs.GymEnv`` relies on to drop its ``frameskip``)
    for a keyword that is no :class:`EnvConfig` field."""
    cfg = EnvConfig()
    sections = [cfg, *(getattr(cfg, f.name) for f in dataclasses.fields(cfg)
                       if dataclasses.is_dataclass(getattr(cfg, f.name)))]
    valid = {f.name for s in sections for f in dataclasses.fields(s)
             if not dataclasses.is_dataclass(getattr(s, f.name))}
    for name in overrides:
        if name not in valid:
            raise TypeError(f"unexpected keyword argument {name!r} (not an env config field)")


def _check_device(device) -> None:
    """ValueError, naming ``device``, for a device string torch does not know or a CUDA device torch cannot
    see (torch would raise a bare AssertionError deep in the env build)."""
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"device {device!r} is not a torch device (cpu, cuda, cuda:N)") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: torch sees no CUDA device here; pass device='cpu'")


def make_gym_env(backend: str = "cpu", stage: int = 1, terrain=None, device: str = "cpu", seed: int = 0,
                 **config_overrides) -> G1TerrainGymEnv:
    """``gymnasium.make("glad_rl/G1Terrain-v0", ...)``: :func:`make_env` with ``num_envs=1``, wrapped."""
    _check_device(device)
    _check_overrides(config_overrides)
    return G1TerrainGymEnv(make_env(backend=backend, num_envs=1, stage=stage, terrain=terrain, device=device,
                                    seed=seed, **config_overrides))


def make_gym_vector_env(num_envs: int = 4, backend: str = "cpu", stage: int = 1, terrain=None,
                        device: str = "cpu", seed: int = 0,
                        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
                        **config_overrides) -> G1TerrainVectorEnv:
    """``gymnasium.make_vec("glad_rl/G1Terrain-v0", num_envs=N, ...)``: one batched :func:`make_env`."""
    _check_device(device)
    _check_overrides(config_overrides)
    return G1TerrainVectorEnv(make_env(backend=backend, num_envs=num_envs, stage=stage, terrain=terrain,
                                       device=device, seed=seed, **config_overrides), autoreset_mode)
