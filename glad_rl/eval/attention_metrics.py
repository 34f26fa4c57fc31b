"""Attention–foothold alignment metrics (paper: "Attention–Foothold Alignment", the metric equation).

For one touchdown event with heads-averaged attention weights ``alpha_i`` over features at
base-frame positions ``p_i`` and the realised foothold ``p_f`` (both metres, xy):

    D_attn = sum_i alpha_i ||p_i - p_f||      attention-weighted foothold distance (m)
    D_peak = ||p_argmax(alpha) - p_f||        distance of the most attended feature (m)
    A_peak = max_i alpha_i                    weight of the most attended feature
    H      = -sum_i alpha_i log alpha_i       attention entropy (nats, 0 log 0 = 0)
    N_eq   = exp(H)                           entropy-equivalent number of attended locations
"""

from __future__ import annotations

import torch

METRIC_NAMES = ("D_attn", "D_peak", "A_peak", "H", "N_eq")

#: Tolerance on ``sum_i alpha_i = 1``: float32 softmax + head averaging stays far inside it.
_SUM_TOL = 1e-3


def attention_metrics(weights: torch.Tensor, feature_xy: torch.Tensor,
                      foothold_xy: torch.Tensor) -> dict[str, torch.Tensor]:
    """Alignment metrics for a batch of touchdown events.

    Args:
        weights: (B, N) attention weights per event, non-negative, each row summing to 1
            (MHA weights averaged over the heads; for GLAD over its K retained features).
        feature_xy: (B, N, 2) base-frame xy (m) of the feature each weight refers to, or (N, 2)
            shared by every event.
        foothold_xy: (B, 2) base-frame xy (m) of the foot that touched down.

    Returns:
        ``{"D_attn", "D_peak", "A_peak", "H", "N_eq"}``, each a (B,) tensor on ``weights``' device.
    """
    if weights.ndim != 2:
        raise ValueError(f"weights must be (B, N), got shape {tuple(weights.shape)}")
    b, n = weights.shape
    if feature_xy.ndim == 2:
        feature_xy = feature_xy.expand(b, -1, -1)
    if feature_xy.shape != (b, n, 2):
        raise ValueError(f"feature_xy must be ({b}, {n}, 2) or ({n}, 2) to match weights, "
                         f"got shape {tuple(feature_xy.shape)}")
    if foothold_xy.shape != (b, 2):
        raise ValueError(f"foothold_xy must be ({b}, 2), got shape {tuple(foothold_xy.shape)}")
    if b and weights.min() < 0:
        raise ValueError(f"weights must be non-negative, got min {weights.min().item():.3g}")
    sums = weights.sum(-1)
    if b and (sums - 1).abs().max() > _SUM_TOL:
        raise ValueError(f"each row of weights must sum to 1, got sums in "
                         f"[{sums.min().item():.4g}, {sums.max().item():.4g}]")

    dist = torch.linalg.vector_norm(feature_xy - foothold_xy.unsqueeze(-2), dim=-1)  # (B, N) m
    a_peak, i_peak = weights.max(dim=-1)
    entropy = -torch.special.xlogy(weights, weights).sum(-1)  # xlogy(0, 0) = 0
    return {
        "D_attn": (weights * dist).sum(-1),
        "D_peak": dist.gather(-1, i_peak.unsqueeze(-1)).squeeze(-1),
        "A_peak": a_peak,
        "H": entropy,
        "N_eq": entropy.exp(),
    }


def mean_std(metrics: dict[str, torch.Tensor]) -> dict[str, tuple[float, float]]:
    """(mean, population std) of each (B,) metric over its events; NaN for an empty batch."""
    out = {}
    for name, values in metrics.items():
        values = values.double()
        if values.numel() == 0:
            out[name] = (float("nan"), float("nan"))
        else:
            out[name] = (values.mean().item(), values.std(correction=0).item())
    return out
