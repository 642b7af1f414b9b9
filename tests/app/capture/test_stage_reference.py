"""The stage reference a session stores: read back whatever session.yaml holds, and compared."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from rigcal.app.capture.stage_reference import StageReferenceError, changes, stored
from rigcal.drivers.protocols import StageReference

REF = StageReference("Grbl 1.1h", False, {"A": 60.0}, {"A": 0.0})

#: what a hostile or damaged session.yaml may hold where a reference belongs
scalars = st.one_of(st.none(), st.booleans(), st.integers(), st.integers(min_value=10**308, max_value=10**400),
                    st.floats(allow_nan=True), st.text(max_size=8))
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=3),
                                                       st.dictionaries(st.text(max_size=4), inner, max_size=3)),
                      max_leaves=12)
references = st.one_of(values, st.fixed_dictionaries({}, optional={
    "controller": values, "homed": values, "machine_position": values, "work_offset": values}))


@settings(max_examples=400, deadline=None)
@given(references, values)
def test_any_stored_reference_reads_back_or_is_refused_in_one_line(ref, target):
    try:
        before, tgt = stored({"stage_reference": ref, "stage_target": target})
    except StageReferenceError as e:
        assert "\n" not in str(e) and "resume with --home" in str(e)
        return
    assert before is None or isinstance(before, StageReference)
    assert tgt is None or all(isinstance(v, float) for v in tgt.values())
    if before is not None:
        changes(before, REF, tgt)  # comparing never raises either


def test_nothing_stored_is_nothing_to_compare():
    assert stored({}) == (None, None)


def test_the_stage_where_the_move_in_flight_was_going_is_accepted():
    now = StageReference("Grbl 1.1h", False, {"A": 90.0}, {"A": 0.0})
    assert changes(REF, now) == ["machine position of A was 60, is now 90"]
    assert changes(REF, now, {"A": 90.0}) == []
    assert changes(REF, now, {"A": 89.9}) == ["machine position of A was 60, is now 90"]


def test_homed_on_both_sides_compares_the_origin_not_the_position():
    a = StageReference("zaber X-RST 7", True, {"A": 60.0}, {"A": 0.0})
    b = StageReference("zaber X-RST 7", True, {"A": -120.0}, {"A": 0.0})
    assert changes(a, b) == []
    assert changes(a, StageReference("zaber X-RST 7", True, {"A": -120.0}, {"A": 5.0})) == [
        "work offset of A was 0, is now 5"]


def test_a_nan_position_is_a_difference_not_a_match():
    now = StageReference("Grbl 1.1h", False, {"A": math.nan}, {"A": 0.0})
    assert changes(REF, now) == ["machine position of A was 60, is now nan"]


def test_the_move_in_flight_is_compared_in_machine_coordinates_whatever_the_work_offset():
    # move targets are machine positions (GRBL moves with G53): a stage that finished the move to
    # machine 30 under a work offset of 300 is where the session left it, one at 330 is not
    before = StageReference("Grbl 1.1h", False, {"A": 60.0}, {"A": 300.0})
    assert changes(before, StageReference("Grbl 1.1h", False, {"A": 30.0}, {"A": 300.0}), {"A": 30.0}) == []
    assert changes(before, StageReference("Grbl 1.1h", False, {"A": 330.0}, {"A": 300.0}), {"A": 30.0}) == [
        "machine position of A was 60, is now 330"]
