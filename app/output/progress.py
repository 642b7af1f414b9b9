"""A terminal progress bar with an ETA, for long work on the command line.

``ProgressBar.progress(done, total, message)`` has the shape of ``Trace.progress``, so the same
object serves the capture engine and the solvers. On a terminal it redraws one line; elsewhere
(pipes, CI logs) it prints one line per update so that logs stay readable.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from typing import TextIO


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
