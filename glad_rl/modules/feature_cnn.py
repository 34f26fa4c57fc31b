"""Spatially aligned local feature extraction (paper, "Spatially Aligned Local Feature Extraction").

The elevation map arrives as ``(..., L, W, 3)`` base-frame xyz coordinates of the scan points (metres),
x forward along the L axis. A two-layer CNN turns it into a coarser grid of ``D``-dim features that stay
aligned with physical map cells, flattened row-major to ``(..., N, D)`` with ``N = ceil(L/s) * ceil(W/s)``.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from glad_rl.modules.geometry import MapGeometry
from glad_rl.modules.validation import check_map


class FeatureCNN(nn.Module):
    """Two-layer CNN over the map: conv(k5, stride s, pad 2) -> ReLU -> BN -> conv(k3, pad 1) -> ReLU -> BN.

    The layer defaults are the paper's ("Network Hyperparameters"): 3 -> 16 (kernel 5, stride 2,
    padding 2) then 16 -> 64 (kernel 3, stride 1, padding 1); on the G1 env's 33x21 map that gives a 17x11
    grid, N = 187 features of D = 64. Zero padding keeps every output cell centred on an input scan point:
    feature (a, b) sits on scan point (s*a, s*b).

    BatchNorm policy (needed for PPO's ratio == 1, see ``docs/ARCHITECTURE.md``): the BN layers *always*
    normalise with their running statistics, whatever ``train()``/``eval()`` says, so a forward pass is a
    deterministic function of its input and the parameters. The statistics are updated only by
    :meth:`update_running_stats`, a no-grad forward with batch statistics (momentum update).

    Args:
        map_geometry: the map it reads, a :class:`~glad_rl.modules.geometry.MapGeometry` or the env's
            ``MapConfig`` (no default: the env owns its map numbers). The shape fixes N; the resolution
            and centre are used only for the nominal :attr:`feature_xy`.
        in_channels: 3 to convolve the xyz coordinates (GLAD), 1 to convolve heights only (AME).
        hidden_channels, embed_dim, stride: conv widths and first-layer stride.
        bn_momentum: momentum of the running-statistics update (torch default 0.1).

    Attributes:
        feature_xy: buffer ``(N, 2)``, nominal base-frame xy (m) of each feature's cell centre for a map
            laid out on the regular grid; :meth:`cell_points` gives the exact positions from a real map.
    """

    def __init__(
        self,
        map_geometry: MapGeometry,
        in_channels: int = 3,
        hidden_channels: int = 16,
        embed_dim: int = 64,
        stride: int = 2,
        bn_momentum: float = 0.1,
    ) -> None:
        super().__init__()
        if in_channels not in (1, 3):
            raise ValueError(f"in_channels must be 1 (heights) or 3 (xyz), got {in_channels}")
        if stride < 1:
            raise ValueError(f"stride must be >= 1, got {stride}")
        self.map_geometry = MapGeometry.of(map_geometry)
        self.in_channels = in_channels
        self.map_shape = self.map_geometry.shape
        self.embed_dim = embed_dim
        self.stride = stride
        self.grid_shape = (math.ceil(self.map_shape[0] / stride), math.ceil(self.map_shape[1] / stride))
        self.num_features = self.grid_shape[0] * self.grid_shape[1]
        self.conv1 = nn.Conv2d(in_channels, hidden_channels, kernel_size=5, stride=stride, padding=2)
        self.bn1 = nn.BatchNorm2d(hidden_channels, momentum=bn_momentum)
        self.conv2 = nn.Conv2d(hidden_channels, embed_dim, kernel_size=3, stride=1, padding=1)
        self.bn2 = nn.BatchNorm2d(embed_dim, momentum=bn_momentum)
        self.act = nn.ReLU(inplace=True)  # BN reads ReLU's output; nothing needs the conv output
        length, width = self.map_shape
        res, (cx, cy) = self.map_geometry.resolution, self.map_geometry.center_xy
        xs = (torch.arange(length) - (length - 1) / 2) * res + cx
        ys = (torch.arange(width) - (width - 1) / 2) * res + cy
        grid = torch.stack(torch.meshgrid(xs[::stride], ys[::stride], indexing="ij"), dim=-1)
        self.register_buffer(
            "feature_xy", grid.reshape(-1, 2).to(torch.get_default_dtype()), persistent=False
        )
        self.train()

    def train(self, mode: bool = True) -> FeatureCNN:
        super().train(mode)
        # BN keeps running statistics in every mode; only update_running_stats uses batch statistics.
        self.bn1.train(False)
        self.bn2.train(False)
        return self

    def forward(self, height_map: torch.Tensor) -> torch.Tensor:
        """``(..., L, W, 3)`` map -> ``(..., N, D)`` features, N row-major over the (L/s, W/s) grid."""
        check_map(height_map, self.map_geometry)
        lead = height_map.shape[:-3]
        x = height_map.reshape(-1, *height_map.shape[-3:])
        if self.in_channels == 1:
            x = x[..., 2:3]
        # (B, L, W, C) -> (B, C, L, W) is a free view with channels_last strides, which cuDNN keeps.
        x = x.permute(0, 3, 1, 2)
        x = self.bn1(self.act(self.conv1(x)))
        x = self.bn2(self.act(self.conv2(x)))
        # Free for channels_last outputs; a copy otherwise.
        feats = x.permute(0, 2, 3, 1).reshape(x.shape[0], self.num_features, self.embed_dim)
        return feats.reshape(*lead, self.num_features, self.embed_dim)

    def cell_points(self, height_map: torch.Tensor) -> torch.Tensor:
        """``(..., L, W, 3)`` map -> ``(..., N, 3)`` base-frame xyz of the scan point under each feature."""
        check_map(height_map, self.map_geometry)
        pts = height_map[..., :: self.stride, :: self.stride, :]
        return pts.reshape(*height_map.shape[:-3], self.num_features, 3)

    @torch.no_grad()
    def update_running_stats(self, height_map: torch.Tensor) -> None:
        """One momentum update of both BN layers' running statistics from the batch ``height_map``."""
        self.bn1.train(True)
        self.bn2.train(True)
        try:
            self(height_map)
        finally:
            self.bn1.train(False)
            self.bn2.train(False)
