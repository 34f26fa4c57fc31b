"""Attention pictures like the paper's Fig. 7 ("Interpretable Attention Decomposition").

Each panel shows the robot-centric map from above (yaw-aligned base frame, x forward pointing up, the
base a cyan triangle), the terrain height as grey shading (light = high), and at every feature's scan
location a yellow marker for its global-attention weight and a red marker for its local MHA weight
(heads averaged), marker size and opacity growing with the weight; feet are blue crosses.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only; no display on the CI or GPU machines
import matplotlib.figure  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

GLOBAL_COLOUR = "gold"  # paper, Fig. 7: yellow = global attention
LOCAL_COLOUR = "red"  # paper, Fig. 7: red = local attention
#: Marker area (points^2) of a panel's largest weight: global markers under, smaller local ones on top.
MAX_MARKER_PT2 = {"global": 80.0, "local": 40.0}
MAX_ALPHA = {"global": 0.75, "local": 1.0}  # global markers stay translucent so the terrain shows
MIN_HEIGHT_SPAN_M = 0.3  # grey scale spans at least this, so sensor noise on flat ground stays grey
FIGURE_DPI = 120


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
    rgba[:, 3] = MAX_ALPHA[label] * (0.15 + 0.85 * scale)  # intensity by weight
    # plot y (left) to the left of the picture and x (forward) up, like a top view from behind the robot
    size = 2 + MAX_MARKER_PT2[label] * scale
    ax.scatter(-xy[:, 1], xy[:, 0], s=size, c=rgba, edgecolors="none", label=label)


def plot_attention(panels: list[AttentionPanel], path: str | Path, columns: int = 4) -> Path:
    """Draw ``panels`` in a grid (:func:`attention_figure`) and save the picture at ``path`` (format from
    its suffix, e.g. PNG); returns the path."""
    fig = attention_figure(panels, columns)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=FIGURE_DPI)
    plt.close(fig)
    return path


def attention_figure(panels: list[AttentionPanel], columns: int = 4) -> matplotlib.figure.Figure:
    """The figure :func:`plot_attention` saves: ``panels`` in a grid of ``columns``, one legend below them,
    in as many rows as the figure's width needs (a single panel is narrower than the four entries)."""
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
        # heights as an image: up = +x (forward), left = +y, so both map axes are flipped
        x, y = p.map_b[:, 0, 0], p.map_b[0, :, 1]
        dx, dy = (x[1] - x[0]) / 2, (y[1] - y[0]) / 2
        z = p.map_b[..., 2]
        lo, hi = float(np.nanmin(z)), float(np.nanmax(z))
        mid, half = (lo + hi) / 2, max(hi - lo, MIN_HEIGHT_SPAN_M) / 2
        ax.imshow(z[::-1, ::-1], cmap="Greys_r", interpolation="nearest", vmin=mid - half, vmax=mid + half,
                  extent=(-y[-1] - dy, -y[0] + dy, x[0] - dx, x[-1] + dx))
        ax.scatter([0.0], [0.0], marker="^", c="tab:cyan", edgecolors="black", s=45, zorder=5, label="base")
        if p.global_weights is not None:
            _markers(ax, p.cell_xy, p.global_weights, GLOBAL_COLOUR, "global")
        if p.local_weights is not None:
            _markers(ax, p.cell_xy[p.local_indices], p.local_weights, LOCAL_COLOUR, "local")
        if p.feet_xy is not None:
            ax.scatter(-p.feet_xy[:, 1], p.feet_xy[:, 0], marker="x", c="tab:blue", s=50, zorder=6,
                       label="feet")
        ax.set_title(p.title, fontsize=7)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    _legend_below(fig, *axes.flat[0].get_legend_handles_labels())
    return fig


def _legend_below(fig, handles: list, labels: list[str]) -> None:
    """One legend at the bottom of ``fig``, in the most columns that fit its width, with the panels laid
    out above it."""
    renderer = fig.canvas.get_renderer()
    for ncol in range(len(labels), 0, -1):
        legend = fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8, frameon=False)
        if legend.get_window_extent(renderer).width <= fig.bbox.width or ncol == 1:
            break
        legend.remove()
    height = legend.get_window_extent(renderer).height / fig.bbox.height
    fig.tight_layout(rect=(0, height, 1, 1))


def collect_panels(module, probe, env, titles: list[str], steps: int, robots: list[int] | None = None,
                   label: str = "") -> list[AttentionPanel]:
    """Run ``module`` (deterministic, eval mode) ``steps`` policy steps on ``env`` from a reset, then one
    panel per robot of ``robots`` (default: all) from the last observation: map, attention, feet.

    Args:
        module: tensordict policy writing ``"action"``; ``probe``: its :class:`AttentionProbe`.
        env: a :class:`glad_rl.envs.G1LocomotionEnv` (any terrain).
        titles: one title per robot of the env (e.g. its terrain type).
        label: appended to every title (the method).
    """
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from glad_rl.eval.courses import foothold_base_xy

    if steps < 0:
        raise ValueError(f"steps must be >= 0, got {steps}")
    n = env.batch_size[0]
    if len(titles) != n:
        raise ValueError(f"need one title per robot ({n}), got {len(titles)}")
    robots = list(range(n)) if robots is None else robots
    module.eval()
    td = env.reset()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(steps):
            _, td = env.step_and_maybe_reset(module(td))
        module(td)
    attention, height_map = probe(td)
    cell_xy = probe.encoder.cnn.cell_points(height_map)[..., :2]
    feet = foothold_base_xy(td.get("foot_pos_w"), td.get("base_pos_w"), td.get("base_yaw"))
    suffix = f"\n{label}" if label else ""
    return [panel_from_attention(titles[i] + suffix, height_map[i], cell_xy[i],
                                 {k: v[i] for k, v in attention.items()}, feet[i]) for i in robots]
