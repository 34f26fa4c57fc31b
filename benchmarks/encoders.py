"""Time each terrain encoder + the actor MLP: training step (fwd + bwd + Adam) and rollout inference.

Usage (GPU, ~2 min on an H100):  python benchmarks/encoders.py --device cuda --out bench_out
CPU, smaller:  python benchmarks/encoders.py --device cpu --batches 1024 4096 --repeats 3 --out bench_out

Variants (``--variants``, comma list): ``fp32``; ``bf16`` (autocast); ``bf16_cl`` (autocast + channels_last
conv weights; the (B, L, W, 3) map permuted to NCHW already has channels_last strides); ``bf16_cl_compile``
(the same under ``torch.compile``). The timed network is exactly what PPO runs for the actor: the encoder
in training mode (Gumbel top-K for GLAD) and the ELU MLP [512, 256, 128] -> 29 action means; the training
step's loss is a stand-in (mean square of the means), its backward the same graph PPO's would be.
Median over ``--repeats`` after ``--warmup``, CUDA-synchronised. Prints a table and writes
``encoders.json`` to ``--out``. Besides the five encoders it times ``ame@ame_cnn`` / ``ame_gc@ame_cnn``
(the baselines on the original AME CNN: heights only, stride 1, N = 693) so both readings of "matched
components" are on record. With ``--rollout-batch`` (default 98,304 on CUDA) it also runs one no-grad
critic pass over a whole rollout per encoder to check large batches.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import time
from pathlib import Path

import torch

from glad_rl.modules import ENCODERS
from glad_rl.training.build import g1_actor_critic

VARIANTS = ("fp32", "bf16", "bf16_cl", "bf16_cl_compile")
AME_CNN = {"stride": 1, "convolve_coordinates": False}
"""``<ame|ame_gc>@ame_cnn``: the baselines on the original AME CNN (N = 693), not the shared one (N = 187)."""
BENCH_ENCODERS = [*ENCODERS, "ame@ame_cnn", "ame_gc@ame_cnn"]


def _build(name, device):
    base, _, cnn = name.partition("@")
    return g1_actor_critic(base, device=device, **(AME_CNN if cnn else {}))


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_ms(fn, device, warmup: int, repeats: int) -> float:
    for _ in range(warmup):
        fn()
    _sync(device)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append((time.perf_counter() - start) * 1e3)
    return statistics.median(times)


class ActorNet(torch.nn.Module):
    """Tensor-level actor path: encoder -> MLP(concat(proprio, embedding)) -> action means."""

    def __init__(self, encoder, mlp):
        super().__init__()
        self.encoder, self.mlp = encoder, mlp

    def forward(self, height_map, proprio):
        return self.mlp(proprio, self.encoder(height_map, proprio))


def bench_one(name, batch, variant, device, warmup, repeats):
    actor, _ = _build(name, device)
    encoder = actor.module[0][0].module
    mlp = actor.module[0][1].module
    net = ActorNet(encoder, mlp).train()
    if "cl" in variant.split("_"):
        net = net.to(memory_format=torch.channels_last)
    gen = torch.Generator(device=device).manual_seed(0)
    hmap = torch.randn(batch, 33, 21, 3, device=device, generator=gen)
    proprio = torch.randn(batch, 96, device=device, generator=gen)
    forward = torch.compile(net) if variant.endswith("compile") else net
    autocast = (
        torch.autocast(device.type, dtype=torch.bfloat16)
        if variant.startswith("bf16")
        else contextlib.nullcontext()
    )
    optim = torch.optim.Adam(net.parameters(), lr=1e-4, fused=device.type == "cuda")

    def train_step():
        with autocast:
            loss = forward(hmap, proprio).float().square().mean()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    def inference():
        with torch.no_grad(), autocast:
            forward(hmap, proprio)

    return {
        "encoder": name,
        "batch": batch,
        "variant": variant,
        "train_step_ms": _median_ms(train_step, device, warmup, repeats),
        "inference_ms": _median_ms(inference, device, warmup, repeats),
    }


def rollout_pass(name, rows, device, chunk_rows=None):
    """One no-grad critic pass over ``rows`` samples, in chunks of ``chunk_rows`` (None: one pass).

    Returns ms of the second of two passes; raises if the values are malformed. (The check is that it
    runs: no kernel row limit.)"""
    _, critic = _build(name, device)
    critic.module.max_rows = chunk_rows
    gen = torch.Generator(device=device).manual_seed(0)
    hmap = torch.randn(rows, 33, 21, 3, device=device, generator=gen)
    proprio = torch.randn(rows, 99, device=device, generator=gen)
    with torch.no_grad():  # warm-up pass: the first one at a new shape pays kernel selection and
        critic.module(hmap, proprio)  # allocation (the H100 run without it timed GLAD, the first, at 446 ms)
    _sync(device)
    start = time.perf_counter()
    with torch.no_grad():
        value = critic.module(hmap, proprio)
    _sync(device)
    if value.shape != (rows, 1) or not torch.isfinite(value).all():
        raise RuntimeError(f"{name}: bad value output {tuple(value.shape)}")
    return (time.perf_counter() - start) * 1e3


def _out_of_memory(device):
    """Release cached blocks after an OOM so the next measurement starts clean."""
    if device.type == "cuda":
        torch.cuda.empty_cache()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--device", default="cuda", choices=["cpu", "cuda"])
    parser.add_argument("--encoders", nargs="+", default=BENCH_ENCODERS, choices=BENCH_ENCODERS)
    parser.add_argument("--batches", nargs="+", type=int, default=[4096, 24576])
    parser.add_argument("--variants", default=None, help=f"comma list of {VARIANTS}")
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--rollout-batch", type=int, default=None, help="0 to skip; default 98304 on CUDA")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    device = torch.device(args.device)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda requested but CUDA is not available")
    variants = (args.variants or ("fp32,bf16_cl" if device.type == "cuda" else "fp32")).split(",")
    for variant in variants:
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; valid: {VARIANTS}")
    rollout_rows = (
        args.rollout_batch if args.rollout_batch is not None else (98304 if device.type == "cuda" else 0)
    )
    torch.backends.cudnn.benchmark = True
    torch.backends.cuda.matmul.allow_tf32 = True
    torch.backends.cudnn.allow_tf32 = True

    results = []
    print(f"{'encoder':<18}{'variant':<18}{'batch':>7}{'train ms':>11}{'infer ms':>11}")
    for variant in variants:
        for batch in args.batches:
            for name in args.encoders:
                try:
                    row = bench_one(name, batch, variant, device, args.warmup, args.repeats)
                except torch.OutOfMemoryError:
                    _out_of_memory(device)
                    row = {"encoder": name, "batch": batch, "variant": variant, "oom": True}
                    row.update(train_step_ms=float("nan"), inference_ms=float("nan"))
                results.append(row)
                print(
                    f"{name:<18}{variant:<18}{batch:>7}{row['train_step_ms']:>11.2f}{row['inference_ms']:>11.2f}"
                    + ("  (out of memory)" if row.get("oom") else "")
                )
    ratios = []
    for variant in variants:
        for batch in args.batches:
            by_name = {r["encoder"]: r for r in results if r["variant"] == variant and r["batch"] == batch}
            if "glad" in by_name:
                for base in ("ame", "ame_gc", "ame@ame_cnn", "ame_gc@ame_cnn"):
                    if base in by_name:
                        ratio = by_name["glad"]["train_step_ms"] / by_name[base]["train_step_ms"]
                        ratios.append({"variant": variant, "batch": batch, "vs": base, "train_ratio": ratio})
                        print(f"GLAD / {base:<15} train-step ratio ({variant}, batch {batch}): {ratio:.2f}")
    rollout = {}
    if rollout_rows:
        for name in args.encoders:
            for chunk in (None, 16384):
                try:
                    ms = rollout_pass(name, rollout_rows, device, chunk)
                except torch.OutOfMemoryError:
                    _out_of_memory(device)
                    print(f"critic pass over {rollout_rows} rows, {name}, chunk {chunk}: out of memory")
                    continue
                rollout[name] = {"ms": ms, "chunk_rows": chunk}
                print(f"critic pass over {rollout_rows} rows, {name}, chunk {chunk}: {ms:.1f} ms (fp32)")
                break
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or "cpu",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "warmup": args.warmup,
        "repeats": args.repeats,
        "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"),
    }
    payload = {"meta": meta, "results": results, "ratios": ratios, "rollout_pass_ms": rollout}
    (args.out / "encoders.json").write_text(json.dumps(payload, indent=2))
    print(f"wrote {args.out / 'encoders.json'}")


if __name__ == "__main__":
    main()
