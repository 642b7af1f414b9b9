"""What ``report.html`` shows, as plain data: the calibration, the session's record, the
detections, the validation and the figures computed from them. Gathered by
``app/services/report.py``; rendered by ``figures.py`` and ``html.py``, which read nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.assess import JudgedSigma
from rigcal.calib.calibration import Calibration
from rigcal.calib.compare import ProjectionDifference, focus_mask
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
    #: the σ the verdict judged (``calib.assess.verdict_sigma``): per camera, mode camera, and a
    #: rig-frame point at ``distance_m`` (mode rig); ``uncertainty_seen`` where corners were seen
    uncertainty: dict[str, JudgedSigma] | None = None
    uncertainty_rig: dict[str, JudgedSigma] | None = None
    uncertainty_seen: dict[str, np.ndarray] | None = None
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
            out["uncertainty_median_px"] = {c: centre_sigma(u, self.calibration.cameras[c].model.image_size)
                                            for c, u in self.uncertainty.items()}
            worst = {c: u.worst() for c, u in self.uncertainty.items()}
            out["uncertainty_worst_px"] = {c: w[0] for c, w in worst.items()}
            out["uncertainty_model"] = {c: w[1] for c, w in worst.items()}
        return out


def centre_sigma(u: JudgedSigma, image_size: tuple[int, int]) -> float:
    """The median σ (px) in mrcal's focus circle (radius min(W, H)/6 about the centre), where the
    verdict's rotation was fitted: what the camera's middle is known to."""
    s = u.sigma_px[focus_mask(u.grid, image_size) & np.isfinite(u.sigma_px)]
    return float(np.median(s)) if s.size else float("nan")
