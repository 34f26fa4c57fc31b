"""Watch a policy live in MuJoCo's window or a browser page, with its attention on the terrain: the clone's
entry of the command ``glad-play`` (``glad_rl.commands.play``; ``--help`` says everything)."""

import functools
import sys

from glad_rl.commands import play as command

PROG = "play.py"
main = functools.partial(command.main, prog=PROG)

if __name__ == "__main__":
    sys.exit(main())
