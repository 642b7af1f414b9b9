"""Plans: expansion into steps, estimates, and errors that name the line and field."""

from __future__ import annotations

import pytest

from rigcal.app.capture.plan import PlanError, load_plan, parse_plan_text

PLAN = """\
schema_version: 1
target: chessboard:9x6:0.03
camera: {device: sim:stereo, controls: {gain: 0}}
stage: {device: sim:turntable, axes: {A: {unit: deg, min: -90, max: 90, speed: 20},
                                      B: {unit: deg, min: -30, max: 30, speed: 10}}}
settle_s: 0.5
shots: 2
repeats: 2
retries: 1
gates: {min_corners: 20}
poses:
  - sweep: {A: [0, 20, 10], B: [-10, 10, 20]}
  - {A: 45, shots: 1, exposures: [0.01, 0.02]}
"""


def test_steps_expand_sweeps_shots_exposures_and_repeats():
    plan = parse_plan_text(PLAN)
    steps = plan.steps()
    # per repeat: a 3 x 2 grid with 2 shots = 12, then 1 pose x 2 exposures x 1 shot = 2
    assert len(steps) == 2 * (12 + 2)
    assert [s.index for s in steps] == list(range(28))
    assert [s.position for s in steps[:4:2]] == [{"A": 0.0, "B": -10.0}, {"A": 0.0, "B": 10.0}]
    assert steps[11].position == {"A": 20.0, "B": 10.0} and steps[11].shot == 1
    assert [(s.exposure, s.shot) for s in steps[12:14]] == [(0.01, 0), (0.02, 0)]
    assert steps[14].repeat == 1 and steps[14].position == {"A": 0.0, "B": -10.0}
    # poses number distinct positions: 6 grid + 1 explicit, twice
    assert steps[-1].pose == 13
    assert steps[12].line == 13 and steps[0].line == 12
    assert plan.camera == "sim:stereo" and plan.camera_controls == {"gain": 0}
    assert plan.gates == {"min_corners": 20} and plan.retries == 1


def test_duration_estimate_adds_moves_settles_and_grabs():
    plan = parse_plan_text(PLAN)
    # one repeat's moves from (0,-10): B +20 (2 s), A+10 B-20 (2 s), B+20 (2 s), A+10 B-20 (2 s),
    # B+20 (2 s), then to (45, 0): A 25 (1.25 s) vs B 10 (1 s) -> 1.25 s; second repeat starts with a
    # move back from (45, 0) to (0, -10): A 2.25 s vs B 1 s
    moves_1 = 2 + 2 + 2 + 2 + 2 + 1.25
    moves_2 = 2.25 + 2 + 2 + 2 + 2 + 2 + 1.25
    settles = 0.5 * (6 + 7)
    grabs = 0.1 * 28
    assert plan.estimate_duration({"A": 0.0, "B": -10.0}) == pytest.approx(moves_1 + moves_2 + settles + grabs)


def test_sweep_stop_is_inclusive_and_tolerates_rounding():
    plan = load_plan({"schema_version": 1, "poses": [{"sweep": {"A": [0, 0.3, 0.1]}}],
                      "stage": {"device": "x:y", "axes": {"A": {"unit": "deg", "min": 0, "max": 1}}}})
    assert [s.position["A"] for s in plan.steps()] == [0.0, 0.1, 0.2, 0.3]


@pytest.mark.parametrize(
    "line, text, where, what",
    [
        (12, "  - sweep: {A: [0, 20, 0]}\n", "field poses[0].sweep.A", "non-zero step"),
        (12, "  - sweep: {A: [0, 20]}\n", "field poses[0].sweep.A", "[start, stop, step]"),
        (12, "  - {A: 120}\n", "field poses[0].A", "beyond the soft limits [-90, 90]"),
        (12, "  - {C: 10}\n", "field poses[0].C", "axis 'C' is not declared"),
        (12, "  - {A: ten}\n", "field poses[0].A", "must be a number"),
        (12, "  - {A: 10, shots: 0}\n", "field poses[0].shots", "at least 1"),
        (12, "  - {A: 10, exposures: [-1]}\n", "field poses[0].exposures", "positive exposure"),
    ],
)
def test_pose_errors_name_line_and_field(line, text, where, what):
    head = PLAN.split("poses:\n")[0] + "poses:\n"
    with pytest.raises(PlanError) as e:
        parse_plan_text(head + text, "p.yaml")
    msg = str(e.value)
    assert f"p.yaml line {line}" in msg and where in msg and what in msg


