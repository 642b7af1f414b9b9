"""The ``rigcal`` command line: ``run`` parses and dispatches, one module per subcommand turns its
arguments into typed options, calls a service and prints the result (or ``--json``)."""

from .run import build_parser, emit, main

__all__ = ["build_parser", "emit", "main"]
