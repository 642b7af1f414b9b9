"""The ``rigcal`` command line: ``run`` parses and dispatches, one module per subcommand turns its
arguments into typed options, calls a service and prints the result (or ``--json``)."""

import os

# OpenBLAS's thread pool spins when the cores are busy: the solvers' small dense products and
# factorisations (a Schur complement of some hundred unknowns) took 10 to 1000 times longer with
# its default threads on two loaded cores, and the generic-fisheye demo 35 s of CPU against 11 s
# with one thread. The command line runs one BLAS thread unless told otherwise (numpy is first
# imported after this line, by the command that needs it; a detection pool's workers inherit it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .run import build_parser, emit, main  # noqa: E402 - after the BLAS setting

__all__ = ["build_parser", "emit", "main"]
