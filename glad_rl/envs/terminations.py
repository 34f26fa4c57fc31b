"""Episode ends, each declared once in :data:`TERMINATIONS`: its name, its function and its kind, a fall
(``terminated``: nothing to bootstrap from) or a time-out (``truncated``: GAE bootstraps from the next
state). The thresholds are :class:`~glad_rl.envs.config.TerminationConfig`'s.

A diverged physics world is not a row: the env catches it before it reads the state (``nan_reset``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import reduce
from operator import or_

import torch

from glad_rl.envs.config import TerminationConfig

__all__ = ["FALL", "TIME_OUT", "Termination", "TerminationInputs", "TERMINATIONS", "episode_ends"]

FALL, TIME_OUT = "fall", "time_out"


@dataclass
class TerminationInputs:
    """What the episode ends read (N = num_envs): ``gravity_b`` (N, 3) unit gravity in the base frame,
    ``base_height`` (N,) m of the pelvis above the terrain under it, ``fatal_contact`` (N,) bool (a pelvis /
    torso / head terrain contact), ``base_xy_w`` (N, 2) m, ``episode_step`` (N,) policy steps since the
    reset (this one included), ``max_episode_steps`` and ``bounds`` (x0, x1, y0, y1) m of the terrain grid
    (None: unbounded)."""

    gravity_b: torch.Tensor
    base_height: torch.Tensor
    fatal_contact: torch.Tensor
    base_xy_w: torch.Tensor
    episode_step: torch.Tensor
    max_episode_steps: int
    bounds: tuple[float, float, float, float] | None


def tilted(x: TerminationInputs, cfg: TerminationConfig) -> torch.Tensor:
    """The base z axis more than ``max_tilt_rad`` from the world's."""
    return -x.gravity_b[:, 2] < math.cos(cfg.max_tilt_rad)


def too_low(x: TerminationInputs, cfg: TerminationConfig) -> torch.Tensor:
    """The pelvis under ``min_base_height`` above the terrain (0: never)."""
    return x.base_height < cfg.min_base_height


def fatal_contact(x: TerminationInputs, cfg: TerminationConfig) -> torch.Tensor:
    """A pelvis / torso / head terrain contact, where ``fatal_contacts`` is on."""
    return x.fatal_contact & cfg.fatal_contacts


def time_limit(x: TerminationInputs, cfg: TerminationConfig) -> torch.Tensor:
    """The episode's ``episode_length_s`` (as ``max_episode_steps``) is over."""
    return x.episode_step >= x.max_episode_steps


def off_terrain(x: TerminationInputs, cfg: TerminationConfig) -> torch.Tensor:
    """The base within ``terrain_margin`` of the grid's edge (mjlab's ``out_of_terrain_bounds``)."""
    if x.bounds is None:
        return torch.zeros_like(x.fatal_contact)
    x0, x1, y0, y1 = x.bounds
    mg = cfg.terrain_margin
    bx, by = x.base_xy_w[:, 0], x.base_xy_w[:, 1]
    return (bx < x0 + mg) | (bx > x1 - mg) | (by < y0 + mg) | (by > y1 - mg)


@dataclass(frozen=True)
class Termination:
    """A declared episode end: ``fn(inputs, cfg) -> (N,) bool`` and its ``kind`` (:data:`FALL` or
    :data:`TIME_OUT`)."""

    name: str
    fn: Callable[[TerminationInputs, TerminationConfig], torch.Tensor]
    kind: str

    def __post_init__(self):
        if self.kind not in (FALL, TIME_OUT):
            raise ValueError(f"termination {self.name!r} has kind {self.kind!r}; choose {FALL!r} or "
                             f"{TIME_OUT!r}")


#: Every episode end the env checks, in order.
TERMINATIONS: tuple[Termination, ...] = (
    Termination("tilt", tilted, FALL),
    Termination("base_height", too_low, FALL),
    Termination("fatal_contact", fatal_contact, FALL),
    Termination("time_limit", time_limit, TIME_OUT),
    Termination("off_terrain", off_terrain, TIME_OUT),
)


def episode_ends(x: TerminationInputs, cfg: TerminationConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """(fell, timed_out), each (N,) bool: any :data:`FALL` row, any :data:`TIME_OUT` row."""
    ends: dict[str, list[torch.Tensor]] = {FALL: [], TIME_OUT: []}
    for t in TERMINATIONS:
        ends[t.kind].append(t.fn(x, cfg))
    return reduce(or_, ends[FALL]), reduce(or_, ends[TIME_OUT])
