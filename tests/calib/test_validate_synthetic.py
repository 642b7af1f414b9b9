"""Turntable validation and cross-validation on simulated sweeps with exact truth.

The corners are the simulated rig's exact projections plus Gaussian noise (no rendering), so
these tests are fast and their truth is exact (``rigcal.testing.synthetic_sweeps``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from rigcal.calib.errors import DegenerateInputError, InputError
from rigcal.calib.rig_from_boards import CalibrationOptions, calibrate_rig
from rigcal.calib.turntable import axis_angle_error_rad
from rigcal.calib.validate import (
    Tolerances,
    cross_validate,
    split_views,
    validate_turntable_calibration,
)
from rigcal.testing.synthetic_sweeps import FISHEYE, PINHOLE, synthetic_sweep


@pytest.fixture(scope="module")
def exact_stage():
    world, dets, sizes, commanded = synthetic_sweep(step_error_deg=0.0)
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=PINHOLE[0], model_options=PINHOLE[1]))
    return world, cal, commanded


@pytest.fixture(scope="module")
def overtravel_stage():
    world, dets, sizes, commanded = synthetic_sweep(step_error_deg=0.1, seed=3)
    cal = calibrate_rig(dets, sizes, CalibrationOptions(model=PINHOLE[0], model_options=PINHOLE[1]))
    return world, cal, commanded


def test_exact_stage_axis_within_a_tenth_of_a_degree_and_passes(exact_stage):
    world, cal, commanded = exact_stage
    rep = validate_turntable_calibration(cal, commanded, world.target.corners()[1])
    tv = rep.turntable
    true_axis = world.T_rig_stage[:3, 2]
    assert math.degrees(axis_angle_error_rad(tv.axis.direction, true_axis)) < 0.1
    assert math.degrees(axis_angle_error_rad(tv.circle_axis_direction, true_axis)) < 0.1
    # the axis passes through the stage origin: distance of that point to the fitted line
    v = world.T_rig_stage[:3, 3] - tv.axis.point
    d = tv.axis.direction
    assert np.linalg.norm(v - d * (v @ d)) < 0.5e-3
    assert tv.step_error_max_abs_rad < math.radians(0.04)
    assert abs(tv.overtravel_rad) < math.radians(0.005)
    assert tv.circle_rms_percent < 0.05  # far below the 0.49–2.40 % of seed 002 Table 4
    assert rep.passed, [c.to_dict() for c in rep.failed]


def test_overtravel_of_a_tenth_of_a_degree_is_caught_and_measured(overtravel_stage):
    world, cal, commanded = overtravel_stage
    rep = validate_turntable_calibration(cal, commanded, world.target.corners()[1])
    tv = rep.turntable
    assert abs(tv.overtravel_rad - math.radians(0.1)) < math.radians(0.02)
    assert np.all(np.abs(tv.step_error_rad - math.radians(0.1)) < math.radians(0.03))
    # 0.1° over a 5° step is a 2 % scale error
    assert abs(tv.scale_error - 0.02) < 0.004
    assert not rep.passed
    assert [c.name for c in rep.failed] == ["step_deg"]
    # the check compares radians; what people read is in degrees
    (step,) = rep.failed
    assert step.unit == "rad" and step.limit == pytest.approx(math.radians(0.05), rel=1e-15)
    assert step.to_dict()["unit"] == "deg" and step.to_dict()["limit"] == pytest.approx(0.05, rel=1e-12)
    assert abs(step.to_dict()["value"] - 0.1) < 0.03
    assert math.degrees(axis_angle_error_rad(tv.axis.direction, world.T_rig_stage[:3, 2])) < 0.1


def test_tolerances_from_the_command_line_and_refusals():
    t = Tolerances().with_overrides(["step_deg=0.2", "planarity_mm=off", "circle_rms_mm=0.3"])
    # stored in SI, written back in the units people wrote
    assert t.step_rad == pytest.approx(math.radians(0.2), rel=1e-15) and t.planarity_m is None
    assert t.circle_rms_m == pytest.approx(0.3e-3, rel=1e-15)
    w = t.written()
    assert w["step_deg"] == pytest.approx(0.2, rel=1e-12) and w["planarity_mm"] is None
    assert w["circle_rms_mm"] == pytest.approx(0.3, rel=1e-12) and w["reprojection_px"] == 0.5
    assert Tolerances().updated(w) == t
    with pytest.raises(InputError, match="unknown tolerance 'step'"):
        Tolerances().with_overrides(["step=0.2"])
    with pytest.raises(InputError, match="NAME=VALUE"):
        Tolerances().with_overrides(["step_deg"])
    with pytest.raises(InputError, match="non-negative"):
        Tolerances().updated({"step_deg": -1})


def test_a_looser_tolerance_passes_the_overtravel(overtravel_stage):
    world, cal, commanded = overtravel_stage
    rep = validate_turntable_calibration(cal, commanded, world.target.corners()[1],
                                         Tolerances().with_overrides(["step_deg=0.15"]))
    assert rep.passed


def test_views_without_commanded_angles_are_refused(exact_stage):
    world, cal, _ = exact_stage
    with pytest.raises(DegenerateInputError, match="commanded angle"):
        validate_turntable_calibration(cal, {"0": 0.0, "99": 5.0}, world.target.corners()[1])


def test_split_views_is_disjoint_and_complete():
    keys = [str(i) for i in range(9)]
    for how in ("alternate", "halves", "random"):
        a, b = split_views(keys, how, seed=4)
        assert sorted(a + b) == sorted(keys) and not set(a) & set(b)
    assert split_views(keys, "random", seed=4) == split_views(keys, "random", seed=4)
    with pytest.raises(InputError, match="split must be"):
        split_views(keys, "odd")


def test_cross_validation_right_model_below_a_tenth_of_a_pixel_wrong_model_clearly_more():
    """Fisheye lenses on the turntable: two halves (alternate poses) of the sweep calibrated with
    the right model agree within 0.1 px over the calibrated area in both cameras; with a pinhole
    (k1 k2 p1 p2 k3) they disagree several times more where its polynomial bends away (cam0's
    area reaches further out; cam1's pinhole fit stays close, so the test takes the rig's worst)."""
    _, dets, sizes, _ = synthetic_sweep("fisheye", step_deg=5.0, seed=1)
    right = cross_validate(dets, sizes, CalibrationOptions(model=FISHEYE[0], model_options=FISHEYE[1]))
    wrong = cross_validate(dets, sizes, CalibrationOptions(model=PINHOLE[0], model_options=PINHOLE[1]))
    for cam in ("cam0", "cam1"):
        r = right.differences[cam]
        assert r.region.sum() > 100
        assert r.max_px < 0.1, (cam, r.to_dict())
    worst_right = max(d.max_px for d in right.differences.values())
    worst_wrong = max(d.max_px for d in wrong.differences.values())
    assert worst_wrong > 0.3 and worst_wrong > 5 * worst_right, (worst_wrong, worst_right)
    assert wrong.differences["cam0"].rms_px > 1.5 * right.differences["cam0"].rms_px
