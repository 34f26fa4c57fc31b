"""Robot-centric elevation map: terrain points on a yaw-aligned grid, expressed in that base frame.

Paper ("Observation Space", "Network Hyperparameters"): a 1.6 m x 1.0 m map at 0.05 m, L=33 cells along
x (forward) by W=21 along y, each cell the 3D coordinates of the terrain point in the robot base frame.
We use the yaw-aligned base frame (origin at the base, z up, x along the heading), as legged_gym's
height scan does: a cell's xy is its nominal grid offset and its z is terrain height minus base height.
"""

from __future__ import annotations

import torch

from glad_rl.envs.config import MapConfig

__all__ = ["ElevationMap", "map_grid_xy_b"]


def map_grid_xy_b(cfg: MapConfig, device: torch.device | str = "cpu") -> torch.Tensor:
    """(L, W, 2) yaw-aligned base-frame xy of the map cells (m): x forward along L, y left along W,
    both ascending (cell (0, 0) is rear right), centred ``cfg.x_offset`` ahead of the base."""
    half_l = (cfg.length_points - 1) * cfg.resolution / 2
    half_w = (cfg.width_points - 1) * cfg.resolution / 2
    x = torch.linspace(-half_l, half_l, cfg.length_points, device=device) + cfg.x_offset
    y = torch.linspace(-half_w, half_w, cfg.width_points, device=device)
    return torch.stack(torch.meshgrid(x, y, indexing="ij"), dim=-1)


class ElevationMap:
    """Samples ``terrain.sample`` (a ``HeightGrid`` or anything with ``sample(xy (...,2)) -> (...)``).

    Attributes:
        grid_xy_b: (L, W, 2) base-frame xy of the cells (m), x forward along L.
    """

    def __init__(self, cfg: MapConfig, terrain, device: torch.device):
        self.cfg = cfg
        self.terrain = terrain
        self.grid_xy_b = map_grid_xy_b(cfg, device)

    @property
    def shape(self) -> tuple[int, int, int]:
        return (self.cfg.length_points, self.cfg.width_points, 3)

    def world_points(self, base_pos_w: torch.Tensor, yaw: torch.Tensor,
                     xy_offset_w: torch.Tensor | None = None) -> torch.Tensor:
        """(N, L, W, 2) world xy of the cells for bases at ``base_pos_w`` (N, 3) with heading ``yaw`` (N,)."""
        c, s = torch.cos(yaw), torch.sin(yaw)
        rot_t = torch.stack((torch.stack((c, s), -1), torch.stack((-s, c), -1)), -2)  # (N, 2, 2) = R^T
        xy = (self.grid_xy_b.reshape(1, -1, 2) @ rot_t).view(-1, *self.grid_xy_b.shape)
        xy = xy + base_pos_w[:, None, None, :2]
        if xy_offset_w is not None:
            xy = xy + xy_offset_w[:, None, None, :]
        return xy

    def __call__(self, base_pos_w: torch.Tensor, yaw: torch.Tensor, xy_offset_w: torch.Tensor | None = None,
                 z_offset: torch.Tensor | None = None) -> torch.Tensor:
        """Map (N, L, W, 3): nominal cell xy, and z = terrain height at the (drifted) point - base z.

        ``xy_offset_w`` (N, 2) and ``z_offset`` (N,) model scan drift: the terrain is sampled at shifted
        points / shifted in height while the reported xy stays nominal (what a drifting map would show).
        """
        heights = self.terrain.sample(self.world_points(base_pos_w, yaw, xy_offset_w))
        z = heights - base_pos_w[:, 2, None, None]
        if z_offset is not None:
            z = z + z_offset[:, None, None]
        xy = self.grid_xy_b.expand(base_pos_w.shape[0], -1, -1, -1)
        return torch.cat((xy, z[..., None]), dim=-1)
