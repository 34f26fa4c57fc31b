"""Train a G1 perceptive-locomotion policy with PPO: the clone's entry of the command ``glad-train``
(``glad_rl.commands.train``; ``--help`` says everything)."""

import functools
import sys

try:
    from glad_rl.commands import train as command
except KeyboardInterrupt:  # Ctrl-C while glad_rl imports: one line, as in the command's own imports
    print("ppo_glad.py: interrupted while starting: nothing saved", file=sys.stderr)
    sys.exit(130)

PROG = "ppo_glad.py"
parse_args = functools.partial(command.parse_args, prog=PROG)
main = functools.partial(command.train, prog=PROG)  # returns "done", "interrupted" or "nan"
_exit_status = command.exit_status

if __name__ == "__main__":
    sys.exit(_exit_status(main()))
