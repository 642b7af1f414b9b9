"""Hostile input to the GRBL driver's readers: status reports of any text, and a controller whose
replies are corrupted at random. Only device errors (one line, exit status 1) or success, never
another exception, never a hang."""

from __future__ import annotations

import math
import time

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rigcal.drivers.errors import DeviceError
from rigcal.drivers.grbl import GrblStage, parse_status
from rigcal.drivers.sim.grbl_emulator import GrblEmulator
from rigcal.drivers.sim.pty_server import PtyServer

fields = st.sampled_from(["MPos", "WPos", "WCO", "FS", "F", "Bf", "Ov", "Pn", "", "MPos:1"])
numbers = st.one_of(st.floats(allow_nan=True, allow_infinity=True).map(repr), st.text(max_size=6),
                    st.integers().map(str), st.just("9" * 400))
report = st.builds(
    lambda state, parts: "<" + "|".join([state, *parts]) + ">",
    st.sampled_from(["Idle", "Run", "Hold:0", "Alarm", "", "Idle:x", "Door:1"]),
    st.lists(st.builds(lambda f, vs: f"{f}:{','.join(vs)}", fields, st.lists(numbers, max_size=4)), max_size=4),
)


@settings(max_examples=300, deadline=None)
@given(line=st.one_of(report, st.text(max_size=80)), wco=st.none() | st.just({"X": 1.0, "Y": 2.0, "Z": 3.0}))
def test_status_parsing_returns_a_status_with_finite_positions_or_none(line, wco):
    out = parse_status(line, wco)
    if out is not None:
        assert out.mpos is None or all(math.isfinite(v) for v in out.mpos.values())
        assert out.mpos is not None or out.wpos is not None


class CorruptingGrbl(GrblEmulator):
    """A GRBL board whose ``n``-th output line (counted from the port's opening) is replaced."""

    def __init__(self, corrupt: dict[int, bytes], **kw) -> None:
        self.corrupt, self.sent = corrupt, 0
        super().__init__(**kw)

    def on_open(self) -> None:
        self.sent = 0
        super().on_open()

    def _send(self, line: str) -> None:
        self.sent += 1
        bad = self.corrupt.get(self.sent)
        if bad is None:
            super()._send(line)
        else:
            self._out.extend(bad)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(corrupt=st.dictionaries(st.integers(1, 40), st.binary(max_size=30) | st.sampled_from(
    [b"<Idle|WPos:1,2,3>\r\n", b"ALARM:x\r\n", b"ALARM:2\r\n", b"error:99\r\n", b"error:\r\n", b"ok\r\n",
     b"[MSG:Check Limits]\r\n", b"Grbl 1.1h ['$' for help]\r\n", b"$130=abc\r\n", b"$110=1.2.3\r\n",
     b"$" + b"9" * 5000 + b"=1\r\n", b"[G54:a,b,c]\r\n"]),
    max_size=3))
def test_a_corrupted_controller_gives_device_errors_only_and_never_hangs(tmp_path, corrupt):
    emu = CorruptingGrbl(corrupt, speedup=2000.0, boot_s=0.5)
    srv = PtyServer(emu, link=tmp_path / f"ttyF{time.monotonic_ns()}").start()
    stage = GrblStage(srv.path, timeout_s=0.2, boot_timeout_s=0.2, poll_interval_s=0.001, move_timeout_s=0.5,
                      open_retries=1)
    t0 = time.monotonic()
    try:
        for step in (stage.open, lambda: stage.move_to(A=10.0), stage.position, stage.reference):
            try:
                step()
            except DeviceError as e:
                assert "\n" not in str(e)
    finally:
        stage.close()
        srv.stop()
    assert time.monotonic() - t0 < 10.0


def test_settings_that_are_not_numbers_are_ignored_not_raised(tmp_path):
    # the 5th line after the open is the first of $$ (banner, blank, $I's two lines and ok come first)
    emu = CorruptingGrbl({}, speedup=2000.0, boot_s=0.5)
    srv = PtyServer(emu, link=tmp_path / "ttyS").start()
    stage = GrblStage(srv.path, timeout_s=0.3, boot_timeout_s=0.3, poll_interval_s=0.001)
    try:
        emu.corrupt = {n: b"$110=1.2.3\r\n" for n in range(6, 9)}
        stage.open()
        assert 110 not in stage.settings or stage.settings[110] == 500.0
    finally:
        stage.close()
        srv.stop()
