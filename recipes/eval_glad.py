"""Evaluate checkpoints on the test courses (Tables I and II): the clone's entry of the command
``glad-eval`` (``glad_rl.commands.evaluate``; ``--help`` says everything)."""

import functools

from glad_rl.commands import evaluate as command

PROG = "eval_glad.py"
parse_args = functools.partial(command.parse_args, prog=PROG)
main = functools.partial(command.evaluate_checkpoints, prog=PROG)  # returns the tables' paths

if __name__ == "__main__":
    main()
