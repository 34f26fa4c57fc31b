"""Stand check of a checkpoint: 16 robots, zero command, flat ground, CPU MuJoCo, 10 s, the policy's mean
action; passes at >= 90 % still up, mean base height >= 0.6 m and mean drift <= 0.5 m
(``glad_rl.eval.stand``).

    python recipes/eval_stand.py --checkpoint checkpoints/g1_stand_cpu.pt --out runs/stand.json

Writes the numbers as JSON to ``--out`` (when given), prints one line, and exits 0 when the check passes,
1 when it fails, 2 on bad input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail

PROG = "eval_stand.py"


def main(argv: list[str] | None = None) -> int:
    p = OneLineErrorParser(prog=PROG, description=__doc__.split("\n\n")[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="PPO checkpoint (.pt)")
    p.add_argument("--robots", type=int, default=16, help="robots on flat ground")
    p.add_argument("--duration", type=float, default=10.0, help="seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the env's draws")
    p.add_argument("--out", default=None, help="JSON file to write (refused if it exists)")
    args = p.parse_args(argv)
    if args.out is not None and Path(args.out).exists():
        fail(PROG, f"--out {args.out} exists; pick a new file")
    if not Path(args.checkpoint).is_file():
        fail(PROG, f"--checkpoint {args.checkpoint}: no such file")
    from glad_rl.eval.stand import StandCheckConfig, stand_check

    cfg = StandCheckConfig(num_robots=args.robots, duration_s=args.duration, seed=args.seed)
    try:
        cfg.validate()
        result = stand_check(args.checkpoint, cfg)
    except ValueError as err:
        fail(PROG, str(err))
    print(result.summary())
    if args.out is not None:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        record = {"checkpoint": args.checkpoint, **result.to_dict()}
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
