"""Rehearse deployment (an exported policy on plain MuJoCo at 50 Hz): the clone's entry of the command
``glad-rehearse`` (``glad_rl.commands.rehearse``; ``--help`` says everything)."""

import functools
import sys

from glad_rl.commands import rehearse as command

PROG = "rehearse_policy.py"
parse_args = functools.partial(command.parse_args, prog=PROG)
main = functools.partial(command.main, prog=PROG)

if __name__ == "__main__":
    sys.exit(main())
