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

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, one_line_errors, three_numbers

PROG = "glad-rehearse"
RECIPE = "recipes/rehearse_policy.py"


def parse_args(argv: list[str] | None = None, prog: str = PROG) -> argparse.Namespace:
    from glad_rl.commands import describe

    p = OneLineErrorParser(prog=prog, description=describe(__doc__, RECIPE, prog),
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--policy", required=True, help="exported ONNX policy (its .json sidecar beside it)")
    p.add_argument("--command", default="0,0,0", help="vx m/s, vy m/s, yaw rate rad/s, comma-separated")
    p.add_argument("--seconds", type=float, default=5.0, help="rehearsal length (stops early at a fall)")
    p.add_argument("--command-slew", default=None,
                   help="the command from zero at most this much per second, as the G1 bridge applies it "
                        "(vx and vy m/s per s, yaw rate rad/s per s, comma-separated; the bridge's default "
                        "is 0.5,0.5,1.0) (default: the whole command from the first period)")
    args = p.parse_args(argv)
    text, args.command = args.command, three_numbers(args.command)
    if args.command is None:
        p.error(f"--command must be three comma-separated numbers (vx, vy, yaw rate), got {text!r}")
    if args.command_slew is not None:
        text, args.command_slew = args.command_slew, three_numbers(args.command_slew)
        if args.command_slew is None or not all(rate > 0 for rate in args.command_slew):
            p.error(f"--command-slew must be three comma-separated rates > 0, got {text!r}")
    if not args.seconds > 0:
        p.error(f"--seconds must be > 0, got {args.seconds}")
    return args


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    args = parse_args(argv, prog)
    if not Path(args.policy).is_file():
        fail(prog, f"--policy {args.policy}: no such file")
    import numpy as np

    from glad_rl.deploy import rehearse
    from glad_rl.deploy.g1_safety import SafetyConfig

    with one_line_errors(prog):
        result = rehearse(args.policy, command=args.command, seconds=args.seconds,
                          command_slew=args.command_slew)
    how = f"fell after {result.time_s:.2f} s" if result.fell else f"stayed up for {result.time_s:.1f} s"
    bound = SafetyConfig().max_joint_vel
    step, joint = np.unravel_index(np.argmax(result.joint_speed), result.joint_speed.shape)
    fast = int((result.joint_speed > bound).any(-1).sum())
    print(f"{args.policy} on plain MuJoCo at command {args.command}: {how}, pelvis moved "
          f"{result.distance_x:+.3f} m along x and {result.lateral_y:+.3f} m along y; fastest joint "
          f"{result.joint_speed[step, joint]:.2f} rad/s ({result.joint_names[joint]} at "
          f"{(step + 1) * result.dt:.2f} s), {fast} of {len(result.joint_speed)} periods above the G1 "
          f"bridge's {bound:g} rad/s")
    return 1 if result.fell else 0


if __name__ == "__main__":
    sys.exit(main())
