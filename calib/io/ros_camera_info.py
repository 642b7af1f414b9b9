"""ROS ``camera_info`` YAML, one file per camera, as camera_calibration_parsers writes and reads it.

Keys in the order of camera_calibration_parsers' ``writeCalibrationYml``::

    image_width: 640
    image_height: 480
    camera_name: left
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob           # | rational_polynomial | equidistant
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

plumb_bob holds k1 k2 p1 p2 k3, rational_polynomial k1 k2 p1 p2 k3 k4 k5 k6, equidistant the
Kannala–Brandt k1..k4 (image_geometry undistorts it with cv2.fisheye). A single camera has
R = I and P = [K' | 0] of :func:`.rectify.mono_projection`; a stereo pair has the R and P of
:func:`.rectify.stereo_rectify` (right camera: P[0, 3] = −fx'·B). Reading a pair back recovers
its relative pose from R and P (eq. (S2) inverted), to rounding.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..geometry import invert_T
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from ..rectify import mono_projection, pair_from_rectification, stereo_rectify
from . import fields as F
from .convert import ExportReport, Kind, hold, relative_to_first, select_cameras
from .export import write_per_camera
from .yamlsafe import dump_yaml, load_yaml, read_text

KINDS: tuple[Kind, ...] = (
    Kind("plumb_bob", OPENCV_TERMS[:5]),
    Kind("rational_polynomial", OPENCV_TERMS[:8]),
    Kind("equidistant", fisheye=True),
)
KEYS = (
    "image_width",
    "image_height",
    "camera_name",
    "camera_matrix",
    "distortion_model",
    "distortion_coefficients",
    "rectification_matrix",
    "projection_matrix",
)
#: Models image_geometry knows under other names.
_ALIASES = {"fisheye": "equidistant"}
_TERMS = {"plumb_bob": OPENCV_TERMS[:5], "rational_polynomial": OPENCV_TERMS[:8]}


# --- writing ------------------------------------------------------------------------------
def ros_texts(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False, alpha: float = 0.0
) -> tuple[dict[str, str], ExportReport]:
    """camera_info YAML text per camera (one, or a rectified stereo pair), and the report."""
    names = select_cameras(cal, cameras, "ROS camera_info (one camera or a stereo pair)", most=2)
    report = ExportReport("ros")
    held = [hold(n, cal.cameras[n].model, KINDS, "ROS camera_info", approximate) for n in names]
    report.held.extend(held)
    if len(held) == 1:
        R = [np.eye(3)]
        P = [mono_projection(held[0].model, alpha)]
    else:
        T_c1_c0 = invert_T(relative_to_first(cal, names)[names[1]])
        rect = stereo_rectify(held[0].model, held[1].model, T_c1_c0, alpha)
        R, P = [rect.R0, rect.R1], [rect.P0, rect.P1]
    texts = {}
    for h, Ri, Pi in zip(held, R, P):
        texts[h.camera] = dump_yaml(camera_info_dict(h.camera, h.model, h.kind.name, Ri, Pi))
    return texts, report


def camera_info_dict(name: str, model: CameraModel, distortion_model: str, R: np.ndarray, P: np.ndarray) -> dict:
    """The camera_info mapping of one camera, keys in camera_calibration_parsers' order."""
    w, h = model.image_size
    return {
        "image_width": int(w),
        "image_height": int(h),
        "camera_name": name,
        "camera_matrix": _matrix(model.K()),
        "distortion_model": distortion_model,
        "distortion_coefficients": _matrix(np.asarray(model.dist_coeffs(), float).reshape(1, -1)),
        "rectification_matrix": _matrix(R),
        "projection_matrix": _matrix(P),
    }


def _matrix(M: np.ndarray) -> dict[str, Any]:
    M = np.atleast_2d(np.asarray(M, dtype=float))
    return {"rows": int(M.shape[0]), "cols": int(M.shape[1]), "data": [float(x) for x in M.ravel()]}


def write_ros(
    cal: Calibration,
    out: str | os.PathLike[str],
    cameras: Sequence[str] | None = None,
    approximate: bool = False,
    alpha: float = 0.0,
) -> ExportReport:
    """Write camera_info YAML: one camera to the file ``out``; a pair to ``out/<camera>.yaml``.

    A pair's file names are the cameras' names made safe (:func:`.names.safe_file_name`:
    ``../../x`` is written as ``out/x.yaml``, never outside ``out``); both files are written
    all or nothing, and a folder ``out`` created here is removed again when they fail.
    """
    texts, report = ros_texts(cal, cameras, approximate, alpha)
    return write_per_camera(report, out, texts, ".yaml", "the ROS export")


