"""The command line runs one OpenBLAS thread unless the environment says otherwise, and sets it
before numpy is loaded (it takes effect only then)."""

from __future__ import annotations

import os
import subprocess
import sys

PROBE = ("import sys, rigcal.app.cli, os; assert 'numpy' not in sys.modules; "
         "print(os.environ['OPENBLAS_NUM_THREADS'])")


def _probe(**env: str) -> str:
    base = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**base, **env}, capture_output=True, text=True,
                         check=True, timeout=60)
    return out.stdout.strip()


def test_one_blas_thread_unless_told_otherwise():
    assert _probe() == "1"
    assert _probe(OPENBLAS_NUM_THREADS="2") == "2"
