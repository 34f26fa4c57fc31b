"""Stand check of a checkpoint: 16 robots, zero command, flat ground, CPU MuJoCo, 10 s, the policy's mean
action; passes at >= 90 % still up, mean base height >= 0.6 m and mean drift <= 0.5 m
(``glad_rl.eval.stand``).

    python recipes/eval_stand.py --checkpoint checkpoints/g1_stand_cpu.pt --out runs/stand.json

Writes the numbers as JSON to ``--out`` (when given; an existing file is refused unless ``--force``),
prints one line, and exits 0 when the check passes, 1 when it fails, 2 on bad input.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from glad_rl.cli import DefaultsHelpFormatter, OneLineErrorParser, fail, one_line_errors
from glad_rl.outputs import FORCE_HELP, refuse_existing

PROG = "glad-stand-check"
RECIPE = "recipes/eval_stand.py"


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    p = OneLineErrorParser(prog=prog, description=__doc__.split("\n\n")[0],
                           formatter_class=DefaultsHelpFormatter)
    p.add_argument("--checkpoint", required=True, help="PPO checkpoint (.pt)")
    p.add_argument("--robots", type=int, default=16, help="robots on flat ground")
    p.add_argument("--duration", type=float, default=10.0, help="seconds")
    p.add_argument("--seed", type=int, default=0, help="seed of the env's draws")
    p.add_argument("--out", default=None, help="JSON file to write")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    args = p.parse_args(argv)
    with one_line_errors(prog):
        if args.out is not None:
            refuse_existing("--out", args.out, [args.out], args.force)
    if not Path(args.checkpoint).is_file():
        fail(prog, f"--checkpoint {args.checkpoint}: no such file")
    from glad_rl.eval.stand import StandCheckConfig, stand_check

    cfg = StandCheckConfig(num_robots=args.robots, duration_s=args.duration, seed=args.seed)
    with one_line_errors(prog):
        cfg.validate()
        result = stand_check(args.checkpoint, cfg)
    print(result.summary())
    if args.out is not None:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        record = {"checkpoint": args.checkpoint, **result.to_dict()}
        Path(args.out).write_text(json.dumps(record, indent=2) + "\n")
        print(f"wrote {args.out}")
    return 0 if result.passed else 1


if __name__ == "__main__":
    sys.exit(main())
