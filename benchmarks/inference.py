"""Single-robot latency of the exported policy: median and p99 over ``--calls`` calls.

Usage (CPU, one core):   python benchmarks/inference.py --out bench_inference
GPU machine:             python benchmarks/inference.py --device cuda --out bench_inference

Per encoder (default GLAD, AME, AME-GC), a checkpoint (``--checkpoint``, else an untrained one written
by ``build_trainer(...).save()``; latency does not depend on the weights) goes through
``export_policy`` and is timed, batch 1, as:

- ``ort``: ``onnxruntime`` ``session.run`` of the exported file (CPU execution provider, ``--threads``
  intra-op threads): the number the 2 ms target (a tenth of the 20 ms control period) is about;
- ``runner``: the whole on-robot step, ``PolicyRunner.step`` (observation, 10 % map holes filled, ONNX);
- ``torch``: the same module in PyTorch eager (reference);
- with ``--device cuda``: ``torch_cuda`` (eager on the GPU, inputs copied in and the action copied out
  every call) and ``torch_cuda_graph`` (the same captured in a CUDA graph); ``ort_cuda`` when
  onnxruntime has the CUDA execution provider.

``--pin-core N`` pins the process to one CPU core. Writes ``inference.json`` and ``inference.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from glad_rl.deploy import PolicyRunner, RobotState, export_policy, load_deploy_policy, make_session
from glad_rl.envs.robots import g1
from glad_rl.modules import inject_map_holes
from glad_rl.training import build_trainer, small_demo_config


def _untrained_checkpoint(encoder: str, folder: Path) -> Path:
    cfg = small_demo_config(encoder=encoder, num_envs=1, out=str(folder / encoder))
    trainer = build_trainer(cfg)
    trainer.env.close()
    return trainer.save()


def _latency(fn, calls: int, warmup: int) -> dict:
    for _ in range(warmup):
        fn()
    times = np.empty(calls)
    for i in range(calls):
        start = time.perf_counter()
        fn()
        times[i] = time.perf_counter() - start
    ms = times * 1e3
    return {"median_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max()), "calls": calls}


def _inputs(runner: PolicyRunner, seed: int):
    """A standing robot's readings and a rough map with 10 % holes (NaN z)."""
    gen = torch.Generator().manual_seed(seed)
    state = RobotState(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), g1.STAND_JOINT_POS.astype(np.float32),
                       np.zeros(29))
    z = -g1.STAND_BASE_HEIGHT + 0.05 * torch.randn(33, 21, 1, generator=gen)
    hmap = torch.cat((torch.from_numpy(runner.map_grid_xy), z), dim=-1)
    holed, _ = inject_map_holes(hmap, 0.1, gen)
    return state, holed.numpy(), hmap


def bench_encoder(ckpt: Path, out: Path, args) -> dict:
    result = export_policy(ckpt, out / f"{result_name(ckpt)}.onnx")
    runner = PolicyRunner(result.onnx_path, threads=args.threads)
    state, holed, hmap = _inputs(runner, seed=0)
    command = np.array([0.5, 0.0, 0.0])
    rows = {}
    step = runner.step(state, command, holed)
    proprio, filled = step.proprio[None], step.height_map[None]
    session = make_session(result.onnx_path, threads=args.threads)
    feeds = {"proprio": proprio, "height_map": filled}
    rows["ort"] = _latency(lambda: session.run(None, feeds), args.calls, args.warmup)
    rows["runner"] = _latency(lambda: runner.step(state, command, holed), args.calls, args.warmup)
    module, _ = load_deploy_policy(ckpt)
    p_cpu, m_cpu = torch.from_numpy(proprio), torch.from_numpy(filled)
    with torch.no_grad():
        rows["torch"] = _latency(lambda: module(p_cpu, m_cpu), args.calls, args.warmup)
        if args.device == "cuda":
            rows.update(_cuda_rows(module, p_cpu, m_cpu, args))
    if args.device == "cuda" and "CUDAExecutionProvider" in _ort_providers():
        gpu_session = make_session(result.onnx_path, providers=["CUDAExecutionProvider"])
        rows["ort_cuda"] = _latency(lambda: gpu_session.run(None, feeds), args.calls, args.warmup)
    return {"encoder": result.metadata["encoder"], "k": result.metadata["k"],
            "parity_max_abs_diff": result.metadata["parity"]["max_abs_diff"], "rows": rows}


