"""Export a trained actor for on-robot inference (ONNX + JSON sidecar): the clone's entry of the command
``glad-export`` (``glad_rl.commands.export``; ``--help`` says everything)."""

import functools
import sys

from glad_rl.commands import export as command

PROG = "export_policy.py"
parse_args = functools.partial(command.parse_args, prog=PROG)
main = functools.partial(command.main, prog=PROG)

if __name__ == "__main__":
    sys.exit(main())
