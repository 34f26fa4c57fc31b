"""One robot, its policy and the policy's attention, stepped on request: what a viewer shows and steers.

The viewer never computes physics, observations or attention itself. The env steps (the CPU backend's
:class:`~glad_rl.envs.G1LocomotionEnv`, one robot), the agent acts on the observation the env returned,
the evaluation's :class:`~glad_rl.eval.attention_probe.AttentionProbe` reports the attention behind that
action, and the bodies are posed by MuJoCo's own forward kinematics of the backend's ``qpos``. A
:class:`Frame` is that state, copied out as numpy arrays, for a viewer to draw.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from glad_rl.envs.config import COURSE_NAMES, EnvConfig
from glad_rl.envs.locomotion import G1LocomotionEnv, make_env
from glad_rl.envs.observations import critic_base_velocities
from glad_rl.envs.terrain import STAGE_TYPES
from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.viewer.attention import AttentionLayers, Foothold, attention_layers, touchdown_footholds

__all__ = ["TERRAINS", "Agent", "Frame", "PlaySession", "layout_types", "random_agent", "zero_agent"]

#: What the viewer runs on: flat ground, the stage's training layout (pick a level and a tile type), or a
#: test course.
TERRAINS = ("flat", "layout", *COURSE_NAMES)

#: An agent writes ``"action"`` (1, 29) into the observation tensordict it is given and returns it.
Agent = Callable[[TensorDictBase], TensorDictBase]


def layout_types(config: EnvConfig) -> tuple[str, ...]:
    """The tile types of ``config``'s training layout, in the layout's order (one may repeat)."""
    return tuple(config.layout_types or STAGE_TYPES[config.stage])


def zero_agent(td: TensorDictBase) -> TensorDictBase:
    """Action 0: the PD holds the stand pose (a G1 under it falls within about 1.5 s)."""
    return td.set("action", torch.zeros(*td.batch_size, _NUM_ACTIONS, device=td.device))


def random_agent(seed: int) -> Agent:
    """Actions ~ U(-1, 1) per joint (policy units), from a generator seeded with ``seed``."""
    gen = torch.Generator().manual_seed(seed)

    def act(td: TensorDictBase) -> TensorDictBase:
        return td.set("action", 2.0 * torch.rand(*td.batch_size, _NUM_ACTIONS, generator=gen) - 1.0)

    return act


_NUM_ACTIONS = 29


@dataclasses.dataclass
class Frame:
    """What a viewer draws after a step or a reset (world frame, metres, radians; numpy).

    Attributes:
        step: policy steps since the session started; ``episode_step``: since the robot's last reset.
        time_s: simulated seconds since the session started.
        episode: episodes started (1 for the first).
        qpos: (nq,) the robot's generalised position (free joint, then the joints), the backend's.
        body_pos, body_quat: (nbody, 3) positions and (nbody, 4) wxyz orientations of every body, MuJoCo's
            ``xpos`` / ``xquat``.
        base_pos: (3,) pelvis; ``base_yaw`` its heading; ``ground_z`` the terrain height under it.
        command: (3,) the env's command (vx, vy m/s base frame, yaw rate rad/s).
        base_vel: (3,) the measured base velocity in the same terms (vx, vy, yaw rate), noiseless.
        reward: this step's reward; ``reward_terms`` its weighted terms by name.
        fell: the last step ended in a fall (the robot has respawned).
        attention: the layers of the encoder's attention on this observation, or None (no encoder).
        footholds: the latest touchdown of each foot (left, right) and its attention metrics, or None.
        touchdown: a foot touched down in the step that led here.
    """

    step: int
    episode_step: int
    time_s: float
    episode: int
    qpos: np.ndarray
    body_pos: np.ndarray
    body_quat: np.ndarray
    base_pos: np.ndarray
    base_yaw: float
    ground_z: float
    command: np.ndarray
    base_vel: np.ndarray
    reward: float
    reward_terms: dict[str, float]
    fell: bool
    attention: AttentionLayers | None
    footholds: tuple[Foothold | None, Foothold | None]
    touchdown: bool


class PlaySession:
    """One robot on the CPU backend, driven by ``agent``, on ``terrain`` of ``config``.

    Args:
        config: the env config (a checkpoint's, or a preset's).
        agent: acts on the env's observations (a policy from ``load_policy``, :func:`zero_agent`, ...).
        probe: the agent's attention probe, or None (an agent without a terrain encoder).
        terrain: one of :data:`TERRAINS`; ``level`` and ``tile_type`` pick the layout's tile.
        seed: the env's seed (terrain generation, spawns, noise).
    """

    def __init__(self, config: EnvConfig, agent: Agent, probe: AttentionProbe | None, terrain: str = "flat",
                 level: int = 0, tile_type: int = 0, seed: int = 0):
        self.config, self.agent, self.probe, self.seed = config, agent, probe, seed
        self.env: G1LocomotionEnv | None = None
        self.step_count, self.time_s, self.episode = 0, 0.0, 0
        self.terrain_version = 0  # counts the envs built (a viewer redraws the terrain when it changes)
        self._held: tuple[float, float, float] | None = None
        self._footholds: list[Foothold | None] = [None, None]
        self.set_terrain(terrain, level, tile_type)

    # -- what the viewer asks for ------------------------------------------------------------------------
    def set_terrain(self, terrain: str, level: int = 0, tile_type: int = 0) -> None:
        """Build the env on ``terrain`` (only when it changes) and reset the robot onto tile
        (``level``, ``tile_type``) of the training layout (both ignored elsewhere). ValueError naming the
        value for an unknown terrain or a tile outside the layout."""
        if terrain not in TERRAINS:
            raise ValueError(f"unknown terrain {terrain!r}; choose one of {list(TERRAINS)}")
        if terrain != "layout":
            level, tile_type = 0, 0
        types = layout_types(self.config)
        if not (0 <= level < self.config.num_levels and 0 <= tile_type < len(types)):
            raise ValueError(f"tile (level {level}, type {tile_type}) is outside the layout's "
                             f"{self.config.num_levels} levels x {len(types)} types")
        if self.env is None or terrain != self.terrain:
            if self.env is not None:
                self.env.close()
                self.env = None
            self.terrain = terrain
            self.env = make_env("cpu", num_envs=1, terrain=None if terrain == "layout" else terrain,
                                config=self.config, seed=self.seed, device="cpu")
            self._data = mujoco.MjData(self.env.backend.model)
            self.terrain_version += 1
            if self._held is not None:
                self.env.commands.hold(torch.tensor(self._held))
        self.level, self.tile_type = level, tile_type
        self.reset()

    def reset(self) -> None:
        """Respawn the robot on its tile (a new episode)."""
        env = self.env
        env.types = torch.full_like(env.types, self.tile_type)  # robot 0 runs on this tile type / instance
        levels = torch.full((env.num_envs,), self.level, dtype=torch.long)
        self._obs = env.reset(TensorDict({"terrain_level": levels}, batch_size=env.batch_size))
        self._episode_start = self.step_count
        self.episode += 1
        self._reward, self._reward_terms, self._fell = 0.0, {}, False
        self._footholds = [None, None]
        self._act()

    def step(self) -> None:
        """One policy step: the env executes the pending action, the agent acts on the new observation."""
        step_td, self._obs = self.env.step_and_maybe_reset(self._obs)
        nxt = step_td.get("next")
        self.step_count += 1
        self.time_s += self.env.dt
        self._reward = float(nxt.get("reward")[0, 0])
        self._reward_terms = {k: float(v[0, 0]) for k, v in nxt.get("reward_terms").items()}
        self._fell = bool(nxt.get("fell")[0, 0])
        if bool(nxt.get("done")[0, 0]):
            self._episode_start = self.step_count
            self.episode += 1
            self._footholds = [None, None]
        self._act()

    def hold_command(self, command: tuple[float, float, float] | None) -> None:
        """Hold (vx m/s, vy m/s, yaw rate rad/s) from the next step on, across resets and terrains; None
        goes back to the config's commands."""
        self._held = None if command is None else tuple(float(c) for c in command)
        self.env.commands.hold(None if command is None else torch.tensor(self._held))

    def controls_command(self) -> np.ndarray:
        """(3,) (vx m/s, vy m/s, yaw rate rad/s) a viewer's command controls start from: the held command
        (:meth:`hold_command`, applied from the next step), else the policy's current input."""
        return np.array(self._held if self._held is not None else self.frame().command, np.float64)

    def push(self, vel_fl: tuple[float, float]) -> None:
        """Add ``vel_fl`` (forward, left) m/s in the robot's heading frame to its base velocity, as the env's
        own pushes do."""
        yaw = float(self._obs.get("base_yaw")[0])
        c, s = math.cos(yaw), math.sin(yaw)
        kick = torch.tensor([c * vel_fl[0] - s * vel_fl[1], s * vel_fl[0] + c * vel_fl[1]])
        self.env.randomizer.kick(torch.ones(self.env.num_envs, dtype=torch.bool),
                                 kick.expand(self.env.num_envs, 2))

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None

    # -- what the viewer draws ---------------------------------------------------------------------------
    def frame(self) -> Frame:
        """The state now (after the last step or reset), with the attention behind the pending action."""
        obs, model, data = self._obs, self.env.backend.model, self._data
        data.qpos[:] = self.env.backend.qpos[0].double().numpy()
        mujoco.mj_kinematics(model, data)
        lin_b, ang_b = critic_base_velocities(obs.get(self.config.critic_proprio_key)[0])
        base = obs.get("base_pos_w")[0].numpy().copy()
        return Frame(
            step=self.step_count, episode_step=self.step_count - self._episode_start, time_s=self.time_s,
            episode=self.episode, qpos=data.qpos.copy(), body_pos=data.xpos.copy(),
            body_quat=data.xquat.copy(), base_pos=base,
            base_yaw=float(obs.get("base_yaw")[0]), ground_z=float(base[2] - obs.get("base_height")[0]),
            command=obs.get("command")[0].numpy().copy(),
            base_vel=np.array([float(lin_b[0]), float(lin_b[1]), float(ang_b[2])]),
            reward=self._reward, reward_terms=dict(self._reward_terms),
            fell=self._fell, attention=self._attention, footholds=tuple(self._footholds),
            touchdown=self.touchdown)

    @property
    def grid(self):
        """The ``HeightGrid`` the physics collides with, or None on flat ground (the plane z = 0)."""
        return self.env.scene.grid

    @property
    def touchdown(self) -> bool:
        """A foot touched down in the step that led to the current observation."""
        return bool(self._obs.get("touchdown")[0].any())

    @property
    def reward_names(self) -> list[str]:
        """The env's reward terms with a nonzero weight, in its order."""
        return [k for k, w in self.env.reward_weights.items() if w != 0.0]

    def _act(self) -> None:
        """The agent's action on the current observation, and the probe's reading of it."""
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            self._obs = self.agent(self._obs)
        self._attention = None
        if self.probe is None:
            return
        attention, height_map = self.probe(self._obs)
        cnn = self.probe.encoder.cnn
        self._attention = attention_layers(attention, height_map, self._obs, self.env.map, cnn)
        for foot, hold in enumerate(touchdown_footholds(attention, height_map, self._obs, cnn)):
            if hold is not None:
                self._footholds[foot] = hold
