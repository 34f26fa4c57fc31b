"""The command-line programs: one module per command, each with ``main(argv=None) -> int`` (the exit
status) and ``RECIPE``, the ``recipes/`` script of the clone that calls the same function; installed as
the console scripts of pyproject.toml's ``[project.scripts]``."""