def test_top_level_errors_name_the_field(tmp_path):
    cases = {
        "schema_version: 2\nposes: [{}]\n": ("line 1, field schema_version", "must be 1"),
        "schema_version: 1\nsetle_s: 1\nposes: [{}]\n": ("line 2, field setle_s", "unknown field"),
        "schema_version: 1\nshots: 1.5\nposes: [{}]\n": ("line 2, field shots", "whole number"),
        "schema_version: 1\ngates: {min_corner: 4}\nposes: [{shots: 1}]\n": ("line 2, field gates", "unknown gate"),
        "schema_version: 1\nstage: {device: s, axes: {A: {unit: deg, min: 5, max: 1}}}\nposes: [{A: 2}]\n":
            ("line 2, field stage.axes.A.min", "greater than max"),
        "schema_version: 1\nposes: [{A: 1}]\n": ("field poses[0].A", "no stage"),
        "schema_version: 1\nposes: []\n": ("line 2, field poses", "non-empty list"),
        "schema_version: 1\nshots: 1\nshots: 2\nposes: [{}]\n": ("line 3", "appears twice"),
    }
    for i, (text, (where, what)) in enumerate(cases.items()):
        f = tmp_path / f"p{i}.yaml"
        f.write_text(text)
        with pytest.raises(PlanError) as e:
            load_plan(f)
        assert where in str(e.value) and what in str(e.value) and str(f) in str(e.value), (text, str(e.value))


def test_unsafe_yaml_and_missing_file_are_refused(tmp_path):
    f = tmp_path / "evil.yaml"
    f.write_text("schema_version: 1\nposes: !!python/object/apply:os.system ['true']\n")
    with pytest.raises(PlanError, match=r"evil\.yaml: line 2: poses: the YAML tag .*os\.system is not allowed"):
        load_plan(f)
    with pytest.raises(PlanError, match="not found"):
        load_plan(tmp_path / "nope.yaml")


def test_runaway_sweep_is_refused():
    with pytest.raises(PlanError, match="makes 360001 poses, more than the 100000 allowed"):
        load_plan({"schema_version": 1, "stage": {"device": "s", "axes": {"A": {"unit": "deg", "min": 0, "max": 360}}},
                   "poses": [{"sweep": {"A": [0, 360, 0.001]}}]})
    # a grid of two sweeps of 1000 each is refused on the product, before any pose is built
    with pytest.raises(PlanError, match="more than 100000 captures"):
        load_plan({"schema_version": 1, "stage": {"device": "s", "axes": {
            "A": {"unit": "deg", "min": 0, "max": 360}, "B": {"unit": "deg", "min": 0, "max": 360}}},
            "poses": [{"sweep": {"A": [0, 99.9, 0.1], "B": [0, 99.9, 0.1]}}]})


def test_sweep_values_property():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from rigcal.app.capture.plan import _sweep_values

    @settings(max_examples=200, deadline=None)
    @given(st.floats(-500, 500), st.floats(0.01, 400), st.floats(0.05, 50), st.booleans())
    def check(start, length, step, down):
        stop = start - length if down else start + length
        step = -step if down else step
        vals = _sweep_values(start, stop, step)
        n = int((stop - start) / step + 1e-9) + 1
        assert len(vals) == n and vals[0] == pytest.approx(start)
        lo, hi = min(start, stop), max(start, stop)
        assert all(lo - 1e-6 <= v <= hi + 1e-6 for v in vals)
        assert all((b - a) == pytest.approx(step, abs=1e-6) for a, b in zip(vals, vals[1:]))
        assert abs(stop - vals[-1]) < abs(step) + 1e-9  # the next value would pass stop

    check()


def test_axis_controller_mapping_is_kept_for_the_driver_and_typos_are_refused():
    plan = load_plan({"schema_version": 1, "poses": [{"A": 1}],
                      "stage": {"device": "grbl:/dev/ttyUSB0",
                                "axes": {"A": {"unit": "deg", "min": -90, "max": 90, "speed": 5, "letter": "Y",
                                               "scale": 2}}}})
    assert plan.driver_axes == {"A": {"unit": "deg", "min": -90, "max": 90, "letter": "Y", "scale": 2}}
    with pytest.raises(PlanError, match=r"field stage.axes.A.leter: unknown field 'leter'"):
        load_plan({"schema_version": 1, "poses": [{"A": 1}],
                   "stage": {"device": "g", "axes": {"A": {"unit": "deg", "min": 0, "max": 1, "leter": "Y"}}}})


# ---- hostile plans: refused at once, in one line, naming the line ---------------------------
_HEAD = "schema_version: 1\nstage: {device: sim:turntable, axes: {A: {unit: deg, min: -360, max: 360}}}\n"


def _refusal(text: str, tmp_path=None) -> str:
    import time

    t0 = time.perf_counter()
    with pytest.raises(PlanError) as e:
        parse_plan_text(text, "p.yaml")
    assert time.perf_counter() - t0 < 2.0, "a refusal must not wait for the input to expand"
    msg = str(e.value)
    assert "\n" not in msg, msg
    return msg


