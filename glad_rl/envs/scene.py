"""Which terrain the env runs on and where robots spawn: flat plane, a training layout, a test course,
or a user-given ``HeightGrid``. Spawn lookups are torch gathers on the env's device."""

from __future__ import annotations

import math

import numpy as np
import torch

from glad_rl.envs.config import COURSE_NAMES, EnvConfig

__all__ = ["FlatGround", "TerrainScene", "make_scene"]


class FlatGround:
    """The infinite plane at z = 0, with ``HeightGrid.sample``'s interface."""

    def sample(self, xy: torch.Tensor) -> torch.Tensor:
        return torch.zeros(xy.shape[:-1], dtype=xy.dtype, device=xy.device)


class TerrainScene:
    """Terrain plus spawn slots.

    Attributes:
        grid: ``HeightGrid`` the map samples, or None for a plane.
        hfields: what the physics collides with: ``grid``, or the list of ``HeightGrid`` blocks whose union
            it is (a split or coarse training layout), or None for a plane.
        sampler: the height lookup used by the map and terminations (``grid`` or :class:`FlatGround`).
        tile_origins: (num_levels, num_types, 2) world xy (m) of the spawn slots, on ``device``.
        num_levels, num_types, tile_size (m; inf on flat ground).
        directional: (num_types,) bool; robots on these tiles face and walk along a lane (x or y).
        random_yaw: spawn heading ~ U(-pi, pi) (training) or 0 = facing +x (eval courses).
        bounds: (x_min, x_max, y_min, y_max) world m of the walkable grid, or None (unbounded plane).
        course: the ``TestCourseSet`` in eval mode, else None (:meth:`finish_line_x` reads it for you).
    """

    def __init__(self, grid, tile_origins: np.ndarray, tile_size: float, device: torch.device,
                 directional: np.ndarray | None = None, random_yaw: bool = True, course=None, hfields=None):
        self.grid = grid
        self.hfields = grid if hfields is None else hfields
        self.sampler = grid if grid is not None else FlatGround()
        self.tile_origins = torch.as_tensor(np.asarray(tile_origins), dtype=torch.float32, device=device)
        self.num_levels, self.num_types = self.tile_origins.shape[:2]
        self.tile_size = float(tile_size)
        directional = np.zeros(self.num_types, bool) if directional is None else np.asarray(directional, bool)
        self.directional = torch.as_tensor(directional, device=device)
        self.random_yaw = random_yaw
        self.bounds = None if grid is None else grid.extent
        self.course = course

    def finish_line_x(self, types: torch.Tensor) -> torch.Tensor:
        """(N,) world x (m) of the finish line each robot must cross, for robots on course instances
        ``types`` (N,) int64 (the env's ``types``: robot i runs on instance ``types[i]``), on the spawn
        slots' device. Raises ValueError unless this is a test course."""
        if self.course is None:
            raise ValueError("this terrain has no finish line: only a test course (terrain 'a'..'d') has one")
        dev = self.tile_origins.device
        return torch.as_tensor(self.course.finish_x, dtype=torch.float32, device=dev)[types.to(dev)]

    def draw_spawn(self, num_envs: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor] | None:
        """A respawn's draws for every env: (U(0, 1) heading draws (N,), lane directions (N,) int64 in
        0..3), or None when headings are not random (eval courses)."""
        if not self.random_yaw:
            return None
        dev = self.tile_origins.device
        return (torch.rand(num_envs, device=dev, generator=gen),
                torch.randint(0, 4, (num_envs,), device=dev, generator=gen))

    def spawn(self, levels: torch.Tensor, types: torch.Tensor, draws: tuple[torch.Tensor, torch.Tensor] | None
              ) -> tuple[torch.Tensor, torch.Tensor]:
        """World xy (N, 2) and heading (N,) rad for robots on tiles ``(levels, types)`` (N,) int64, with
        ``draws`` = :meth:`draw_spawn`: U(-pi, pi), or one of the four lane directions on lane tiles."""
        xy = self.tile_origins[levels, types]
        if draws is None:
            return xy, torch.zeros_like(xy[:, 0])
        u, lane = draws
        yaw = (u * 2.0 - 1.0) * math.pi
        return xy, torch.where(self.directional[types], lane.float() * (math.pi / 2), yaw)


def make_scene(terrain, cfg: EnvConfig, seed: int, device: torch.device) -> TerrainScene:
    """``terrain``: None (the stage's training layout), ``"flat"``, a course name ``"a".."d"``, or a
    ``HeightGrid`` (one spawn slot at its centre). Raises ValueError on anything else."""
    if terrain is None:
        from glad_rl.envs.terrain import TerrainLayout

        layout = TerrainLayout(cfg.stage, seed, num_levels=cfg.num_levels, types=cfg.layout_types,
                               tile_size=cfg.layout_tile_size, resolution=cfg.layout_resolution,
                               border=cfg.layout_border,
                               coarse_resolution=cfg.layout_coarse_resolution, split=cfg.layout_split)
        return TerrainScene(layout.grid, layout.tile_origins, layout.tile_size, device,
                            directional=layout.directional, hfields=layout.hfields)
    if isinstance(terrain, str):
        if terrain == "flat":
            return TerrainScene(None, np.zeros((1, 1, 2)), math.inf, device)
        if terrain in COURSE_NAMES:
            from glad_rl.envs.terrain import make_test_courses

            course = make_test_courses(terrain, cfg.course_seed, n_instances=cfg.course_instances)
            return TerrainScene(course.grid, course.spawn_xy[None], math.inf, device, random_yaw=False,
                                course=course)
        raise ValueError(f"unknown terrain {terrain!r}; choose None, 'flat', one of "
                         f"{list(COURSE_NAMES)} or a HeightGrid")
    if hasattr(terrain, "sample") and hasattr(terrain, "to_mujoco") and hasattr(terrain, "extent"):
        x0, x1, y0, y1 = terrain.extent
        return TerrainScene(terrain, np.array([[[(x0 + x1) / 2, (y0 + y1) / 2]]]), math.inf, device)
    raise ValueError(f"unknown terrain {terrain!r}; choose None, 'flat', one of {list(COURSE_NAMES)} "
                     f"or a HeightGrid")
