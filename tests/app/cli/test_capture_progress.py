"""The terminal progress bar: ETA from the observed rate, one line per update off a terminal."""

from __future__ import annotations

import io

import pytest

from rigcal.app.output.progress import EtaEstimator, ProgressBar, format_duration


def test_format_duration():
    assert format_duration(75.2) == "1:15"
    assert format_duration(3725) == "1:02:05"
    assert format_duration(float("nan")) == "--:--"


def test_eta_uses_the_rate_since_the_first_update():
    t = [100.0]
    eta = EtaEstimator(clock=lambda: t[0])
    assert eta.update(30, 100) != eta.update(30, 100)  # nan: no rate yet
    t[0] = 110.0
    # 10 units in 10 s since the first update (resumed at 30): 60 left take 60 s
    assert eta.update(40, 100) == pytest.approx(60.0)
    t[0] = 130.0
    assert eta.update(50, 100) == pytest.approx(75.0)  # 20 units in 30 s


def test_bar_lines_on_a_pipe_and_on_a_terminal():
    t = [0.0]
    out = io.StringIO()
    bar = ProgressBar(out, width=10, tty=False, clock=lambda: t[0])
    bar.progress(0, 4, "start")
    t[0] = 2.0
    bar.progress(1, 4, "step 0: ok")
    lines = out.getvalue().splitlines()
    assert lines[0] == "[..........] 0/4   0 %  ETA --:--  start"
    assert lines[1] == "[##........] 1/4  25 %  ETA 0:06  step 0: ok"
    tty = io.StringIO()
    bar2 = ProgressBar(tty, width=4, tty=True, clock=lambda: 0.0)
    bar2.progress(1, 2)
    bar2.progress(2, 2)
    assert tty.getvalue().count("\r\x1b[2K") == 2 and tty.getvalue().endswith("\n")
