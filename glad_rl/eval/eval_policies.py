"""Checkpoints -> the policies an evaluation runs (one per checkpoint and inference-time K)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch

from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.eval.courses import EvalPolicy
from glad_rl.training.checkpoint import load_checkpoint
from glad_rl.training.trained_policy import load_policy


def load_eval_policies(paths: Sequence[str | os.PathLike], device: str | torch.device = "cpu",
                       ks: Sequence[int] | None = None,
                       labels: Sequence[str] | None = None) -> list[EvalPolicy]:
    """One :class:`EvalPolicy` per checkpoint, and per K of ``ks`` for GLAD-family checkpoints.

    Loading goes through the training package (:func:`glad_rl.training.load_policy`: actor plus frozen
    normaliser, eval mode). K is changed at inference only (paper, Table II: one policy trained
    with K=32, K varied at inference); encoders without top-K selection (AME, AME-GC, GLAD w/o local
    attention) get one entry whatever ``ks`` says. Labels default to the checkpoint's encoder name,
    with ``" (K=k)"`` appended for top-K encoders.

    Raises:
        ValueError: a K outside [1, N] for a top-K encoder, or labels that do not match the paths.
    """
    if labels is not None and len(labels) != len(paths):
        raise ValueError(f"need one label per checkpoint ({len(paths)}), got {len(labels)}")
    out: list[EvalPolicy] = []
    for i, path in enumerate(paths):
        name = labels[i] if labels is not None else load_checkpoint(path)["encoder"]
        module = load_policy(path, device=device)
        probe = AttentionProbe(module)
        if probe.encoder.top_k is None:
            out.append(EvalPolicy(name, module, probe))
            continue
        for j, k in enumerate(ks or [probe.encoder.k]):
            if j:  # each K gets its own copy so the runs do not share a mutable encoder
                module = load_policy(path, device=device)
                probe = AttentionProbe(module)
            probe.encoder.k = k
            out.append(EvalPolicy(f"{name} (K={k})", module, probe))
    return out
