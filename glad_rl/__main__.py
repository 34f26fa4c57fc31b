"""``python -m glad_rl``: the installed commands, one line each, and where to read more."""

from __future__ import annotations

import sys

from glad_rl.commands import command_summary, installed_commands


def main() -> int:
    commands = installed_commands()
    if not commands:
        print("glad_rl is not installed (pip install -e . in the clone): no commands; the clone's recipes/ "
              "run the same programs")
        return 1
    print("glad_rl commands, each with --help (in a clone of the repository, the recipe beside each runs "
          "the same program):")
    rows = [(name, *command_summary(target)) for name, target in commands.items()]
    width, recipe_width = max(len(r[0]) for r in rows), max(len(r[2] or "") for r in rows)
    for name, summary, recipe in rows:
        print(f"  {name:<{width}}  {recipe or '':<{recipe_width}}  {summary}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
