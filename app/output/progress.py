"""A terminal progress bar with an ETA, for long work on the command line.

``ProgressBar.progress(done, total, message)`` has the shape of ``Trace.progress``, so the same
object serves the capture engine and the solvers. On a terminal it redraws one line; elsewhere
(pipes, CI logs) it prints one line per update so that logs stay readable.
:class:`ProgressTrace` is a whole trace around it (each new stage named once, the bar for the
progress, everything passed on to another trace), and :func:`progress_trace` the one a command
gives its service: none under ``--json`` or ``--no-progress``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any, TextIO

from rigcal.calib.trace import NULL_TRACE, Trace


def format_duration(seconds: float) -> str:
    """``75.2`` -> ``"1:15"``; ``3725`` -> ``"1:02:05"``; unknown -> ``"--:--"``."""
    if seconds != seconds or seconds < 0 or seconds == float("inf"):
        return "--:--"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class EtaEstimator:
    """Remaining time from the rate of the units done since the first update (seconds).

    The rate is measured from the first update on, so work skipped at the start (a resumed session)
    does not make the ETA too short.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._t0: float | None = None
        self._done0 = 0

    def update(self, done: int, total: int) -> float:
        now = self.clock()
        if self._t0 is None:
            self._t0, self._done0 = now, done
            return float("nan")
        rate_units = done - self._done0
        if rate_units <= 0:
            return float("nan")
        per_unit = (now - self._t0) / rate_units
        return per_unit * max(total - done, 0)


class ProgressBar:
    """``[#####.....]  12/40  30 %  ETA 1:15  message`` on ``stream`` (stderr by default)."""

    def __init__(self, stream: TextIO | None = None, width: int = 30, *, tty: bool | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = self.stream.isatty() if tty is None else tty
        self.eta = EtaEstimator(clock)
        self.last_line = ""

    def line(self, done: int, total: int, message: str = "") -> str:
        frac = 0.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        n = int(round(frac * self.width))
        eta = self.eta.update(done, total)
        text = (f"[{'#' * n}{'.' * (self.width - n)}] {done:>{len(str(total))}}/{total} "
                f"{100 * frac:3.0f} %  ETA {format_duration(eta)}")
        return f"{text}  {message}" if message else text

    def note(self, text: str) -> None:
        """One line of its own (a stage's name), above the bar on a terminal."""
        self.stream.write(("\r\x1b[2K" if self.tty else "") + text + "\n")
        self.stream.flush()

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.last_line = self.line(done, total, message)
        if self.tty:
            self.stream.write("\r\x1b[2K" + self.last_line)
            if done >= total:
                self.stream.write("\n")
        else:
            self.stream.write(self.last_line + "\n")
        self.stream.flush()

    __call__ = progress


class ProgressTrace:
    """A :class:`~rigcal.calib.trace.Trace` that shows long work on ``stream`` (stderr): each stage
    whose name (its first two parts, ``generic/rays``) differs from the last shown, once, and a
    :class:`ProgressBar` for the progress; every call also goes to ``inner`` (a recording, or
    nothing)."""

    def __init__(self, inner: Trace = NULL_TRACE, stream: TextIO | None = None, *, tty: bool | None = None) -> None:
        self.inner = inner
        self.bar = ProgressBar(stream, tty=tty)
        self._stage = ""

    def stage(self, name: str, **data: Any) -> None:
        self.inner.stage(name, **data)
        top = "/".join(name.split("/")[:2])  # "bundle/residuals" of every view shows once
        if top != self._stage:
            self._stage = top
            self.bar.note(f"stage: {top}")

    def scalar(self, name: str, value: float, step: int) -> None:
        self.inner.scalar(name, value, step)

    def progress(self, done: int, total: int, message: str = "") -> None:
        self.inner.progress(done, total, message)
        self.bar.progress(done, total, message)

    def cancelled(self) -> bool:
        return self.inner.cancelled()


def add_progress_argument(p: argparse.ArgumentParser) -> None:
    """The ``--no-progress`` option of a long command."""
    p.add_argument("--no-progress", action="store_true", help="no stages or progress bar on stderr "
                   "(none under --json either)")


def wants_progress(args: argparse.Namespace) -> bool:
    """Whether a command shows its progress: not under ``--json`` nor with ``--no-progress``."""
    return not (getattr(args, "json", False) or getattr(args, "no_progress", False))


def progress_trace(args: argparse.Namespace, inner: Trace = NULL_TRACE) -> Trace:
    """The trace a command gives its service: ``inner`` shown on stderr (:class:`ProgressTrace`)
    when :func:`wants_progress`, else ``inner`` alone."""
    return ProgressTrace(inner) if wants_progress(args) else inner
