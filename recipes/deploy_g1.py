"""Run an exported policy on a Unitree G1 through its DDS interface (rt/lowstate in, rt/lowcmd out, 50 Hz).

    python recipes/deploy_g1.py --policy policy.onnx --interface enp3s0      # a real G1 (domain 0)
    python recipes/deploy_g1.py --policy policy.onnx --sim --seconds 20      # the simulated G1 on loopback
    python recipes/deploy_g1.py --policy walk.onnx --interface enp3s0 --sticks --max-vx 0.5  # walk by remote

On the robot: zero torque first; Enter (or start on the remote) ramps to the stand pose in --ramp-s; Enter
again (or A) hands over to the policy. Ctrl-C (or select) is an e-stop: damping, for good; a second Ctrl-C
exits. The policy's velocity command is --command (default zero: stand), or with --sticks the remote's sticks
as in unitree_rl_gym's deploy_real.py (left stick forward: vx up to --max-vx; right stick sideways: yaw rate
up to --max-yaw-rate; vx only forward, vy 0, as the paper trains); a command beyond the range the policy was
trained on (its sidecar's env config) is refused, and the policy's command follows the asked one at most
--command-slew per second (from zero when the policy takes over). The map comes from the glad/height_map
topic (the simulated G1 publishes the ground truth); without a fresh map the bridge does not run the policy
(damping). See the README's "On a real G1".
"""

from __future__ import annotations

import logging
import math
import sys
import threading
import time
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, three_numbers

PROG = "deploy_g1.py"
SIM_DOMAIN = 1  # unitree_mujoco's simulator uses domain 1 on lo


def main(argv: list[str] | None = None) -> int:
    p = OneLineErrorParser(
        prog=PROG, description=__doc__.split("\n\n")[0], formatter_class=DefaultsHelpFormatter
    )
    p.add_argument(
        "--policy", required=True, help="policy.onnx from recipes/export_policy.py (its .json beside it)"
    )
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--interface", help="network interface wired to the robot (ip link; e.g. enp3s0)")
    where.add_argument(
        "--sim", action="store_true", help="start the simulated G1 (loopback, domain 1) instead"
    )
    p.add_argument("--ramp-s", type=float, default=2.0, help="start-up ramp to the stand pose, s")
    p.add_argument("--state-timeout-s", type=float, default=0.04, help="damping when lowstate is older, s")
    p.add_argument("--map-timeout-s", type=float, default=0.2, help="damping when the map is older, s")
    p.add_argument(
        "--max-joint-vel",
        type=float,
        default=10.0,
        help="damping when a joint turns faster, rad/s (Unitree's joint_vel_out_of_limit default)",
    )
    p.add_argument(
        "--seconds", type=float, default=None, help="stop after this long (default: run until Ctrl-C)"
    )
    command = p.add_mutually_exclusive_group()
    command.add_argument(
        "--command", default="0,0,0", help="fixed command: vx m/s, vy m/s, yaw rate rad/s, comma-separated"
    )
    command.add_argument("--sticks", action="store_true", help="the remote's sticks give the command")
    p.add_argument("--max-vx", type=float, default=1.0, help="--sticks: vx at full deflection, m/s")
    p.add_argument(
        "--max-yaw-rate", type=float, default=0.5, help="--sticks: yaw rate at full deflection, rad/s"
    )
    p.add_argument(
        "--command-slew",
        default=None,
        help="the most the policy's command changes per second: vx and vy m/s per s, yaw rate rad/s per s, "
        "comma-separated; inf passes a component straight through (default: SafetyConfig's, 0.5,0.5,1.0)",
    )
    args = p.parse_args(argv)
    fixed = three_numbers(args.command)
    if fixed is None or not all(map(math.isfinite, fixed)):
        p.error(f"--command must be three finite comma-separated numbers (vx,vy,yaw), got {args.command!r}")
    slew = {}
    if args.command_slew is not None:
        rates = three_numbers(args.command_slew)
        if rates is None or not all(rate > 0 for rate in rates):
            p.error(f"--command-slew must be three comma-separated rates > 0 (vx,vy,yaw per s), got "
                    f"{args.command_slew!r}")
        slew = {"command_slew": rates}
    if not Path(args.policy).is_file():
        fail(PROG, f"--policy {args.policy}: no such file")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")

    try:
        from glad_rl.deploy import PolicyRunner
        from glad_rl.deploy.dds import ROBOT_DOMAIN, DdsNode, interface_config, loopback_config
        from glad_rl.deploy.g1_bridge import DdsMapSource, G1Bridge
        from glad_rl.deploy.g1_remote import StickCommand, check_trained_range
        from glad_rl.deploy.g1_safety import G1Controller, SafetyConfig
    except ImportError as err:
        fail(PROG, f"{err}; install the g1 extra (README, 'On a real G1')")
    try:
        runner = PolicyRunner(args.policy)
        safety = SafetyConfig(
            ramp_s=args.ramp_s,
            state_timeout_s=args.state_timeout_s,
            map_timeout_s=args.map_timeout_s,
            max_joint_vel=args.max_joint_vel,
            **slew,
        )
        sticks = None
        if args.sticks:
            sticks = StickCommand(max_vx=args.max_vx, max_yaw_rate=args.max_yaw_rate)
            check_trained_range(runner.meta, (0.0, args.max_vx), args.max_yaw_rate)
        else:
            check_trained_range(runner.meta, (fixed[0], fixed[0]), abs(fixed[2]), fixed[1])
        controller = G1Controller(runner, safety, command=fixed, auto_advance=args.sim)
    except ValueError as err:
        fail(PROG, str(err))
    sim = None
    if args.sim:
        from glad_rl.deploy.g1_sim import SimConfig, SimProcess

        config = loopback_config()
        sim = SimProcess(SimConfig(SIM_DOMAIN, config, tuple(map(tuple, runner.map_grid_xy.tolist()))))
        node = DdsNode(SIM_DOMAIN, config)
    else:
        node = DdsNode(ROBOT_DOMAIN, interface_config(args.interface))
    bridge = G1Bridge(node, controller, DdsMapSource(node), sticks=sticks)
    if not args.sim:

        def keys():
            for _ in sys.stdin:
                bridge.advance()

        threading.Thread(target=keys, daemon=True).start()
        print(
            "zero torque. Enter: ramp to the stand pose; Enter again: the policy; Ctrl-C: e-stop", flush=True
        )
    with bridge.signals_estop():
        bridge.start()
        released_xy = None
        if sim is not None and bridge.wait_for_phase("policy", 30.0):
            sim.release()  # out of the gantry once the policy holds the robot
            released_xy = sim.stats()["base_xy"]
        end = None if args.seconds is None else time.monotonic() + args.seconds
        while bridge._thread.is_alive() and (end is None or time.monotonic() < end):
            time.sleep(0.1)
        bridge.stop()
    node.close()
    print(f"ended in {bridge.phase} ({bridge.controller.reason or 'no fault'}): {bridge.timing_summary()}")
    if sim is not None:
        stats = sim.stats()
        moved = ""
        if released_xy is not None:
            dx, dy = (b - a for a, b in zip(released_xy, stats["base_xy"], strict=True))
            moved = f", moved {dx:+.3f} m along x and {dy:+.3f} m along y since its release"
        print(f"simulated G1: {stats['base_z']:.3f} m pelvis height{moved}")
        sim.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
