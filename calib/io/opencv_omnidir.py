"""cv2.omnidir calibrations in OpenCV FileStorage (YAML, or XML when the file ends in ``.xml``).

One camera, with the keys of opencv_contrib's ``modules/ccalib/samples/omni_calibration.cpp``
(its ``saveCameraParams``) for the three results of ``cv2.omnidir.calibrate``::

    %YAML:1.0
    ---
    image_width: 1024
    image_height: 1024
    camera_name: "cam0"
    camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [fx, s, cx, 0, fy, cy, 0, 0, 1]}   # K
    distortion_coefficients: !!opencv-matrix {rows: 1, cols: 4, dt: d, data: [k1, k2, p1, p2]}         # D
    xi: 1.3                                                                                            # xi

so that ``K = fs.getNode("camera_matrix").mat()``, ``D = fs.getNode("distortion_coefficients").mat()``
and ``xi = fs.getNode("xi").real()`` go straight into ``cv2.omnidir.projectPoints``, ``undistortImage``
or ``initUndistortRectifyMap``. The reader also takes the files that name them ``K``, ``D`` and
``xi`` (and ``xi`` as a 1x1 matrix, as ``cv2.omnidir.calibrate`` returns it).

The model is rigcal's ``omnidir`` (Mei's unified model in cv2.omnidir's parameters, skew
included), exactly. A pinhole with k1 k2 p1 p2 only is the same camera with ξ = 0 (eqs. U1-U4
of :mod:`..models.omnidir` with ξ = 0 are the pinhole's projection), so it is held exactly too;
every other model is refused, or refitted with ``approximate`` (:mod:`.refit`) and its largest
difference reported. OpenCV's pixel origin is the centre of the top-left pixel, as rigcal's.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError, SolverError
from ..models.base import CameraModel
from ..models.omnidir import Omnidir
from ..models.pinhole import PinholeOpenCV
from . import fields as F
from .convert import HOLDING_FORMATS, ExportReport, Held, Kind, LossyConversionError, select_cameras
from .export import write_export_file
from .opencv_yaml import Entry, _string, cv_matrix, parse_opencv_text, yaml_text
from .refit import RefitError, linear_guess, refit
from .yamlsafe import read_text

OMNIDIR = Kind("omnidir")
#: The values of xi a refit into cv2.omnidir starts from.
REFIT_XI_STARTS: tuple[float, ...] = (0.5, 1.0, 2.0)
#: The key spellings of K, D and xi: the omni_calibration sample's, then the bare names.
_KEYS: tuple[tuple[str, str, str], ...] = (("camera_matrix", "distortion_coefficients", "xi"), ("K", "D", "xi"))


# --- writing ------------------------------------------------------------------------------
def hold_omnidir(camera: str, model: CameraModel, approximate: bool) -> Held:
    """``model`` as cv2.omnidir holds it: itself for an omnidir camera, ξ = 0 for a pinhole
    with k1 k2 p1 p2 only, else a refit of omnidir when ``approximate``."""
    if isinstance(model, Omnidir):
        return Held(camera, model, OMNIDIR)
    if isinstance(model, PinholeOpenCV):
        v = model.params_dict()
        if all(v[t] == 0.0 for t in model.distortion_names if t not in ("k1", "k2", "p1", "p2")):
            values = {"xi": 0.0} | {n: v.get(n, 0.0) for n in ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")}
            return Held(camera, Omnidir.from_values(model.image_size, values, skew=False), OMNIDIR)
    if not approximate:
        holders = HOLDING_FORMATS.get(model.name, ())
        elsewhere = f"; formats that hold it: rigcal, json, {', '.join(holders)}" if holders else ""
        raise LossyConversionError(
            f"{camera}: cv2.omnidir cannot hold this {model.name} camera exactly (it has omnidir: "
            "xi, K with skew, k1 k2 p1 p2); pass --approximate to refit it over the image and see the "
            f"largest difference in px{elsewhere}"
        )
    fx, fy, cx, cy = linear_guess(model)
    # Near the axis the unified model's focal length is f (1 + xi); the refit starts from a few xi
    # (a single start can run off to a fold of the model) and keeps the closest.
    result = None
    failure: Exception | None = None
    for xi in REFIT_XI_STARTS:
        start = Omnidir.from_values(model.image_size, {"xi": xi, "fx": (1 + xi) * fx, "fy": (1 + xi) * fy, "cx": cx,
                                                       "cy": cy, "k1": 0.0, "k2": 0.0, "p1": 0.0, "p2": 0.0})
        try:
            r = refit(model, start)
        except (RefitError, SolverError) as e:
            failure = e
            continue
        if result is None or r.max_px < result.max_px:
            result = r
    if result is None:
        raise RefitError(f"{camera}: cv2.omnidir cannot hold this {model.name} camera: {failure}")
    return Held(camera, result.model, OMNIDIR, result)


def omnidir_entries(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[list[Entry], ExportReport]:
    """The keys and values of the omni_calibration sample's file for one camera, and the report."""
    (name,) = select_cameras(cal, cameras, "a cv2.omnidir calibration file", most=1)
    report = ExportReport("opencv-omnidir")
    held = hold_omnidir(name, cal.cameras[name].model, approximate)
    report.held.append(held)
    m = held.model
    assert isinstance(m, Omnidir)
    out: list[Entry] = []
    if cal.residuals.views:
        out.append(("nFrames", int(cal.residuals.views)))
    out += [
        ("image_width", int(m.image_size[0])),
        ("image_height", int(m.image_size[1])),
        ("camera_name", _string(name)),
        ("camera_matrix", m.K()),
        ("distortion_coefficients", m.dist_coeffs().reshape(1, 4)),
        ("xi", float(m.xi())),
    ]
    rms = cal.cameras[name].rms_px
    if rms is not None and np.isfinite(rms):
        out.append(("rms", float(rms)))
    return out, report


