"""Checkpoints -> the policies an evaluation runs (one per checkpoint and inference-time K)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import torch

from glad_rl.envs.config import EnvConfig
from glad_rl.eval.attention_probe import AttentionProbe
from glad_rl.eval.courses import EvalPolicy
from glad_rl.training.checkpoint import load_checkpoint
from glad_rl.training.trained_policy import checkpoint_env_config, load_policy

#: Env config fields that change how fast an env runs, not what it computes.
SPEED_FIELDS = ("compile_math", "check_action")


def shared_env_config(paths: Sequence[str | os.PathLike]) -> EnvConfig:
    """The env config the checkpoints at ``paths`` were all trained in (their :data:`SPEED_FIELDS` aside:
    the first one's), for one evaluation env that serves them all. ValueError naming the first field in
    which two of them differ."""
    configs = [checkpoint_env_config(path) for path in paths]
    first = _comparable(configs[0])
    for path, cfg in zip(paths[1:], configs[1:], strict=True):
        other = _comparable(cfg)
        diff = next((k for k in first if first[k] != other.get(k)), None)
        if diff is not None:
            raise ValueError(f"checkpoints {str(paths[0])!r} and {str(path)!r} were trained in different "
                             f"envs ({diff}: {first[diff]!r} vs {other[diff]!r}); evaluate them separately")
    return configs[0]


def _comparable(cfg: EnvConfig) -> dict:
    """``cfg``'s fields by dotted path, less the speed knobs."""
    def flat(obj, prefix=""):
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if dataclasses.is_dataclass(value):
                yield from flat(value, f"{prefix}{f.name}.")
            else:
                yield prefix + f.name, value

    return {k: v for k, v in flat(cfg) if k not in SPEED_FIELDS}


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