# --- reading ------------------------------------------------------------------------------
def looks_like_ros(d: Any) -> bool:
    return isinstance(d, dict) and "camera_matrix" in d and ("projection_matrix" in d or "distortion_model" in d)


def read_ros(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> Calibration:
    """Read one camera_info file, or the two of a rectified stereo pair (left first)."""
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    if not 1 <= len(paths) <= 2:
        raise FileFormatError(f"ROS camera_info: give one file or the two of a stereo pair, got {len(paths)}")
    infos = []
    for p in paths:
        d = F.mapping(load_yaml(read_text(p), str(p)), "")
        try:
            infos.append(camera_info_from_dict(d))
        except FileFormatError as e:
            raise FileFormatError(f"{p}: {e}") from None
    cameras: dict[str, CameraResult] = {}
    for i, (name, model, _, _) in enumerate(infos):
        if name in cameras:
            name = f"{name}_{i}"
        cameras[name] = CameraResult(model=model)
    if len(infos) == 2:
        (_, _, R0, P0), (n1, _, R1, P1) = infos
        if np.any(P0[:, 3] != 0):
            raise FileFormatError(f"{paths[0]}: projection_matrix: the first camera of a pair has P[:, 3] = 0")
        if not np.allclose(P0[:, :3], P1[:, :3], rtol=0, atol=1e-9 * abs(P0[0, 0])):
            raise FileFormatError(
                f"{paths[1]}: projection_matrix: its K' differs from {Path(paths[0]).name}'s; not one rectified pair"
            )
        T_c1_c0 = pair_from_rectification(R0, R1, P1)
        cameras[list(cameras)[1]].T_rig_cam = invert_T(T_c1_c0)
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan"), views=0, points=0),
        extra={"imported_from": {"format": "ros", "files": ", ".join(Path(p).name for p in paths)}},
    )


def camera_info_from_dict(d: dict[str, Any]) -> tuple[str, CameraModel, np.ndarray, np.ndarray]:
    """(camera name, model, rectification R (3, 3), projection P (3, 4)) of one camera_info mapping."""
    for k in KEYS:
        F.require(d, k, "")
    w = F.integer(d["image_width"], "image_width", 1)
    h = F.integer(d["image_height"], "image_height", 1)
    name = d["camera_name"]
    name = F.text(str(name) if isinstance(name, int | float) and not isinstance(name, bool) else name, "camera_name")
    K = _ros_matrix(d["camera_matrix"], "camera_matrix", 3, 3)
    dm = F.text(d["distortion_model"], "distortion_model")
    dm = _ALIASES.get(dm, dm)
    D = _ros_matrix(d["distortion_coefficients"], "distortion_coefficients").reshape(-1)
    R = _ros_matrix(d["rectification_matrix"], "rectification_matrix", 3, 3)
    F.check_rotation(R, "rectification_matrix", F.FOREIGN_ROTATION_TOL)
    R = F.nearest_rotation(R)
    P = _ros_matrix(d["projection_matrix"], "projection_matrix", 3, 4)
    try:
        if dm == "equidistant":
            model: CameraModel = KannalaBrandt.from_opencv((w, h), K, D)
        elif dm in _TERMS:
            terms = _TERMS[dm]
            if D.shape[0] > len(terms):
                raise FileFormatError(
                    f"distortion_coefficients: {dm} has at most {len(terms)} coefficients, got {D.shape[0]}"
                )
            values = dict(zip(terms, np.concatenate([D, np.zeros(len(terms) - D.shape[0])])))
            model = PinholeOpenCV.from_opencv((w, h), K, np.array([values[t] for t in terms]))
        else:
            raise FileFormatError(f"distortion_model: {dm!r} is not one of plumb_bob, rational_polynomial, equidistant")
    except ModelInputError as e:
        raise FileFormatError(f"camera_matrix, distortion_coefficients: {e}") from None
    return name, model, R, P


def _ros_matrix(v: Any, path: str, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    v = F.mapping(v, path)
    r = F.integer(F.require(v, "rows", path), F.join(path, "rows"), 1)
    c = F.integer(F.require(v, "cols", path), F.join(path, "cols"), 1)
    if rows is not None and (r, c) != (rows, cols):
        raise FileFormatError(f"{path}: expected {rows}x{cols}, got {r}x{c}")
    if rows is None and min(r, c) != 1:
        raise FileFormatError(f"{path}: expected one row or one column, got {r}x{c}")
    return F.flat_matrix(F.require(v, "data", path), r, c, F.join(path, "data"))