def write_opencv_omnidir(
    cal: Calibration, path: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write one camera of ``cal`` as a cv2.omnidir FileStorage file (XML when ``path`` ends in
    ``.xml``, YAML otherwise), atomically."""
    entries, report = omnidir_entries(cal, cameras, approximate)
    if Path(path).suffix.lower() == ".xml":
        from .opencv_xml import xml_text

        text = xml_text(entries)
    else:
        text = yaml_text(entries)
    return write_export_file(report, path, text)


# --- reading ------------------------------------------------------------------------------
def looks_like_opencv_omnidir(d: Any) -> bool:
    """True for the parsed keys of a cv2.omnidir file: a camera matrix with ``xi`` beside it."""
    return isinstance(d, dict) and "xi" in d and any(k in d for k, _, _ in _KEYS)


def read_opencv_omnidir(path: str | os.PathLike[str]) -> Calibration:
    """Read a cv2.omnidir FileStorage file (YAML or XML) into one ``omnidir`` camera."""
    text = read_text(path)
    if text.lstrip().startswith("<"):
        from .opencv_xml import parse_opencv_xml

        d = parse_opencv_xml(text, str(path))
    else:
        d = parse_opencv_text(text, str(path))
    try:
        name, model, rms = _camera(d)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None
    return Calibration(
        method="import",
        cameras={name: CameraResult(model=model, rms_px=rms)},
        residuals=Residuals(rms_px=rms, views=0, points=0),
        extra={"imported_from": {"format": "opencv-omnidir", "files": Path(path).name}},
    )


def _camera(d: dict[str, Any]) -> tuple[str, CameraModel, float]:
    kkey, dkey, xkey = next(((k, dk, x) for k, dk, x in _KEYS if k in d), _KEYS[0])
    w = F.integer(F.require(d, "image_width", ""), "image_width", 1)
    h = F.integer(F.require(d, "image_height", ""), "image_height", 1)
    K = cv_matrix(F.require(d, kkey, ""), kkey, (3, 3))
    D = cv_matrix(F.require(d, dkey, ""), dkey, (1, 4), (4, 1)).reshape(4)
    xi_node = F.require(d, xkey, "")
    xi = float(cv_matrix(xi_node, xkey, (1, 1))[0, 0]) if isinstance(xi_node, dict) else F.number(xi_node, xkey)
    name = d.get("camera_name", "cam0")
    name = F.text(str(name) if isinstance(name, int | float) and not isinstance(name, bool) else name, "camera_name")
    rms = F.number(d["rms"], "rms") if "rms" in d else float("nan")
    try:
        model = Omnidir.from_opencv((w, h), K, xi, D)
    except ModelInputError as e:
        raise FileFormatError(f"{kkey}, {dkey}, {xkey}: {e}") from None
    return name, model, rms


__all__ = ["OMNIDIR", "hold_omnidir", "looks_like_opencv_omnidir", "omnidir_entries", "read_opencv_omnidir",
           "write_opencv_omnidir"]
