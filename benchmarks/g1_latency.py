"""lowstate -> lowcmd latency of the G1 bridge against the simulated G1 (two processes, DDS on loopback).

    python benchmarks/g1_latency.py --checkpoint checkpoints/g1_stand_cpu.pt --seconds 20

The shipped stand policy through the bridge, out of the gantry. For every policy command the sim applied:
``end_to_end`` = its arrival at the sim - the publication of the ``LowState_`` it was computed from (includes
the wait for the 50 Hz tick, up to one 2 ms state period, and the control step); ``bridge`` = the bridge
sending it - that state's arrival at the bridge, = ``state_age_at_tick`` (the tick's start - that arrival)
+ ``step`` (the control step: policy, map, encoding, write).
Commands are matched by CRC, states by tick; both processes read the same CLOCK_MONOTONIC. The bridge runs
with a 1 s state-age bound so that a late state on a loaded machine does not end the measurement (the
default bound is 40 ms). Prints JSON (ms: median, p99, max), with the sim's real-time report, the load,
and ``codec_us``: one ``LowState_`` through ``glad_rl.deploy.cdr`` and through cyclonedds' own serializer.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np


def summary(seconds) -> dict:
    ms = np.asarray(seconds) * 1e3
    return {
        "n": int(ms.size),
        "median": round(float(np.median(ms)), 3),
        "p99": round(float(np.percentile(ms, 99)), 3),
        "max": round(float(ms.max()), 3),
    }


def codec_us(repeats: int = 200) -> dict:
    """Median µs to decode / encode one ``LowState_`` with glad_rl's numpy CDR and with cyclonedds."""
    from glad_rl.deploy import cdr
    from glad_rl.deploy import unitree_hg as hg

    state = {"motor_state.q": np.linspace(-1, 1, 35), "imu_state.quaternion": [1, 0, 0, 0]}
    data = cdr.LOWSTATE.encode(state)
    fields, msg = cdr.LOWSTATE.decode(data), hg.LowState_.deserialize(data)
    cases = {
        "cdr_decode": lambda: cdr.LOWSTATE.decode(data),
        "cdr_encode": lambda: cdr.LOWSTATE.encode(fields),
        "cyclonedds_deserialize": lambda: hg.LowState_.deserialize(data),
        "cyclonedds_serialize": msg.serialize,
    }
    out = {}
    for name, call in cases.items():
        times = []
        for _ in range(repeats):
            t = time.perf_counter()
            call()
            times.append(time.perf_counter() - t)
        out[name] = round(float(np.median(times)) * 1e6, 1)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="checkpoints/g1_stand_cpu.pt")
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--domain", type=int, default=38)
    args = p.parse_args()
    from glad_rl.deploy import PolicyRunner, export_policy
    from glad_rl.deploy.dds import DdsNode, loopback_config
    from glad_rl.deploy.g1_bridge import DdsMapSource, G1Bridge
    from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig
    from glad_rl.deploy.g1_sim import SimConfig, SimProcess

    onnx = Path(tempfile.mkdtemp()) / "policy.onnx"
    export_policy(args.checkpoint, onnx)
    runner = PolicyRunner(onnx)
    config = loopback_config()
    load_before = os.getloadavg()
    with (SimProcess(SimConfig(args.domain, config, tuple(map(tuple, runner.map_grid_xy.tolist())))) as sim,
          DdsNode(args.domain, config) as node):
        controller = G1Controller(runner, SafetyConfig(state_timeout_s=1.0), auto_advance=True)
        bridge = G1Bridge(node, controller, DdsMapSource(node)).start()
        if not bridge.wait_for_phase("policy", 30.0):
            raise SystemExit(f"the bridge did not reach the policy: {controller.phase} ({controller.reason})")
        sim.release()
        sim.reset_extremes()
        before = sim.stats()
        time.sleep(args.seconds)
        after = sim.stats()
        bridge.stop()
        log = sim.log()
    published, arrived = dict(log["published"]), dict(log["received"])
    end_to_end, inside, age, step = [], [], [], []
    for r in bridge.records:
        if r.phase == "policy" and r.crc in arrived and r.tick in published:
            end_to_end.append(arrived[r.crc] - published[r.tick])
            inside.append(r.sent_s - r.state_received_s)
            age.append(r.start_s - r.state_received_s)
            step.append(r.sent_s - r.start_s)
    print(json.dumps({
        "end_to_end_ms": summary(end_to_end),
        "bridge_ms": summary(inside),
        "state_age_at_tick_ms": summary(age),
        "step_ms": summary(step),
        "loop": bridge.timing_summary(),
        "sim": {k: round(v, 2) for k, v in sim.real_time(before, after).items()},
        "phase": bridge.phase,
        "reason": controller.reason,
        "base_z": round(after["base_z"], 3),
        "load_average_before_after": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "cpu_count": os.cpu_count(),
        "codec_us": codec_us(),
    }, indent=1))


if __name__ == "__main__":
    main()
