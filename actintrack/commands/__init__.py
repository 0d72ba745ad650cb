"""Subcommands of the ``actintrack`` console script.

Each module here (not starting with an underscore) defines

- ``NAME``: the subcommand's name,
- ``HELP``: one line for ``actintrack --help``,
- ``add_arguments(parser)``: its options,
- ``run(args) -> int``: the work; raise :class:`actintrack.errors.ActintrackError`
  for bad input and :class:`actintrack.errors.NumericalError` for a numerical
  failure (``actintrack.cli.main`` turns these, ``OSError``, SIGINT and SIGTERM
  into one line and an exit code), and write an output folder through
  :func:`actintrack.outputs.staged_output` (locked, swapped in whole).

``actintrack.cli`` discovers them, so adding a subcommand touches no other file.
"""