def test_a_sweep_of_billions_of_poses_is_refused_before_any_list_is_built():
    # today: the value list is built first (MemoryError after 78 s, 1.47 GB)
    msg = _refusal(_HEAD + "poses:\n  - sweep: {A: [0, 350, 0.0000001]}\n")
    assert "p.yaml line 4, field poses[0].sweep.A" in msg
    assert "makes 3500000001 poses, more than the 100000 allowed" in msg


def test_a_billion_laughs_plan_is_refused_at_its_first_anchor():
    bomb = ("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\nb: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a, *a]\n"
            "c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b, *b]\nd: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c, *c]\n"
            "e: [*d, *d, *d, *d, *d, *d, *d, *d, *d, *d]\n")
    msg = _refusal(_HEAD + "poses: [{A: 0}]\nname:\n" + "".join("  " + ln + "\n" for ln in bomb.splitlines()))
    assert "p.yaml: line 5: name.a: YAML anchors and aliases (&a / *a) are not allowed" in msg


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (_HEAD + "poses:\n  - {[1, 2]: 3}\n", "p.yaml: line 4: poses[0]: a key that is a list or mapping"),
        (_HEAD + "poses:\n  - " + "[" * 5000 + "]" * 5000 + "\n", "nested more than 64 levels deep"),
        (_HEAD + "poses:\n  - {A: " + "7" * 5000 + "}\n", "p.yaml: line 4: poses[0].A: an integer of 5000 digits"),
        (_HEAD + "poses:\n  - {A: 1}\x00\n", "p.yaml: line 4: a NUL byte"),
        (_HEAD + "poses: [{A: 1}]\nposes: [{A: 2}]\n", "p.yaml: line 4: key 'poses' appears twice"),
        (_HEAD + "poses: [{A: 1, exposures: [.inf]}]\n", "must be a non-empty list of positive exposure times"),
        (_HEAD + "poses: [{A: 1\n", "p.yaml: line 4, column"),
        (_HEAD + "poses: [{sweep: {A: [0, 1, 1]}, 3: 4, b: 5}]\n",
         "p.yaml line 3, field poses[0][3]: a sweep entry takes only"),
        ("schema_version: 1\nstage: {device: sim:turntable, axes: {A: {unit: furlong, min: 0, max: 1}}}\n"
         "poses: [{A: 1}]\n", "field stage.axes.A.unit: unit 'furlong' is not known; use deg or rad"),
        (_HEAD + "poses: [{A: 1}]\nvalidation: [1]\n", "p.yaml line 4, field validation: must be a mapping"),
        (_HEAD + "poses: [{A: 1}]\nvalidation: {tolerances: {step_deg: -1}}\n",
         "p.yaml line 4, field validation.tolerances: tolerances: tolerance step_deg must be a non-negative number"),
        ("schema_version: 1\nstage: {device: grbl:/dev/x, axes: {A: {unit: deg, min: 0, max: 1, scale: 0}}}\n"
         "poses: [{A: 1}]\n", "p.yaml line 2, field stage.axes.A.scale: must be greater than 0, found 0"),
        ("schema_version: 1\nstage: {device: zaber:/dev/x, axes: {A: {unit: mm, min: 0, max: 1, address: x}}}\n"
         "poses: [{A: 1}]\n", "field stage.axes.A.address: must be a number, found 'x'"),
        ("schema_version: 1\nstage: {device: grbl:/dev/x, axes: {A: {unit: deg, min: 0, max: 1, letter: [X]}}}\n"
         "poses: [{A: 1}]\n", "field stage.axes.A.letter: must be one controller axis letter such as X, found ['X']"),
    ],
)
def test_malformed_plans_give_one_line_naming_the_line(text, expected):
    msg = _refusal(text)
    assert expected in msg, msg


def test_a_plan_that_is_not_utf8_is_refused_in_one_line(tmp_path):
    f = tmp_path / "latin1.yaml"
    f.write_bytes(_HEAD.encode() + b"name: caf\xe9\nposes: [{A: 1}]\n")
    with pytest.raises(PlanError) as e:
        load_plan(f)
    assert str(e.value) == f"plan file {f}: byte 103 is not UTF-8; a plan is YAML text"


def test_a_relative_target_file_is_found_beside_the_plan(tmp_path, monkeypatch):
    (tmp_path / "plans").mkdir()
    (tmp_path / "plans" / "board.yaml").write_text("type: chessboard\nsquares: [9, 6]\nsquare: 0.03\n")
    (tmp_path / "plans" / "p.yaml").write_text(_HEAD + "target: board.yaml\nposes: [{A: 1}]\n")
    monkeypatch.chdir(tmp_path)  # the working folder holds no board.yaml
    plan = load_plan("plans/p.yaml")
    assert plan.target == "plans/board.yaml"
    assert plan.raw["target"] == "board.yaml"  # session.yaml keeps what the plan said
