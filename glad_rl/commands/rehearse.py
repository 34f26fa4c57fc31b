"""Rehearse deployment: an exported policy drives a plain CPU MuJoCo G1 at 50 Hz on flat ground.

    python recipes/export_policy.py --checkpoint checkpoints/g1_stand_cpu.pt --out policy.onnx
    python recipes/rehearse_policy.py --policy policy.onnx --seconds 10

No glad_rl env is involved (``glad_rl.deploy.rehearse``): each control period the robot's readings go
through ``glad_rl.deploy.PolicyRunner`` (``policy.onnx`` and its ``policy.json``) and its PD targets drive
MuJoCo's position actuators. The default command is zero, what the shipped policy
(checkpoints/g1_stand_cpu.pt, which stands) is for; a walking policy takes e.g. ``--command 1,0,0``.
Prints one line; exits 0 when the robot stayed up, 1 when it fell, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, one_line_errors

PROG = "glad-rehearse"
RECIPE = "recipes/rehearse_policy.py"


def parse_args(argv: list[str] | None = None, prog: str = PROG) -> argparse.Namespace:
    from glad_rl.commands import describe

    p = OneLineErrorParser(prog=prog, description=describe(__doc__, RECIPE, prog),
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--policy", required=True, help="exported ONNX policy (its .json sidecar beside it)")
    p.add_argument("--command", default="0,0,0", help="vx m/s, vy m/s, yaw rate rad/s, comma-separated")
    p.add_argument("--seconds", type=float, default=5.0, help="rehearsal length (stops early at a fall)")
    args = p.parse_args(argv)
    try:
        args.command = tuple(float(v) for v in args.command.split(","))
    except ValueError:
        p.error(f"--command must be three comma-separated numbers, got {args.command!r}")
    if len(args.command) != 3:
        p.error(f"--command must be three comma-separated numbers (vx, vy, yaw rate), got {args.command}")
    if not args.seconds > 0:
        p.error(f"--seconds must be > 0, got {args.seconds}")
    return args


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    args = parse_args(argv, prog)
    if not Path(args.policy).is_file():
        fail(prog, f"--policy {args.policy}: no such file")
    from glad_rl.deploy import rehearse

    with one_line_errors(prog):
        result = rehearse(args.policy, command=args.command, seconds=args.seconds)
    how = f"fell after {result.time_s:.2f} s" if result.fell else f"stayed up for {result.time_s:.1f} s"
    print(f"{args.policy} on plain MuJoCo at command {args.command}: {how}, pelvis moved "
          f"{result.distance_x:+.3f} m along x and {result.lateral_y:+.3f} m along y")
    return 1 if result.fell else 0


if __name__ == "__main__":
    sys.exit(main())
