"""Stand check of a checkpoint (16 robots, zero command, flat ground, 10 s): the clone's entry of the
command ``glad-stand-check`` (``glad_rl.commands.stand_check``; ``--help`` says everything)."""

import functools
import sys

from glad_rl.commands import stand_check as command

PROG = "eval_stand.py"
main = functools.partial(command.main, prog=PROG)

if __name__ == "__main__":
    sys.exit(main())
