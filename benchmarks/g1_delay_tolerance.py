"""How old a state a shipped policy tolerates: the G1 bridge's control law against the simulated G1 in lock
step (no DDS, no clock), the controller handed the ``LowState_`` of ``d`` ms ago, for a set of ``d``.

    python benchmarks/g1_delay_tolerance.py --delays-ms 0 10 20 30 40 50 60
    python benchmarks/g1_delay_tolerance.py --checkpoint checkpoints/glad_s1_flat.pt --command 1,0,0 \
        --delays-ms 0 2 5 10 20 --seconds 10

For each delay: whether the robot was still in the policy phase after ``--seconds`` of policy, else the
damping reason and when (s after the hand-over), and the largest joint speed seen (rad/s). The state-age
bound of ``glad_rl.deploy.g1_safety.SafetyConfig`` is set from this (docs/BENCHMARKS.md). Prints JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", default="checkpoints/g1_stand_cpu.pt")
    p.add_argument("--delays-ms", type=float, nargs="+", default=[0, 10, 20, 30, 40, 50])
    p.add_argument("--seconds", type=float, default=8.0)
    p.add_argument("--command", default="0,0,0", help="vx m/s, vy m/s, yaw rate rad/s (slewed as the bridge "
                                                      "does)")
    args = p.parse_args()
    from glad_rl.cli import three_numbers

    command = three_numbers(args.command)
    if command is None:
        p.error(f"--command must be three comma-separated numbers, got {args.command!r}")
    from glad_rl.deploy import PolicyRunner, export_policy
    from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig
    from glad_rl.deploy.g1_sim import SimulatedG1, lockstep

    onnx = Path(tempfile.mkdtemp()) / "policy.onnx"
    export_policy(args.checkpoint, onnx)
    runner = PolicyRunner(onnx)
    # The state arrives (late) every period, so the age bound never trips: what ends a run is the physics.
    config = dataclasses.replace(SafetyConfig(), state_timeout_s=1e3)
    rows = []
    for delay in args.delays_ms:
        controller = G1Controller(runner, config, command=command, auto_advance=True)
        steps = lockstep(controller, SimulatedG1(), config.ramp_s + args.seconds, state_delay_s=delay / 1e3)
        policy = [s for s in steps if s.phase in ("policy", "damping")]
        damped = next((s for s in policy if s.phase == "damping"), None)
        rows.append({
            "delay_ms": delay,
            "outcome": "no fault" if damped is None else "damping",
            "reason": controller.reason,
            "damped_after_s": None if damped is None else round(damped.time_s - policy[0].time_s, 2),
            "max_joint_speed": round(max(s.max_joint_speed for s in policy), 2),
            "min_base_z": round(min(s.base_z for s in policy), 3),
        })
        print(json.dumps(rows[-1]), flush=True)


if __name__ == "__main__":
    main()
