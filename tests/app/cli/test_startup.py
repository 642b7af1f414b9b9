"""``rigcal --help``, ``rigcal --version`` and ``rigcal calibrate --help`` start without importing a
solver (no cv2, scipy, rerun) or any command module but the one run."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time

import pytest

HEAVY = ("cv2", "scipy", "rerun", "PySide6")

PROBE = """
import contextlib, io, json, sys
from rigcal.app.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main({argv!r})
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in {heavy!r} if m in sys.modules)))
"""


@pytest.mark.parametrize("argv", [["--help"], ["--version"], ["calibrate", "--help"]])
def test_building_the_parser_imports_no_solver(argv):
    out = subprocess.run([sys.executable, "-c", PROBE.format(argv=argv, heavy=HEAVY)], capture_output=True,
                         text=True, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == []


MODULES_PROBE = """
import contextlib, io, json, sys
from rigcal.app.cli import main
with contextlib.redirect_stdout(io.StringIO()):
    try:
        main({argv!r})
    except SystemExit:
        pass
print(json.dumps(sorted(m for m in sys.modules if m.startswith("rigcal.app.cli.") and m not in
                        ("rigcal.app.cli.run", "rigcal.app.cli.commands"))))
"""


@pytest.mark.parametrize(("argv", "loaded"), [(["--help"], []), (["--version"], []),
                                              (["calibrate", "--help"], ["rigcal.app.cli.calibrate"])])
def test_only_the_command_run_is_imported(argv, loaded):
    out = subprocess.run([sys.executable, "-c", MODULES_PROBE.format(argv=argv)], capture_output=True,
                         text=True, check=True).stdout
    assert json.loads(out.strip().splitlines()[-1]) == loaded


def test_calibrate_help_lists_every_method_and_its_options():
    out = subprocess.run([sys.executable, "-m", "rigcal.app.cli.run", "calibrate", "--help"], capture_output=True,
                         text=True, check=True).stdout
    for text in ("generic-noncentral", "--camera-model", "--lattice-step", "--points", "--fix-aspect-ratio"):
        assert text in out


def _median_s(argv: list[str], runs: int = 5) -> float:
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run(argv, capture_output=True, check=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def test_version_starts_within_a_few_times_a_bare_interpreter():
    """Median of 5 against ``python -c pass`` (seen: 2.4x; 0.17 s against 0.07 s). The bound is
    loose for a busy machine; importing numpy, scipy and cv2 for the parser made it 18x."""
    bare = _median_s([sys.executable, "-c", "pass"])
    version = _median_s([sys.executable, "-m", "rigcal.app.cli.run", "--version"])
    assert version < 6 * bare, (version, bare)
