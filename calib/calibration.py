"""The result of a calibration, as every solver returns it and every file format stores it.

``calib/io/calibration_yaml.py`` writes and reads it in the ``calibration.yaml`` shape of
DESIGN.md with an exact round trip.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .models.base import CameraModel
from .verdict import Verdict, VerdictCheck


@dataclass
class CameraResult:
    """One calibrated camera of a rig.

    ``T_rig_cam`` (4, 4) maps camera points into the rig frame (``rig`` is ``cam0``);
    ``sigma`` one standard deviation per free parameter (same names as the model's);
    ``rms_px`` the RMS reprojection error over this camera's inlier corners.
    """

    model: CameraModel
    T_rig_cam: np.ndarray = field(default_factory=lambda: np.eye(4))
    sigma: dict[str, float] = field(default_factory=dict)
    rms_px: float = float("nan")


@dataclass
class Residuals:
    """Residual statistics over all cameras and views (inliers), pixels."""

    rms_px: float
    views: int
    points: int
    outliers: int = 0


@dataclass
class ViewResult:
    """One board pose: ``T_rig_board`` (4, 4) and the RMS per camera that saw it."""

    name: str
    T_rig_board: np.ndarray
    rms_px: dict[str, float] = field(default_factory=dict)
    points: dict[str, int] = field(default_factory=dict)


@dataclass
class Outlier:
    """A corner the solver rejected: which view, camera and corner id, and its residual (px)."""

    view: str
    camera: str
    corner_id: int
    residual_px: float


@dataclass
class Calibration:
    """A calibrated rig: cameras, rig geometry, residuals, views, and how it was solved.

    ``solve`` holds what is needed to solve again (target, model options, flags, inputs);
    ``extra`` holds method-specific results that the file keeps verbatim; ``checks`` the checks a
    method makes of its own result (hand-eye residual, Tsai's single view, …), which
    :func:`rigcal.calib.assess.assess_calibration` joins to the common ones in ``verdict``.
    """

    method: str
    cameras: dict[str, CameraResult]
    residuals: Residuals
    views: list[ViewResult] = field(default_factory=list)
    outliers: list[Outlier] = field(default_factory=list)
    solve: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)
    checks: list[VerdictCheck] = field(default_factory=list)
    verdict: Verdict | None = None

    @property
    def baseline_m(self) -> float | None:
        """Distance between the first two cameras' centres (metres), when there are two or more."""
        names = list(self.cameras)
        if len(names) < 2:
            return None
        t0 = self.cameras[names[0]].T_rig_cam[:3, 3]
        t1 = self.cameras[names[1]].T_rig_cam[:3, 3]
        return float(np.linalg.norm(t1 - t0))
