"""Watch a policy live in MuJoCo's window or a browser page, with its attention on the terrain: the
``glad-play`` command of an installed glad_rl (``glad_rl.commands.play``); ``--help`` lists the flags."""

import sys

from glad_rl.commands.play import main

if __name__ == "__main__":
    sys.exit(main())