def result_name(ckpt: Path) -> str:
    return ckpt.parent.parent.name if ckpt.parent.name == "checkpoints" else ckpt.stem


def _ort_providers() -> list[str]:
    import onnxruntime

    return onnxruntime.get_available_providers()


def _cuda_rows(module, p_cpu: torch.Tensor, m_cpu: torch.Tensor, args) -> dict:
    """GPU latency including the host -> device copy of the observation and the device -> host action."""
    dev = torch.device("cuda")
    gpu = module.to(dev)
    p_pin, m_pin = p_cpu.pin_memory(), m_cpu.pin_memory()

    def eager():
        action, _ = gpu(p_pin.to(dev, non_blocking=True), m_pin.to(dev, non_blocking=True))
        return action.cpu()

    rows = {"torch_cuda": _latency(eager, args.calls, args.warmup)}
    p_dev, m_dev = p_pin.to(dev), m_pin.to(dev)
    stream = torch.cuda.Stream()
    stream.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(stream):
        for _ in range(3):
            gpu(p_dev, m_dev)
    torch.cuda.current_stream().wait_stream(stream)
    graph = torch.cuda.CUDAGraph()
    with torch.cuda.graph(graph):
        action_dev, _ = gpu(p_dev, m_dev)

    def replay():
        p_dev.copy_(p_pin, non_blocking=True)
        m_dev.copy_(m_pin, non_blocking=True)
        graph.replay()
        return action_dev.cpu()

    want = eager()
    if not torch.allclose(replay(), want, atol=1e-5):
        raise RuntimeError("CUDA graph replay does not reproduce the eager action")
    rows["torch_cuda_graph"] = _latency(replay, args.calls, args.warmup)
    module.to("cpu")
    return rows


def _markdown(results: list[dict], meta: dict) -> str:
    lines = [f"Machine: {meta['machine']}; torch {meta['torch']}, onnxruntime {meta['onnxruntime']}; "
             f"threads {meta['threads']}, pinned core {meta['pin_core']}; load average {meta['loadavg']}",
             "", "| encoder | path | median ms | p99 ms | mean ms | max ms |", "|---|---|---|---|---|---|"]
    for r in results:
        label = r["encoder"] + (f" (K={r['k']})" if r["k"] is not None else "")
        for path, t in r["rows"].items():
            cells = " | ".join(f"{t[k]:.3f}" for k in ("median_ms", "p99_ms", "mean_ms", "max_ms"))
            lines.append(f"| {label} | {path} | {cells} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--encoders", default="glad,ame,ame_gc", help="comma list (ignored with --checkpoint)")
    p.add_argument("--checkpoint", nargs="*", default=None, help="checkpoints to export and time instead")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    p.add_argument("--calls", type=int, default=1000)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--threads", type=int, default=1, help="onnxruntime / torch intra-op threads")
    p.add_argument("--pin-core", type=int, default=None, help="pin the process to this CPU core")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.pin_core is not None:
        os.sched_setaffinity(0, {args.pin_core})
    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import onnxruntime

    meta = {"machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores"
                       + (f", {torch.cuda.get_device_name()}" if args.device == "cuda" else ""),
            "torch": torch.__version__, "onnxruntime": onnxruntime.__version__, "threads": args.threads,
            "pin_core": args.pin_core, "loadavg": " ".join(f"{x:.1f}" for x in os.getloadavg()),
            "date": time.strftime("%Y-%m-%d")}
    with tempfile.TemporaryDirectory() as tmp:
        ckpts = ([Path(c) for c in args.checkpoint] if args.checkpoint else
                 [_untrained_checkpoint(e, Path(tmp)) for e in args.encoders.split(",")])
        results = [bench_encoder(c, out, args) for c in ckpts]
    meta["loadavg_after"] = " ".join(f"{x:.1f}" for x in os.getloadavg())
    (out / "inference.json").write_text(json.dumps({"meta": meta, "results": results}, indent=1))
    table = _markdown(results, meta)
    (out / "inference.md").write_text(table)
    print(table)


if __name__ == "__main__":
    main()
