"""Validation of a calibration against a stage's motion, with tolerances, and cross-validation.

- Turntable sessions: the calibrated board poses should follow a turntable's motion (seed 002
  §5, Table 4): every grid point on a circle about one axis, in a plane, each step turning by the
  commanded angle. :func:`validate_turntable_calibration` measures it and checks tolerances.
- Linear stages: straight travel, each step as long as commanded.
- Cross-validation: calibrate two disjoint halves of one session and compare the two results
  by their projection difference over the calibrated area (``calib/compare.py``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from .calibration import Calibration
from .compare import PixelGrid, ProjectionDifference, coverage_mask, projection_difference
from .errors import DegenerateInputError, InputError
from .rig_from_boards import CalibrationOptions, calibrate_rig
from .trace import NULL_TRACE, Trace
from .turntable import LinearStageValidation, TurntableValidation, validate_linear_stage, validate_turntable

#: each tolerance as people write it (plans, ``--tolerance``, reports) -> (field in SI, unit written)
PERSON_NAMES: dict[str, tuple[str, str]] = {
    "step_deg": ("step_rad", "deg"),
    "circle_rms_percent": ("circle_rms_percent", "%"),
    "circle_rms_mm": ("circle_rms_m", "mm"),
    "planarity_mm": ("planarity_m", "mm"),
    "axis_agreement_deg": ("axis_agreement_rad", "deg"),
    "reprojection_px": ("reprojection_px", "px"),
    "straightness_mm": ("straightness_m", "mm"),
    "step_mm": ("step_m", "mm"),
}

#: written unit -> (SI unit, SI per one written unit); units without an SI kind stay as they are
_WRITTEN = {"deg": ("rad", math.pi / 180.0), "mm": ("m", 1e-3), "%": ("%", 1.0), "px": ("px", 1.0)}


def to_written(value: float, unit: str) -> float:
    """``value`` in SI expressed in the written ``unit`` (``deg``, ``mm``, ``%``, ``px``), to 12
    significant digits (so that ``step_deg: 0.2`` reads back as 0.2, not 0.20000000000000004)."""
    return float(f"{float(value) / _WRITTEN[unit][1]:.12g}")


@dataclass(frozen=True)
class Tolerances:
    """Pass/fail limits in SI (radians, metres; % and px as they are); None switches a check off.

    People write them by the names of :data:`PERSON_NAMES` in degrees and millimetres
    (``step_deg: 0.05`` in a plan, ``--tolerance planarity_mm=0.2``); :meth:`updated` converts
    those once, :meth:`written` gives them back for printouts and YAML.

    ``step_rad``: largest |measured − commanded| turn of one step; ``circle_rms_percent``: RMS of
    the circle fits in % of the scene size (seed 002 Table 4 reports 0.49–2.40 % for its generic
    calibrations); ``circle_rms_m``: the same in metres; ``planarity_m``: RMS distance of the
    trajectories to their planes; ``axis_agreement_rad``: angle between the axis from the
    rotations and the axis from the circles; ``reprojection_px``: the calibration's RMS;
    ``straightness_m`` / ``step_m``: a linear stage's RMS straightness and largest step error.
    """

    step_rad: float | None = math.radians(0.05)
    circle_rms_percent: float | None = 0.1
    circle_rms_m: float | None = None
    planarity_m: float | None = 0.25e-3
    axis_agreement_rad: float | None = math.radians(0.1)
    reprojection_px: float | None = 0.5
    straightness_m: float | None = 0.1e-3
    step_m: float | None = 0.05e-3

    @classmethod
    def names(cls) -> list[str]:
        """The names people write (``step_deg``, ``planarity_mm``, …)."""
        return list(PERSON_NAMES)

    def updated(self, values: Mapping[str, Any], source: str = "tolerances") -> Tolerances:
        """A copy with ``values`` (person-facing name -> number in its written unit, or None /
        'off') applied, converted to SI; InputError on unknown names or values that are not
        non-negative numbers."""
        out = dict(asdict(self))
        for k, v in values.items():
            if k not in PERSON_NAMES:
                raise InputError(f"{source}: unknown tolerance {k!r}; known: {', '.join(self.names())}")
            field_name, unit = PERSON_NAMES[k]
            if v is None or (isinstance(v, str) and v.lower() in ("none", "off")):
                out[field_name] = None
                continue
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise InputError(f"{source}: tolerance {k} must be a number (or 'off'); got {v!r}") from None
            if not (math.isfinite(x) and x >= 0):
                raise InputError(f"{source}: tolerance {k} must be a non-negative number; got {v!r}")
            out[field_name] = x * _WRITTEN[unit][1]
        return Tolerances(**out)

    def with_overrides(self, items: Iterable[str]) -> Tolerances:
        """Apply command-line items ``name=value`` (``--tolerance step_deg=0.02``)."""
        return self.updated(parse_tolerance_items(items), "--tolerance")

    def written(self) -> dict[str, float | None]:
        """The tolerances as people write them: person-facing name -> value in degrees, mm, % or px."""
        out: dict[str, float | None] = {}
        for name, (field_name, unit) in PERSON_NAMES.items():
            v = getattr(self, field_name)
            out[name] = None if v is None else to_written(v, unit)
        return out


def parse_tolerance_items(items: Iterable[str]) -> dict[str, str]:
    """Command-line items ``name=value`` -> {name: value} (the values still as written);
    InputError for an item without ``=``."""
    values = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep:
            raise InputError(f"--tolerance {item!r}: write NAME=VALUE, e.g. step_deg=0.02; "
                             f"names: {', '.join(PERSON_NAMES)}")
        values[name.strip()] = value.strip()
    return values


@dataclass(frozen=True)
class Check:
    """One pass/fail figure: ``value`` against ``limit`` (``value <= limit`` passes), both in the SI
    ``unit`` (rad, m; % and px as they are). ``name`` is the tolerance's person-facing name, whose
    ``written_unit`` (deg, mm, %, px) the printouts use."""

    name: str
    value: float
    limit: float
    unit: str
    description: str

    @property
    def passed(self) -> bool:
        return bool(self.value <= self.limit)

    @property
    def written_unit(self) -> str:
        return PERSON_NAMES[self.name][1]

    @property
    def written_value(self) -> float:
        return to_written(self.value, self.written_unit)

    @property
    def written_limit(self) -> float:
        return to_written(self.limit, self.written_unit)

    def to_dict(self) -> dict[str, Any]:
        """As people read it (YAML, JSON, the report): value and limit in the written unit."""
        return {"name": self.name, "value": self.written_value, "limit": self.written_limit,
                "unit": self.written_unit, "pass": self.passed, "description": self.description}


@dataclass
class ValidationReport:
    """The validation of one calibration on one stage session: the figures, the checks."""

    kind: str
    views: list[str]
    checks: list[Check]
    turntable: TurntableValidation | None = None
    linear: LinearStageValidation | None = None
    tolerances: Tolerances = field(default_factory=Tolerances)

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.checks)

    @property
    def failed(self) -> list[Check]:
        return [c for c in self.checks if not c.passed]

    def to_dict(self) -> dict[str, Any]:
        """Plain figures for YAML and JSON, in the units people read (each key names its unit)."""
        out: dict[str, Any] = {"kind": self.kind, "pass": self.passed, "views": list(self.views),
                               "checks": [c.to_dict() for c in self.checks],
                               "tolerances": self.tolerances.written()}
        if self.turntable is not None:
            out["turntable"] = self.turntable.to_dict()
        if self.linear is not None:
            out["linear"] = self.linear.to_dict()
        return out


def _paired_views(cal: Calibration, commanded: Mapping[str, float], what: str) -> tuple[list, np.ndarray, list[str]]:
    # in the order of ``commanded`` (the capture order: each step is one move of the stage)
    by_name = {v.name: v for v in cal.views}
    views = [by_name[k] for k in commanded if k in by_name]
    if len(views) < 3:
        raise DegenerateInputError(
            f"only {len(views)} calibrated views have a commanded {what} (views {[v.name for v in cal.views][:8]}…, "
            f"poses {list(commanded)[:8]}…); validate a calibration made from this session's poses"
        )
    return ([v.T_rig_board for v in views], np.array([float(commanded[v.name]) for v in views]),
            [v.name for v in views])


def _reprojection_check(cal: Calibration, tol: Tolerances) -> list[Check]:
    if tol.reprojection_px is None or not math.isfinite(cal.residuals.rms_px):
        return []
    return [Check("reprojection_px", cal.residuals.rms_px, tol.reprojection_px, "px",
                  "RMS reprojection error of the calibration")]


def validate_turntable_calibration(
    cal: Calibration,
    commanded_rad: Mapping[str, float],
    p_board: np.ndarray,
    tolerances: Tolerances | None = None,
) -> ValidationReport:
    """Validate ``cal``'s board poses against a turntable sweep.

    ``commanded_rad``: view name -> commanded angle (radians) of the pose the view was taken at,
    in capture order (each step between consecutive entries is one move of the stage);
    ``p_board`` (M, 3) the target's grid points (metres). Views without a commanded angle are
    left out; at least 3 must pair up.
    """
    tol = tolerances or Tolerances()
    Ts, c, names = _paired_views(cal, commanded_rad, "angle")
    tv = validate_turntable(Ts, p_board, c)
    checks: list[Check] = []
    if tol.step_rad is not None:
        checks.append(Check("step_deg", tv.step_error_max_abs_rad, tol.step_rad, "rad",
                            "largest |measured − commanded| turn of one step"))
    if tol.circle_rms_percent is not None:
        checks.append(Check("circle_rms_percent", tv.circle_rms_percent, tol.circle_rms_percent, "%",
                            "RMS of the circle fits in % of the scene size (Ramalingam, Sturm & Lodha 2005, Table 4)"))
    if tol.circle_rms_m is not None:
        checks.append(Check("circle_rms_mm", tv.circle_rms_m, tol.circle_rms_m, "m", "RMS of the circle fits"))
    if tol.planarity_m is not None:
        checks.append(Check("planarity_mm", tv.planarity_rms_m, tol.planarity_m, "m",
                            "RMS distance of the trajectories to their planes"))
    if tol.axis_agreement_rad is not None:
        checks.append(Check("axis_agreement_deg", tv.axis_agreement_rad, tol.axis_agreement_rad, "rad",
                            "axis from the rotations against the axis from the circles"))
    checks += _reprojection_check(cal, tol)
    return ValidationReport("turntable", names, checks, turntable=tv, tolerances=tol)


def validate_linear_calibration(
    cal: Calibration,
    commanded_m: Mapping[str, float],
    p_board: np.ndarray,
    tolerances: Tolerances | None = None,
) -> ValidationReport:
    """Validate ``cal``'s board poses against a linear stage's moves (view name -> metres)."""
    tol = tolerances or Tolerances()
    Ts, c, names = _paired_views(cal, commanded_m, "position")
    lv = validate_linear_stage(Ts, p_board, c)
    checks: list[Check] = []
    if tol.straightness_m is not None:
        checks.append(Check("straightness_mm", lv.straightness_rms_m, tol.straightness_m, "m",
                            "RMS distance of the trajectories to straight lines"))
    if tol.step_m is not None:
        checks.append(Check("step_mm", float(np.max(np.abs(lv.step_error_m))), tol.step_m, "m",
                            "largest |measured − commanded| length of one step"))
    checks += _reprojection_check(cal, tol)
    return ValidationReport("linear", names, checks, linear=lv, tolerances=tol)


# --- cross-validation ------------------------------------------------------------------------


def split_views(keys: Sequence[Any], how: str = "alternate", seed: int = 0) -> tuple[list[Any], list[Any]]:
    """Two disjoint halves of the view keys: ``alternate`` (even / odd positions: both halves
    span the whole sweep), ``halves`` (first / second half) or ``random`` (seeded)."""
    keys = list(keys)
    if how == "alternate":
        return keys[0::2], keys[1::2]
    if how == "halves":
        n = (len(keys) + 1) // 2
        return keys[:n], keys[n:]
    if how == "random":
        perm = np.random.default_rng(seed).permutation(len(keys))
        n = (len(keys) + 1) // 2
        return [keys[i] for i in sorted(perm[:n])], [keys[i] for i in sorted(perm[n:])]
    raise InputError(f"split must be 'alternate', 'halves' or 'random'; got {how!r}")


@dataclass
class CrossValidation:
    """Two calibrations from disjoint halves of one session and their projection differences.

    ``views_a`` / ``views_b`` the view keys of each half; ``differences[cam]`` the projection
    difference of camera ``cam`` (B against A) over the area where the target was seen."""

    cal_a: Calibration
    cal_b: Calibration
    views_a: list[Any]
    views_b: list[Any]
    differences: dict[str, ProjectionDifference]

    def to_dict(self) -> dict[str, Any]:
        return {"views_a": [str(v) for v in self.views_a], "views_b": [str(v) for v in self.views_b],
                "rms_px": {"a": self.cal_a.residuals.rms_px, "b": self.cal_b.residuals.rms_px},
                "cameras": {c: d.to_dict() for c, d in self.differences.items()}}


def observed_pixels(detections: Mapping[Any, Any]) -> np.ndarray:
    """Every detected corner (N, 2) of one camera's detections (view -> Detection)."""
    qs = [np.asarray(d.q, dtype=float).reshape(-1, 2) for d in detections.values() if d is not None and len(d.ids)]
    return np.concatenate(qs) if qs else np.zeros((0, 2))


