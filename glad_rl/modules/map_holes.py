"""Elevation-map holes: filling them before inference, and injecting them to test robustness.

The paper ("Real-world Deployment"): "Invalid cells do not occur in simulation, while real-world
map holes caused by LiDAR occlusion are filled using neighboring valid elevations before policy
inference." A map here is the policy's (..., L, W, 3) grid of base-frame terrain points; a hole
is a cell whose elevation (z, channel 2) is unknown. The cell's xy is the grid position, known
whether or not it was measured, so only z is filled (pass ``channels`` to fill others too).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# 3x3 box: a hole takes the mean of its valid 8-neighbours; rings of holes fill outside-in.
_NEIGHBOURS = torch.ones(1, 1, 3, 3)


def fill_map_holes(map: torch.Tensor, valid_mask: torch.Tensor,
                   channels: tuple[int, ...] = (2,)) -> torch.Tensor:
    """Fill invalid cells from neighbouring valid values by iterative propagation.

    Each pass gives every still-invalid cell that touches (8-connectivity) at least one valid
    or already-filled cell the mean of those cells' values, then marks it filled; passes repeat
    until no hole remains (at most max(L, W) - 1 passes, the largest Chebyshev distance). Valid
    cells are returned unchanged, bit for bit. Hand-written (conv2d over masks) because no
    torch/torchrl op does masked nearest-valid inpainting.

    Args:
        map: (..., L, W, C) map, C >= 1 (the policy's maps are (..., 33, 21, 3) base-frame xyz, m).
            Invalid cells may hold anything, NaN included, in the filled channels.
        valid_mask: (..., L, W) bool, True where the cell was measured.
        channels: which channels of the last axis to fill (default: the elevation z).
            Other channels are kept as they are and must be finite.

    Returns:
        A new tensor shaped like ``map`` with every hole filled.

    Raises:
        ValueError: on mismatched shapes, a non-bool mask, a channel out of range, or a map
            with no valid cell at all (nothing to fill from).
    """
    if map.ndim < 3:
        raise ValueError(f"map must be (..., L, W, C), got shape {tuple(map.shape)}")
    if valid_mask.shape != map.shape[:-1]:
        raise ValueError(f"valid_mask must have shape {tuple(map.shape[:-1])} to match map "
                         f"{tuple(map.shape)}, got {tuple(valid_mask.shape)}")
    if valid_mask.dtype != torch.bool:
        raise ValueError(f"valid_mask must be bool, got {valid_mask.dtype}")
    c = map.shape[-1]
    if not channels or any(not -c <= ch < c for ch in channels):
        raise ValueError(f"channels {channels} out of range for a map with {c} channels")
    channels = tuple(sorted({ch % c for ch in channels}))
    batch, (rows, cols) = map.shape[:-3], map.shape[-3:-1]
    flat_map = map.reshape(-1, rows, cols, c)
    valid = valid_mask.reshape(-1, 1, rows, cols)
    if flat_map.shape[0] and not valid.flatten(1).any(-1).all():
        empty = (~valid.flatten(1).any(-1)).nonzero().flatten().tolist()
        raise ValueError(f"map(s) at flat batch index {empty[:10]} have no valid cell to fill from")
    kept = [ch for ch in range(c) if ch not in channels]
    if kept and not torch.isfinite(flat_map[..., kept][~valid[:, 0]]).all():
        raise ValueError(f"channels {kept} are not filled, so they must be finite at holes")

    values = flat_map[..., list(channels)].permute(0, 3, 1, 2)  # (B, C_fill, L, W)
    values = torch.where(valid, values, torch.zeros((), dtype=values.dtype, device=values.device))
    known = valid.to(values.dtype)
    kernel = _NEIGHBOURS.to(dtype=values.dtype, device=values.device)
    for _ in range(max(rows, cols) - 1):
        if bool(known.all()):
            break
        count = F.conv2d(known, kernel, padding=1)  # (B, 1, L, W) known neighbours
        total = F.conv2d((values * known).reshape(-1, 1, rows, cols), kernel, padding=1)
        total = total.reshape(values.shape)
        new = (known == 0) & (count > 0)
        values = torch.where(new, total / count.clamp_min(1), values)
        known = torch.where(new, torch.ones_like(known), known)

    out = flat_map.clone()
    out[..., list(channels)] = values.permute(0, 2, 3, 1)  # valid cells were never written
    return out.reshape(*batch, rows, cols, c)


def inject_map_holes(map: torch.Tensor, fraction: float,
                     generator: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Knock out a random ``fraction`` of cells per map, as occlusion would, to test robustness.

    Each cell is invalid independently with probability ``fraction``; at least one cell per map
    stays valid so :func:`fill_map_holes` can always fill. Holed cells get NaN elevation (z), the
    way an elevation mapper reports them.

    Args:
        map: (..., L, W, 3) base-frame map (m).
        fraction: probability in [0, 1) that a cell is a hole.
        generator: the seeded torch.Generator every draw goes through (on ``map``'s device).

    Returns:
        (holed map, valid_mask (..., L, W) bool).
    """
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"hole fraction must be in [0, 1), got {fraction}")
    if map.ndim < 3 or map.shape[-1] != 3:
        raise ValueError(f"map must be (..., L, W, 3), got shape {tuple(map.shape)}")
    u = torch.rand(map.shape[:-1], generator=generator, device=map.device)
    valid = u >= fraction
    flat_u, flat_valid = u.flatten(-2), valid.flatten(-2)
    keep = F.one_hot(flat_u.argmax(-1), flat_u.shape[-1]).bool()  # the least likely hole survives
    valid = (flat_valid | keep).reshape(valid.shape)
    holed = map.clone()
    holed[..., 2] = torch.where(valid, map[..., 2], torch.full_like(map[..., 2], float("nan")))
    return holed, valid
