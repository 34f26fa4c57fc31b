"""Attention pictures like the paper's Fig. 7 ("Interpretable Attention Decomposition").

Each panel shows the robot-centric map from above (base frame, x forward pointing up), the terrain
height as grey shading, and at every feature's scan location a yellow marker for its global-attention
weight and a red marker for its local MHA weight (heads averaged), marker size and opacity growing
with the weight; feet are drawn as blue crosses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the CI or GPU machines
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

GLOBAL_COLOUR = "gold"  # paper, Fig. 7: yellow = global attention
LOCAL_COLOUR = "red"  # paper, Fig. 7: red = local attention
MAX_MARKER_PT2 = 160.0  # marker area (points^2) of the largest weight in a panel


@dataclass
class AttentionPanel:
    """One picture: a map and what one encoder attended to on it.

    Attributes:
        title: panel title (terrain, method).
        map_b: (L, W, 3) base-frame terrain points (m).
        cell_xy: (N, 2) base-frame xy (m) of the features.
        global_weights: (N,) global-attention weights, or None (no global branch).
        local_indices: (K,) feature indices of the local weights, or None (no local branch).
        local_weights: (K,) MHA weights averaged over heads, or None.
        feet_xy: (F, 2) base-frame xy (m) of the feet / footholds, or None.
    """

    title: str
    map_b: np.ndarray
    cell_xy: np.ndarray
    global_weights: np.ndarray | None = None
    local_indices: np.ndarray | None = None
    local_weights: np.ndarray | None = None
    feet_xy: np.ndarray | None = None


def panel_from_attention(title: str, map_b: torch.Tensor, cell_xy: torch.Tensor, attention: dict,
                         feet_xy: torch.Tensor | None = None) -> AttentionPanel:
    """Build a panel from one sample (unbatched tensors) of an encoder's attention dict."""
    def np_or_none(key):
        return attention[key].detach().cpu().numpy() if key in attention else None
    return AttentionPanel(title, map_b.detach().cpu().numpy(), cell_xy.detach().cpu().numpy(),
                          np_or_none("global_weights"), np_or_none("local_indices"),
                          np_or_none("local_weights"),
                          None if feet_xy is None else feet_xy.detach().cpu().numpy())


def _markers(ax, xy: np.ndarray, weights: np.ndarray, colour: str, label: str) -> None:
    scale = weights / max(float(weights.max()), 1e-12)
    rgba = np.tile(np.array(matplotlib.colors.to_rgba(colour)), (len(weights), 1))
    rgba[:, 3] = 0.15 + 0.85 * scale  # intensity by weight
    # plot y (left) to the left of the picture and x (forward) up, like a top view from behind the robot
    ax.scatter(-xy[:, 1], xy[:, 0], s=4 + MAX_MARKER_PT2 * scale, c=rgba, edgecolors="none", label=label)


def plot_attention(panels: list[AttentionPanel], path: str | Path, columns: int = 4) -> Path:
    """Draw ``panels`` in a grid and save a PNG at ``path``; returns the path."""
    if not panels:
        raise ValueError("no attention panels to plot")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    cols = min(columns, len(panels))
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 3.9 * rows), squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, p in zip(axes.flat, panels, strict=False):
        pts = p.map_b.reshape(-1, 3)
        ax.scatter(-pts[:, 1], pts[:, 0], c=pts[:, 2], cmap="Greys_r", s=9, marker="s", edgecolors="none")
        if p.global_weights is not None:
            _markers(ax, p.cell_xy, p.global_weights, GLOBAL_COLOUR, "global")
        if p.local_weights is not None:
            _markers(ax, p.cell_xy[p.local_indices], p.local_weights, LOCAL_COLOUR, "local")
        if p.feet_xy is not None:
            ax.scatter(-p.feet_xy[:, 1], p.feet_xy[:, 0], marker="x", c="tab:blue", s=50, label="feet")
        ax.set_title(p.title, fontsize=8)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
