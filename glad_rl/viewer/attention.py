"""The encoder's attention as layers on the terrain, in world coordinates, from the evaluation's probe.

The map the policy read is in the yaw-aligned base frame (``glad_rl.envs.elevation_map``); the env's own
:meth:`ElevationMap.world_points` puts its cells back in the world, and the terrain encoder's
``cnn.cell_points`` picks the scan point under each feature, as the evaluation does. At a touchdown the
alignment metrics are the evaluation's (:func:`glad_rl.eval.courses.touchdown_metrics`), on the same
inputs.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from tensordict import TensorDictBase

from glad_rl.envs.elevation_map import ElevationMap
from glad_rl.eval.courses import foothold_base_xy, touchdown_metrics

__all__ = ["LAYER_COLORS", "AttentionLayers", "Foothold", "attention_layers", "map_in_world",
           "touchdown_footholds", "weight_colors"]

#: The layers' colours in both viewers (RGB): map points, global attention from no weight to the largest,
#: local features (red, as the paper's Fig. 7), footholds.
LAYER_COLORS = {"map": (40, 200, 255), "global_low": (60, 30, 90), "global_high": (255, 215, 0),
                "local": (230, 20, 20), "foothold": (20, 90, 255)}


@dataclasses.dataclass
class AttentionLayers:
    """One robot's attention on one observation (world frame, metres).

    Attributes:
        map_points: (L * W, 3) the scan points of the map the policy read (33 x 21 on the G1 env).
        cell_points: (N, 3) the scan point under each of the encoder's N features.
        global_weights: (N,) GLAD's global attention over the features, or None (no global branch).
        local_indices: (K,) the features the local branch kept (all N for AME), or None (no local branch).
        local_weights: (K,) their MHA weights, heads averaged, or None.
    """

    map_points: np.ndarray
    cell_points: np.ndarray
    global_weights: np.ndarray | None
    local_indices: np.ndarray | None
    local_weights: np.ndarray | None


@dataclasses.dataclass
class Foothold:
    """Where a foot touched down (world frame, m) and the attention–foothold metrics of that touchdown
    (``D_attn``, ``D_peak`` m, ``A_peak``, ``H``, ``N_eq``; empty without a local branch)."""

    foot: int  # 0 left, 1 right
    pos: np.ndarray
    metrics: dict[str, float]


def map_in_world(height_map: torch.Tensor, base_pos_w: torch.Tensor, yaw: torch.Tensor,
                 elevation_map: ElevationMap) -> torch.Tensor:
    """The map ``height_map`` (B, L, W, 3) (base-frame xy, z = terrain height - base z) of bases at
    ``base_pos_w`` (B, 3) with headings ``yaw`` (B,), as (B, L, W, 3) world points."""
    xy = elevation_map.world_points(base_pos_w, yaw)
    z = height_map[..., 2] + base_pos_w[:, 2, None, None]
    return torch.cat((xy, z[..., None]), dim=-1)


def attention_layers(attention: dict[str, torch.Tensor], height_map: torch.Tensor, obs: TensorDictBase,
                     elevation_map: ElevationMap, cnn) -> AttentionLayers:
    """Robot 0's layers from the probe's ``attention`` dict and the ``height_map`` (B, L, W, 3) it read,
    placed by ``obs``'s ``base_pos_w`` and ``base_yaw``; ``cnn`` is the encoder's feature CNN."""
    world = map_in_world(height_map, obs.get("base_pos_w"), obs.get("base_yaw"), elevation_map)

    def first(key):
        return attention[key][0].detach().float().numpy().copy() if key in attention else None

    indices = attention["local_indices"][0].numpy().copy() if "local_indices" in attention else None
    return AttentionLayers(map_points=world[0].reshape(-1, 3).numpy().copy(),
                           cell_points=cnn.cell_points(world)[0].numpy().copy(),
                           global_weights=first("global_weights"), local_indices=indices,
                           local_weights=first("local_weights"))


def touchdown_footholds(attention: dict[str, torch.Tensor], height_map: torch.Tensor, obs: TensorDictBase,
                        cnn) -> list[Foothold | None]:
    """Robot 0's feet (left, right) that touched down in the step that led to ``obs``: where, and the
    evaluation's metrics of the attention on that observation against that foothold; None per foot that
    did not."""
    touchdown = obs.get("touchdown")
    feet = [bool(t) for t in touchdown[0]]
    if not any(feet):
        return [None, None]
    metrics = {}
    if "local_weights" in attention:
        cell_xy = cnn.cell_points(height_map)[..., :2]
        foot_b = foothold_base_xy(obs.get("foot_pos_w"), obs.get("base_pos_w"), obs.get("base_yaw"))
        active = torch.zeros(touchdown.shape[0], dtype=torch.bool)
        active[0] = True
        metrics = touchdown_metrics(attention, cell_xy, touchdown, foot_b, active)
    out, event = [], 0  # the metrics list left-foot events first, then right
    for foot, down in enumerate(feet):
        if not down:
            out.append(None)
            continue
        values = {name: float(v[event]) for name, v in metrics.items()}
        event += 1
        out.append(Foothold(foot, obs.get("foot_pos_w")[0, foot].numpy().copy(), values))
    return out


def weight_colors(weights: np.ndarray) -> np.ndarray:
    """(N,) attention weights -> (N, 3) uint8 colours, linear from ``global_low`` (weight 0) to
    ``global_high`` (the largest weight)."""
    w = np.clip(weights / max(float(weights.max()), 1e-12), 0.0, 1.0)[:, None]
    lo = np.array(LAYER_COLORS["global_low"], np.float64)
    hi = np.array(LAYER_COLORS["global_high"], np.float64)
    return np.round(lo + w * (hi - lo)).astype(np.uint8)
