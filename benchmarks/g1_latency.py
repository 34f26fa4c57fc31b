"""lowstate -> lowcmd latency of the G1 bridge against the simulated G1 (two processes, DDS on loopback).

    python benchmarks/g1_latency.py --checkpoint checkpoints/g1_stand_cpu.pt --seconds 20

For every command the sim applied: ``end_to_end`` = its arrival at the sim - the publication of the
``LowState_`` it was computed from (includes the wait for the 50 Hz tick, up to one 2 ms state period);
``bridge`` = the bridge sending it - that state's arrival at the bridge. Commands are matched by CRC,
states by
tick; both processes read the same CLOCK_MONOTONIC. Prints JSON (ms: median, p99, max).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="checkpoints/g1_stand_cpu.pt")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--domain", type=int, default=38)
    args = p.parse_args()
    from glad_rl.deploy import PolicyRunner, export_policy
    from glad_rl.deploy.dds import DdsNode, loopback_config
    from glad_rl.deploy.g1_bridge import DdsMapSource, G1Bridge
    from glad_rl.deploy.g1_safety import G1Controller
    from glad_rl.deploy.g1_sim import SimConfig, SimProcess

    onnx = Path(tempfile.mkdtemp()) / "policy.onnx"
    export_policy(args.checkpoint, onnx)
    runner = PolicyRunner(onnx)
    config = loopback_config()
    with SimProcess(SimConfig(args.domain, config, tuple(map(tuple, runner.map_grid_xy.tolist())))) as sim:
        node = DdsNode(args.domain, config)
        bridge = G1Bridge(node, G1Controller(runner, auto_advance=True), DdsMapSource(node)).start()
        bridge.wait_for_phase("policy", 30.0)
        sim.release()
        time.sleep(args.seconds)
        bridge.stop()
        log, stats = sim.log(), sim.stats()
    published = dict(log["published"])
    arrived = dict(log["received"])
    end_to_end, inside = [], []
    for r in bridge.records:
        if r.crc in arrived and r.tick in published and r.phase == "policy":
            end_to_end.append(arrived[r.crc] - published[r.tick])
            inside.append(r.sent_s - r.state_received_s)

    def summary(x):
        ms = np.asarray(x) * 1e3
        return {
            "n": int(ms.size),
            "median": round(float(np.median(ms)), 3),
            "p99": round(float(np.percentile(ms, 99)), 3),
            "max": round(float(ms.max()), 3),
        }

    print(
        json.dumps(
            {
                "end_to_end_ms": summary(end_to_end),
                "bridge_ms": summary(inside),
                "loop": bridge.timing_summary(),
                "phase": bridge.phase,
                "reason": bridge.controller.reason,
                "sim_states_per_s": stats["states"] / max(1e-9, args.seconds),
                "base_z": stats["base_z"],
            },
            indent=1,
        )
    )


if __name__ == "__main__":
    main()
