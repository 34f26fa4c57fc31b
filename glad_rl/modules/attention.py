"""Attention building blocks: single-query multi-head attention and Gumbel top-K selection."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn


class OneQueryAttention(nn.Module):
    """Multi-head attention with one query per sample, parameter-compatible with ``nn.MultiheadAttention``.

    Parameters are exactly MHA's (``in_proj_weight`` (3D, D), ``in_proj_bias`` (3D,), ``out_proj``), so a
    ``nn.MultiheadAttention(D, H, batch_first=True)`` state dict loads as-is and gives the same output.

    Hand-written (rather than ``nn.MultiheadAttention``/SDPA) because with a single query the key and value
    projections can be folded onto the query side, exactly:
    ``q_h . (W_k,h x_m + b_k,h) = (W_k,h^T q_h) . x_m + const_m`` (the constant cancels in the softmax) and
    ``sum_m a_hm (W_v,h x_m + b_v,h) = W_v,h (sum_m a_hm x_m) + b_v,h`` (weights sum to 1). This costs
    O(M D H) per sample instead of O(M D^2) for projecting every key and value, uses only batched matmuls
    (no fused-SDPA kernel, so no 65,535-row limit on large batches), and is used by every encoder alike.
    """

    def __init__(self, embed_dim: int, num_heads: int) -> None:
        super().__init__()
        if embed_dim % num_heads:
            raise ValueError(f"embed_dim={embed_dim} must be divisible by num_heads={num_heads}")
        self.embed_dim = embed_dim
        self.num_heads = num_heads
        self.head_dim = embed_dim // num_heads
        # Same layout and initialisation as nn.MultiheadAttention (xavier in-proj, zero biases).
        self.in_proj_weight = nn.Parameter(torch.empty(3 * embed_dim, embed_dim))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * embed_dim))
        self.out_proj = nn.Linear(embed_dim, embed_dim)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def forward(self, query: torch.Tensor, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``query`` (B, D), ``features`` (B, M, D) as keys and values -> output (B, D), weights (B, M).

        The weights are the attention probabilities averaged over heads (``nn.MultiheadAttention``'s
        ``average_attn_weights=True``).
        """
        batch, dim, heads, head_dim = query.shape[0], self.embed_dim, self.num_heads, self.head_dim
        w_q, w_k, w_v = self.in_proj_weight.chunk(3)
        b_q, _, b_v = self.in_proj_bias.chunk(3)
        q = F.linear(query, w_q, b_q).view(batch, heads, head_dim)
        q_in_key_space = torch.einsum("bhe,hed->bhd", q, w_k.view(heads, head_dim, dim)) / math.sqrt(head_dim)
        scores = torch.einsum("bhd,bmd->bhm", q_in_key_space, features)
        attn = torch.softmax(scores.float(), dim=-1).to(features.dtype)
        pooled = torch.einsum("bhm,bmd->bhd", attn, features)
        heads_out = torch.einsum("bhd,hed->bhe", pooled, w_v.view(heads, head_dim, dim)) + b_v.view(
            heads, head_dim
        )
        return self.out_proj(heads_out.reshape(batch, dim)), attn.mean(dim=1)


def sample_gumbel(shape: torch.Size, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """Standard Gumbel(0, 1) noise of ``shape`` drawn from ``generator`` (float32)."""
    u = torch.rand(shape, generator=generator, device=device)
    tiny = torch.finfo(u.dtype).tiny
    return -torch.log(-torch.log(u.clamp(min=tiny, max=1.0 - 1e-7)))


def straight_through_topk(
    scores: torch.Tensor, k: int, noise: torch.Tensor | None = None, tau: float = 1.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """Top-K selection with straight-through softmax weights (paper, "Global-Local Attention Decomposition").

    Args:
        scores: ``(B, N)`` saliency scores ``s_i``.
        k: number of features kept.
        noise: ``(B, N)`` Gumbel perturbation added to the scores (training), or None (inference: hard top-K).
        tau: softmax temperature of the straight-through weights (paper: 1).

    Returns:
        indices ``(B, K)`` of the kept features (descending perturbed score) and weights ``(B, K)`` whose
        value is exactly 1 but whose gradient is that of ``softmax((s + g) / tau)`` at the kept entries,
        so the saliency layer learns through the discrete choice; None when no gradient is recorded
        (multiplying by exactly 1 would change nothing, so rollouts skip it bit-for-bit).
    """
    perturbed = scores if noise is None else scores + noise.to(scores.dtype)
    indices = perturbed.topk(k, dim=-1, sorted=True).indices
    if not (torch.is_grad_enabled() and scores.requires_grad):
        return indices, None  # the weights are exactly 1 and would carry no gradient
    soft = torch.softmax(perturbed.float() / tau, dim=-1).gather(-1, indices)
    weights = (soft - soft.detach()) + 1.0  # this order makes the forward value exactly 1.0
    return indices, weights.to(scores.dtype)
