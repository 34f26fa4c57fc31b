"""The ten-level terrain curriculum as a torchrl Transform (paper, "Training Details"), and the env under it
with the base env's fused, sync-free ``step_and_maybe_reset`` (:class:`CurriculumEnv`)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.transforms import Transform, TransformedEnv

from glad_rl.envs.threads import single_threaded_torch

__all__ = ["CurriculumEnv", "TerrainCurriculum", "level_moves", "update_levels"]


def level_moves(distance: torch.Tensor, commanded: torch.Tensor,
                promote_distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """legged_gym's decisions (N,) bool: promote (walked farther than ``promote_distance`` m), demote
    (walked less than half the ``commanded`` distance, and not promoted)."""
    promote = distance > promote_distance
    demote = (distance < 0.5 * commanded) & ~promote
    return promote, demote


def update_levels(levels: torch.Tensor, distance: torch.Tensor, commanded: torch.Tensor,
                  mask: torch.Tensor, num_levels: int, promote_distance: float,
                  gen: torch.Generator) -> torch.Tensor:
    """legged_gym's promote/demote rule, applied where ``mask`` (N,) is set.

    An env that walked (``distance`` (N,) m since spawn) farther than ``promote_distance`` (half a tile)
    goes up a level; one that walked less than half its ``commanded`` (N,) distance goes down (not below
    0); one promoted past the top level is sent to a uniformly random level. Returns new levels (N,) int64.
    """
    if num_levels < 1:
        raise ValueError(f"num_levels must be >= 1, got {num_levels}")
    promote, demote = level_moves(distance, commanded, promote_distance)
    new = (levels + promote.long() - demote.long()).clamp(min=0)
    random_level = torch.randint(0, num_levels, levels.shape, device=gen.device, generator=gen)
    if levels.device.type == "cuda" and random_level.device.type == "cpu":
        # A blocking copy from the CPU generator's draw would wait for the GPU's queue: a host sync every
        # reset, and on a GPU the fused reset runs every step. Pinned, it is copied in stream order.
        random_level = random_level.pin_memory()
    random_level = random_level.to(levels.device, non_blocking=True)
    new = torch.where(new >= num_levels, random_level, new)
    return torch.where(mask, new, levels)


class TerrainCurriculum(Transform):
    """Moves each env's ``terrain_level`` on reset from how far it walked in the episode that ended.

    The levels are the env's (it spawns each robot on its level's tile and reports ``terrain_level``); this
    transform only decides their moves. It records ``episode_distance`` / ``commanded_distance`` /
    ``terrain_level`` of the last step (torchrl's partial reset hands a transform only the reset mask),
    and before the base env resets, writes the new ``terrain_level`` of the envs being reset into the
    reset input. ``mean_level`` holds the mean level over envs after the last reset (for logging);
    :meth:`pop_move_counts` the promotions / demotions decided since its last call. ``state_dict()``
    carries its generator (extra state); the last-step record is rebuilt by the next step.

    Args:
        num_levels: levels of the env's layout (``env.scene.num_levels``; paper: 10).
        tile_size: m, the layout's tile side (``env.scene.tile_size``); an env that walked more than half
            of it is promoted.
        seed: seeds the generator of the random level given to envs that clear the top level.
    """

    def __init__(self, num_levels: int, tile_size: float, seed: int = 0, level_key: str = "terrain_level",
                 distance_key: str = "episode_distance", commanded_key: str = "commanded_distance"):
        super().__init__(in_keys=[], out_keys=[])
        if isinstance(num_levels, bool) or not isinstance(num_levels, int) or num_levels < 1:
            raise ValueError(f"num_levels must be an int >= 1, got {num_levels!r}")
        if not 0 < tile_size < float("inf"):
            raise ValueError(f"tile_size must be a finite length > 0 (m), got {tile_size!r}: the curriculum "
                             "needs a tiled layout (terrain=None), not flat ground or a course")
        self.num_levels, self.promote_distance = num_levels, tile_size / 2
        self.level_key, self.distance_key, self.commanded_key = level_key, distance_key, commanded_key
        self._gen = torch.Generator()
        self._gen.manual_seed(seed)
        self._last: dict[str, torch.Tensor] | None = None
        self._moves: torch.Tensor | None = None  # (2,) int64: promotions, demotions since the last pop
        self.mean_level = torch.tensor(float("nan"))

    def get_extra_state(self) -> dict[str, torch.Tensor]:
        """``{"generator": state}``: the state of the generator of wrapped levels."""
        return {"generator": self._gen.get_state()}

    def set_extra_state(self, state: dict[str, torch.Tensor]) -> None:
        self._gen.set_state(state["generator"])

    def pop_move_counts(self) -> torch.Tensor:
        """``(2,)`` int64 on the levels' device: (promotions, demotions) decided since the last call, then
        zeroed. Decisions of the rule, so a demotion at level 0 and a promotion past the top count too."""
        moves = torch.zeros(2, dtype=torch.long) if self._moves is None else self._moves
        self._moves = None
        return moves

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._last = {k: next_tensordict.get(k).clone()
                      for k in (self.level_key, self.distance_key, self.commanded_key)}
        return next_tensordict

    def levels_on_reset(self, mask: torch.Tensor) -> torch.Tensor:
        """New levels (N,) int64 after the last recorded step, moved where ``mask`` (N,) bool is set (the envs
        being reset); the moves are counted for :meth:`pop_move_counts`."""
        levels = self._last[self.level_key]
        mask = mask.reshape(levels.shape).to(torch.bool)
        distance, commanded = self._last[self.distance_key], self._last[self.commanded_key]
        new = update_levels(levels, distance, commanded, mask, self.num_levels, self.promote_distance,
                            self._gen)
        promoted, demoted = level_moves(distance, commanded, self.promote_distance)
        moves = torch.stack([(promoted & mask).sum(), (demoted & mask).sum()])
        self._moves = moves if self._moves is None else self._moves + moves
        return new

    def _reset_env_preprocess(self, tensordict: TensorDictBase | None) -> TensorDictBase | None:
        if tensordict is None or self._last is None or "_reset" not in tensordict.keys():
            return tensordict
        tensordict.set(self.level_key, self.levels_on_reset(tensordict.get("_reset")))
        return tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.mean_level = tensordict_reset.get(self.level_key).float().mean()
        return tensordict_reset


class CurriculumEnv(TransformedEnv):
    """``env`` under its :class:`TerrainCurriculum`, stepped by the env's fused ``step_and_maybe_reset``.

    A ``TransformedEnv`` inherits torchrl's generic ``step_and_maybe_reset``, which reads the done flags back
    to the host every step (``any_done``, the partial reset's checks), each a host sync on a GPU, so wrapping
    the env in the curriculum would give up its fused, sync-free reset. Here a step is the env's own fused
    one, with the curriculum's hooks where torchrl calls them: its ``_step`` records the step, its level
    decision for the done envs (:meth:`TerrainCurriculum.levels_on_reset`) comes before their reset, and
    ``mean_level`` follows it. On a CPU the result is torchrl's generic path's bit for bit (tested); on a GPU
    the reset runs every step (the env's ``branch_free_reset``), so the curriculum's generator is drawn every
    step. ``env`` must have the fused path (``G1LocomotionEnv``).

    Args:
        env: the base env, on a tiled layout.
        curriculum: its curriculum (``TerrainCurriculum(env.scene.num_levels, env.scene.tile_size, seed)``).
    """

    def __init__(self, env: EnvBase, curriculum: TerrainCurriculum):
        if not isinstance(curriculum, TerrainCurriculum):
            raise TypeError(f"curriculum must be a TerrainCurriculum, got {type(curriculum).__name__}")
        if not hasattr(type(env), "_reset_done"):  # a TransformedEnv forwards attributes: ask the class
            raise TypeError(f"{type(env).__name__} has no fused step_and_maybe_reset; wrap it in a plain "
                            "TransformedEnv instead")
        super().__init__(env, curriculum)

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        base, curriculum = self.base_env, self.transform
        with single_threaded_torch(base.device):
            tensordict, root, done = base._step_and_mdp(tensordict)
            curriculum._step(tensordict, tensordict.get("next"))
            root = base._reset_done(root, done, curriculum.levels_on_reset)
            curriculum.mean_level = base.levels.float().mean()
        return tensordict, root
