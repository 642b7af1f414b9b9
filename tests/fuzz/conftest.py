"""The fuzz tests' example counts, printed in the terminal summary."""

from __future__ import annotations

import pytest

STATS: dict[str, dict[str, int]] = {"examples": {}, "refused": {}, "failed": {}}


@pytest.fixture(scope="session")
def fuzz_stats() -> dict[str, dict[str, int]]:
    """Per reader: examples run, refusals (a RigcalError), failures (anything else, hangs, multi-line)."""
    return STATS


def pytest_terminal_summary(terminalreporter) -> None:
    counts = STATS["examples"]
    if not counts:
        return
    failed = sum(STATS["failed"].values())
    terminalreporter.write_sep("-", f"fuzzed readers: {sum(counts.values())} examples over {len(counts)} readers, "
                                    f"{failed} uncaught exceptions, hangs or multi-line refusals")
    for name in sorted(counts):
        terminalreporter.write_line(f"  {name}: {counts[name]} examples, {STATS['refused'].get(name, 0)} refused, "
                                    f"{STATS['failed'].get(name, 0)} failed")
