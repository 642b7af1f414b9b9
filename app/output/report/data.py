"""What ``report.html`` shows, as plain data: the calibration, the session's record, the
detections, the validation and the figures computed from them. Gathered by
``app/services/report.py``; rendered by ``figures.py`` and ``html.py``, which read nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rigcal.calib.calibration import Calibration
from rigcal.calib.compare import ProjectionDifference
from rigcal.calib.uncertainty import ProjectionUncertainty
from rigcal.calib.validate import CrossValidation, ValidationReport

#: seed 002 Table 4: RMS of circle fits to grid points of turntable sequences, % of scene size
TABLE4 = [("Fisheye", 14, 0.64, 0.49), ("Spherical", 19, 2.40, 1.60), ("Hyperbolic", 12, 0.81, 1.17)]


@dataclass
class ReportInputs:
    """Everything the report shows; fields left None render as a stated absence, never empty."""

    title: str
    calibration: Calibration
    calibration_path: Path
    session_meta: dict[str, Any] = field(default_factory=dict)
    session_path: Path | None = None
    target: Any = None
    detections: dict[str, dict[str, Any]] | None = None
    validation: ValidationReport | None = None
    validation_error: str | None = None
    cross: CrossValidation | None = None
    cross_error: str | None = None
    comparison: dict[str, ProjectionDifference] | None = None
    comparison_path: Path | None = None
    uncertainty: dict[str, ProjectionUncertainty] | None = None
    uncertainty_rig: dict[str, ProjectionUncertainty] | None = None
    uncertainty_error: str | None = None
    stage_fit: dict[str, Any] | None = None
    distance_m: float = 1.0
    software: str = ""
    created: str = ""




    def summary(self) -> dict[str, Any]:
        """The report's figures for ``--json``: the corners it shows per camera (views, corners),
        verdict, cross-validation, stage fit, uncertainty."""
        out: dict[str, Any] = {}
        if self.detections:
            out["detections"] = {c: {"views": sum(1 for d in views.values() if len(d)),
                                     "corners": int(sum(len(d) for d in views.values()))}
                                 for c, views in self.detections.items()}
        if self.validation is not None:
            out["validation_pass"] = self.validation.passed
        if self.cross is not None:
            out["cross_validation"] = self.cross.to_dict()["cameras"]
        if self.stage_fit:
            out["stage_fit"] = self.stage_fit
        if self.uncertainty:
            out["uncertainty_median_px"] = {c: u.stats()["median_px"] for c, u in self.uncertainty.items()}
        return out
