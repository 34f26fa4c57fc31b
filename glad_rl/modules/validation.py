"""Input checks shared by the terrain encoders (bad input raises a ValueError naming the value)."""

from __future__ import annotations

import torch

from glad_rl.modules.geometry import MapGeometry


def check_map(height_map: torch.Tensor, geometry: MapGeometry) -> None:
    """Raise ValueError unless ``height_map`` is ``(..., L, W, 3)`` with ``(L, W) == geometry.shape``."""
    expected = (*geometry.shape, 3)
    if height_map.dim() < 4 or tuple(height_map.shape[-3:]) != expected:
        raise ValueError(
            f"height map must have shape (batch..., {expected[0]}, {expected[1]}, 3), the {geometry} this "
            f"encoder was built for, got {tuple(height_map.shape)}"
        )


def check_proprio(proprio: torch.Tensor, proprio_dim: int, batch_shape: torch.Size) -> None:
    """Raise ValueError unless ``proprio`` is ``(*batch_shape, proprio_dim)``."""
    if tuple(proprio.shape) != (*batch_shape, proprio_dim):
        raise ValueError(
            f"proprio must have shape {(*batch_shape, proprio_dim)} to match the map, "
            f"got {tuple(proprio.shape)}"
        )
