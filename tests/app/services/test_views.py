"""Which poses of a session count: gates passed, frames whole; positions in SI from the plan's units."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.app.capture.session import PoseRecord, Session
from rigcal.app.services.views import select_views
from rigcal.calib.errors import InputError


def _session(tmp_path, unit: str | None, axis: str = "A") -> Session:
    axes = {axis: {"unit": unit, "min": -1000, "max": 1000}} if unit else {}
    s = Session.create(tmp_path / "s", meta={"plan": {"stage": {"device": "sim:turntable", "axes": axes}}})
    rng = np.random.default_rng(0)
    for i, ok in enumerate([True, False, True, True]):
        frames = {c: s.write_frame(c, i, rng.integers(0, 256, (8, 12), dtype=np.uint8)) for c in ("cam0", "cam1")}
        gates = {"ok": ok, "failed": [] if ok else ["cam0: blur 2.1 px > 1.5"]}
        s.append_record(PoseRecord(i, {axis: 10.0 * i}, {axis: 10.0 * i + 0.5}, frames, 0.0, gates, 1.0 + i, ok))
    return s


def test_poses_that_failed_their_gates_or_lost_a_frame_do_not_count(tmp_path):
    s = _session(tmp_path, "deg")
    (s.path / "frames" / "cam1" / "000003.png").write_bytes(b"")
    sel = select_views(Session.open(s.path))
    assert sel.names == ["0", "2"]
    assert sel.excluded[1] == "failed its gates (cam0: blur 2.1 px > 1.5)"
    assert "pose 3, cam1" in sel.excluded[3]


@pytest.mark.parametrize(("unit", "per_unit"), [("deg", math.pi / 180), ("rad", 1.0), ("mm", 1e-3), ("m", 1.0),
                                                 ("um", 1e-6)])
def test_positions_are_converted_once_to_si_from_the_plans_unit(tmp_path, unit, per_unit):
    sel = select_views(_session(tmp_path, unit))
    assert sel.commanded_si("A") == {"0": 0.0, "2": pytest.approx(20.0 * per_unit, rel=1e-15),
                                     "3": pytest.approx(30.0 * per_unit, rel=1e-15)}
    assert sel.views[1].reported_si["A"] == pytest.approx(20.5 * per_unit, rel=1e-15)


def test_an_axis_without_a_unit_is_degrees_for_a_rotary_name_and_millimetres_otherwise(tmp_path):
    assert select_views(_session(tmp_path / "a", None, "A")).commanded_si("A")["2"] == pytest.approx(math.radians(20))
    assert select_views(_session(tmp_path / "x", None, "X")).commanded_si("X")["2"] == pytest.approx(0.020)


def test_a_unit_outside_the_closed_set_is_refused(tmp_path):
    s = _session(tmp_path, "deg")
    s.update_meta(plan={"stage": {"axes": {"A": {"unit": "furlong"}}}})
    with pytest.raises(InputError, match="furlong"):
        select_views(Session.open(s.path))
