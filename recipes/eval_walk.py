"""Locomotion-quality check of a checkpoint: forward speed, tracking error, yaw drift, falls, distance,
foot air time and stance slip at fixed forward commands (``glad_rl.eval.walk``).

    python recipes/eval_walk.py --checkpoint runs/glad_s1/checkpoints/last.pt --out runs/walk  # 64 robots
    python recipes/eval_walk.py --checkpoint CKPT --terrain layout --level 3 --backend warp --device cuda \\
        --out runs/walk_l3

Defaults: 64 robots per command, vx in {0.5, 1.0, 1.5} m/s, 10 s each, measured after a 2 s settle,
stage-1 env (no noise or pushes), the env config the checkpoint holds otherwise; ``--env FIELD=VALUE``
changes a field of it (a robustness check: ``--env action_delay_substeps=2`` acts 8 ms late). Writes
``walk.json`` and ``walk.md`` under ``--out`` (refused where they exist, unless ``--force``) and prints the
table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, error, fail, parse_field_value, quiet_warp
from glad_rl.outputs import FORCE_HELP, refuse_existing

PROG = "eval_walk.py"
#: The files written under --out.
OUTPUTS = ("walk.json", "walk.md")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n\n")[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="PPO checkpoint (.pt)")
    p.add_argument("--backend", default="cpu", choices=("cpu", "warp"),
                   help="physics: cpu (MuJoCo C on threads) or warp (MuJoCo-Warp)")
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda or cuda:N")
    p.add_argument("--robots", type=int, default=64, help="robots per command")
    p.add_argument("--commands", default="0.5,1.0,1.5", help="comma-separated forward commands (m/s)")
    p.add_argument("--duration", type=float, default=10.0, help="seconds per command")
    p.add_argument("--settle", type=float, default=2.0, help="seconds before measuring")
    p.add_argument("--terrain", default="flat", choices=("flat", "layout"),
                   help="flat ground, or the stage's curriculum layout at --level")
    p.add_argument("--level", type=int, default=0, help="curriculum level of every robot (--terrain layout)")
    p.add_argument("--env-stage", type=int, default=1, choices=(1, 2),
                   help="env randomisation of this training stage (1: none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the env's draws")
    p.add_argument("--env", type=parse_field_value, action="append", default=[], metavar="FIELD=VALUE",
                   help="an override of the checkpoint's env config, repeatable (glad_rl.envs.config."
                        "override_names), VALUE as JSON; e.g. --env action_delay_substeps=2")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    if Path(args.out).exists() and not Path(args.out).is_dir():
        p.error(f"--out {args.out} is a file, not a directory; pass a directory")
    try:
        args.commands = tuple(float(v) for v in args.commands.split(",") if v.strip())
    except ValueError:
        p.error(f"--commands must be comma-separated numbers, got {args.commands!r}")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.backend == "warp":
        quiet_warp(args.device)
    from glad_rl.envs import make_env
    from glad_rl.envs.config import with_overrides, with_stage
    from glad_rl.eval.walk import WalkCheckConfig, walk_check, walk_markdown, write_walk_results
    from glad_rl.training.checkpoint import load_checkpoint
    from glad_rl.training.trained_policy import checkpoint_env_config, load_policy

    cfg = WalkCheckConfig(commands=args.commands, num_robots=args.robots, duration_s=args.duration,
                          settle_s=args.settle, terrain=args.terrain, level=args.level, seed=args.seed)
    try:
        cfg.validate()
        state = load_checkpoint(args.checkpoint)
        env_cfg = with_overrides(with_stage(checkpoint_env_config(state), args.env_stage), **dict(args.env))
        refuse_existing("--out", args.out, [Path(args.out) / name for name in OUTPUTS], args.force)
    except (ValueError, FileNotFoundError) as err:
        return error(PROG, str(err))
    policy = load_policy(args.checkpoint, device=args.device)

    def build(vx: float):
        env = make_env(backend=args.backend, num_envs=args.robots,
                       terrain=None if args.terrain == "layout" else "flat", device=args.device,
                       seed=args.seed, config=env_cfg, fixed_command=(vx, 0.0, 0.0),
                       episode_length_s=args.duration + 1)
        # walk_check puts the robots on --level through the env's terrain_level reset input
        if args.terrain == "layout" and args.level >= env.scene.num_levels:
            env.close()
            fail(PROG, f"--level {args.level} is outside 0..{env.scene.num_levels - 1}")
        return env

    results = walk_check(policy, build, cfg)
    meta = {"checkpoint": args.checkpoint, "iteration": int(state["iteration"]), "encoder": state["encoder"],
            "backend": args.backend, "device": args.device, "env_stage": args.env_stage,
            "env_overrides": dict(args.env),
            "config": {k: v for k, v in vars(cfg).items()}}
    path = write_walk_results(results, args.out, meta)
    print(walk_markdown(results))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