def cross_validate(
    detections: Mapping[str, Mapping[Any, Any]],
    image_sizes: Mapping[str, tuple[int, int]],
    options: CalibrationOptions | None = None,
    *,
    split: str = "alternate",
    seed: int = 0,
    distance_m: float | None = None,
    grid_step_px: float = 16.0,
    trace: Trace = NULL_TRACE,
) -> CrossValidation:
    """Calibrate the views of ``detections[camera][view]`` in two halves and compare the halves.

    Each camera's difference is fitted and measured over the calibrated area (the convex hull
    of every corner the camera saw), after the implied rotation (``calib/compare.py``).
    """
    keys = sorted({v for c in detections for v in detections[c]}, key=lambda k: (str(type(k)), k))
    a, b = split_views(keys, split, seed)
    if min(len(a), len(b)) < 3:
        raise DegenerateInputError(
            f"cross-validation splits {len(keys)} views into halves of {len(a)} and {len(b)}; "
            "each half needs at least 3 views: capture at least 6"
        )
    halves = []
    for part in (a, b):
        sub = {c: {v: d for v, d in detections[c].items() if v in set(part)} for c in detections}
        halves.append(calibrate_rig(sub, image_sizes, options, trace=trace))
    diffs = {}
    for c in detections:
        ma, mb = halves[0].cameras[c].model, halves[1].cameras[c].model
        grid = PixelGrid.over(ma.image_size, grid_step_px)
        region = coverage_mask(observed_pixels(detections[c]), grid)
        diffs[c] = projection_difference(ma, mb, distance_m=distance_m, grid_step_px=grid_step_px, region=region)
    return CrossValidation(halves[0], halves[1], a, b, diffs)
