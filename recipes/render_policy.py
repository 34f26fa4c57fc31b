"""Render a trained policy (PNG frames, a strip, a video): the clone's entry of the command
``glad-render`` (``glad_rl.commands.render``; ``--help`` says everything)."""

import functools
import sys

from glad_rl.commands import render as command

PROG = "render_policy.py"
parse_args = functools.partial(command.parse_args, prog=PROG)
main = functools.partial(command.main, prog=PROG)

if __name__ == "__main__":
    sys.exit(main())
