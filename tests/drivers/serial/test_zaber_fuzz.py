"""Hostile input to the Zaber driver and the stage specs: only rigcal's own errors, never a hang.

Three readers are fuzzed: device spec strings (``open_stage``), Zaber reply lines
(``parse_reply``) and a device answering every command with fuzzed replies (a fake link in place
of the port, so that each example takes milliseconds, never a timeout).
"""

from __future__ import annotations

import math
import re
import time

from hypothesis import given, settings
from hypothesis import strategies as st

from rigcal.calib.errors import RigcalError
from rigcal.drivers.protocols import Stage
from rigcal.drivers.specs import open_stage
from rigcal.drivers.zaber import ZaberReply, ZaberStage, lrc, parse_reply

OPTION_KEYS = ["axis", "address", "axis_number", "unit", "min", "max", "per_microstep", "baudrate",
               "timeout_s", "retries", "poll_interval_s", "move_timeout_s", "require_home", "checksums",
               "device_limits", "time_scale", "step_error_deg", "speed_deg_s", "accel_deg_s2",
               "speed_mm_s", "accel_mm_s2", "seed", "unknown"]
HOSTILE = ["nan", "inf", "-inf", "0", "-1", "1e400", "1e-320", "9" * 40, "true", "maybe", "deg", "rad",
           "m", "um", "furlong", "X", "A", "%00", "%FF", "\x00", "", "=", "&", "?"]
value = st.one_of(st.sampled_from(HOSTILE), st.text(max_size=6), st.integers(-10**6, 10**6).map(str),
                  st.floats().map(repr))
option = st.tuples(st.sampled_from(OPTION_KEYS), value).map(lambda kv: f"{kv[0]}={kv[1]}")
spec = st.tuples(st.sampled_from(["zaber:/dev/ttyUSB1", "zaber:", "zaber:socket://h:1", "sim:turntable",
                                  "sim:linear", "sim:nothing"]),
                 st.lists(option, max_size=4)).map(lambda t: t[0] + ("?" + "&".join(t[1]) if t[1] else ""))
plan_axes = st.one_of(st.none(), st.fixed_dictionaries({"X": st.fixed_dictionaries(
    {"unit": st.sampled_from(["mm", "m", "deg", "rad", "inch"]), "min": st.floats(-1e3, 1e3),
     "max": st.floats(-1e3, 1e3)})}))


@settings(max_examples=300, deadline=None)
@given(s=spec, axes=plan_axes)
def test_any_stage_spec_opens_a_stage_or_says_what_is_wrong(s, axes):
    """A spec string gives a stage whose limits are finite and ordered, or an InputError."""
    try:
        stage = open_stage(s, **({"axes": axes} if axes and s.startswith("zaber") else {}))
    except RigcalError as e:
        assert "\n" not in str(e) and e.exit_status == 2
        return
    assert isinstance(stage, Stage)
    for ax in stage.axes.values():
        assert math.isfinite(ax.min) and math.isfinite(ax.max) and ax.min <= ax.max
    if isinstance(stage, ZaberStage):
        for ax in stage._map.values():  # every position within the limits has a microstep count
            assert abs(ax.steps(ax.min)) <= 2**31 and abs(ax.steps(ax.max)) <= 2**31


@settings(max_examples=500, deadline=None)
@given(line=st.one_of(st.text(max_size=60),
                      st.from_regex(r"@\d\d \d+ (\d\d )?(OK|RJ) (IDLE|BUSY) \S\S [ -~]{0,20}(:[0-9A-F]{2})?",
                                    fullmatch=True)))
def test_a_reply_line_parses_or_is_refused(line):
    try:
        r = parse_reply(line)
    except ValueError as e:
        assert "checksum" in str(e)  # a mismatch, or a checksummed line that is not ASCII
        return
    assert r is None or isinstance(r, ZaberReply)


class FuzzedLink:
    """Stands in for SerialLink: every command written is answered by the next fuzzed reply,
    built around the command's own device, axis and message id (so that it is taken as its reply)."""

    def __init__(self, replies: list[tuple[str, str, str, str, bool]]) -> None:
        self.replies = list(replies)
        self.lines: list[str] = []
        self.written: list[bytes] = []
        self.is_open = False

    def open(self) -> None:
        self.is_open = True

    def close(self) -> None:
        self.is_open = False

    def reopen(self, timeout_s: float) -> None:
        self.is_open = True

    def drain(self, quiet_s: float = 0.02, max_s: float = 0.5) -> list[str]:
        out, self.lines = self.lines, []
        return out

    def write(self, data: bytes) -> None:
        self.written.append(data)
        m = re.match(r"/(\d+) (\d+) (\d+)", data.decode())
        if not m or not self.replies:
            return  # silence
        okrj, busy, flag, data_word, garbage = self.replies.pop(0)
        if garbage:
            self.lines.append(data_word)
            return
        body = f"{int(m.group(1)):02d} {m.group(2)} {int(m.group(3)):02d} {okrj} {busy} {flag} {data_word}"
        checksum = len(self.written) % 3 == 0 and body.isascii()
        self.lines.append("@" + body + (f":{lrc(body)}" if checksum else ""))

    def readline(self, timeout_s: float) -> str | None:
        return self.lines.pop(0) if self.lines else None


reply = st.tuples(st.sampled_from(["OK", "OK", "OK", "RJ"]), st.sampled_from(["IDLE", "IDLE", "BUSY"]),
                  st.sampled_from(["--", "--", "NI", "WR", "FS", "FZ", "WL", "NR", "ZZ"]),
                  st.one_of(st.sampled_from(["0", "1000", "-5", "02 NI WR", "01 FS", "00", "", "BADDATA",
                                             "9" * 30, "1e5", "0 0", "x"]), st.text(max_size=8)),
                  st.sampled_from([False] * 5 + [True]))  # True: the data word alone, as a garbage line


@settings(max_examples=300, deadline=None)
@given(replies=st.lists(reply, max_size=40), unit=st.sampled_from(["mm", "m", "um"]))
def test_a_device_answering_anything_gives_a_device_error_or_a_result(replies, unit):
    stage = ZaberStage("fuzz", axes={"X": {"unit": unit, "min": 0.0, "max": 0.02 if unit == "m" else 20.0}},
                       timeout_s=0.0, retries=1, poll_interval_s=0.0, move_timeout_s=0.05, home_timeout_s=0.05)
    stage.link = FuzzedLink(replies)
    t0 = time.monotonic()
    for op in (stage.open, stage.position, stage.reference, lambda: stage.move_to(X=0.01 if unit == "m" else 10.0),
               stage.home, stage.close):
        try:
            op()
        except RigcalError as e:
            assert "\n" not in str(e) and str(e).startswith("zaber:fuzz")
    assert time.monotonic() - t0 < 2.0
