"""ORB-SLAM3 settings YAML, its ``File.version: "1.0"`` format (read by ORB-SLAM3's ``Settings``).

A monocular camera or a stereo pair, both cameras of one type, with the keys of ORB-SLAM3's
examples (``Examples/Monocular-Inertial/EuRoC.yaml``, ``Examples/Stereo/TUM-VI.yaml``)::

    %YAML:1.0
    File.version: "1.0"
    Camera.type: "PinHole"                 # | "KannalaBrandt8"
    Camera1.fx: ...  Camera1.fy  Camera1.cx  Camera1.cy
    Camera1.k1  Camera1.k2  Camera1.p1  Camera1.p2  [Camera1.k3]   # PinHole: OpenCV's terms
    Camera1.k1  Camera1.k2  Camera1.k3  Camera1.k4                 # KannalaBrandt8
    Camera2.…                              # stereo: the second camera, same keys
    Stereo.T_c1_c2: !!opencv-matrix        # stereo: 4x4, camera 2 points into camera 1
    Camera1.overlappingBegin / End, Camera2.…   # KannalaBrandt8 stereo: columns seen by both
    Camera.width, Camera.height            # one image size for both cameras

``Stereo.T_c1_c2`` is ``T_rig_cam`` of the second camera when the first is the rig frame. Its
matrix is written with ``dt: f`` as in ORB-SLAM3's examples (ORB-SLAM3 reads its transforms as
32-bit floats) but with every double digit, so our reader gets the double back exactly.

ORB-SLAM3 exits when a required key is missing, so the writer also gives the non-calibration
keys it requires (``Camera.fps``, ``Camera.RGB``, ``Stereo.ThDepth``, ``ORBextractor.*``,
``Viewer.*``) the values of ORB-SLAM3's own EuRoC example, under a comment saying so; set them
for your camera. The cameras' names are kept in a comment (``# Camera1: "left"``) that the
reader takes back; without it cameras are ``cam0`` and ``cam1``. IMU keys are not written.
Pre-1.0 settings (``Camera.fx`` …) and ``Camera.type: "Rectified"`` are refused on reading.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_file
from .opencv_yaml import cv_matrix, matrix_lines, parse_opencv_text
from .yamlsafe import finite_yaml_number, read_text, yaml_number

KINDS: tuple[Kind, ...] = (
    Kind("PinHole", OPENCV_TERMS[:4]),
    Kind("PinHole", OPENCV_TERMS[:5]),
    Kind("KannalaBrandt8", fisheye=True),
)
#: Non-calibration keys ORB-SLAM3 requires, with the values of its EuRoC example.
REQUIRED_SETTINGS: tuple[tuple[str, int | float], ...] = (
    ("Camera.fps", 20),
    ("Camera.RGB", 1),
    ("ORBextractor.nFeatures", 1000),
    ("ORBextractor.scaleFactor", 1.2),
    ("ORBextractor.nLevels", 8),
    ("ORBextractor.iniThFAST", 20),
    ("ORBextractor.minThFAST", 7),
    ("Viewer.KeyFrameSize", 0.05),
    ("Viewer.KeyFrameLineWidth", 1.0),
    ("Viewer.GraphLineWidth", 0.9),
    ("Viewer.PointSize", 2.0),
    ("Viewer.CameraSize", 0.08),
    ("Viewer.CameraLineWidth", 3.0),
    ("Viewer.ViewpointX", 0.0),
    ("Viewer.ViewpointY", -0.7),
    ("Viewer.ViewpointZ", -3.5),
    ("Viewer.ViewpointF", 500.0),
)
STEREO_TH_DEPTH = 40.0
_NAME_COMMENT = re.compile(r'(?m)^# Camera([12]): (".*")\s*$')


# --- writing ------------------------------------------------------------------------------
def orbslam3_text(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[str, ExportReport]:
    """The settings text of one camera or a stereo pair (default: all, one or two) and the report."""
    names = select_cameras(cal, cameras, "ORB-SLAM3 settings (one camera or a stereo pair)", most=2)
    report = ExportReport("orbslam3")
    held = [hold(n, cal.cameras[n].model, KINDS, "ORB-SLAM3", approximate) for n in names]
    report.held.extend(held)
    types = {h.kind.name for h in held}
    if len(types) > 1:
        raise FileFormatError(
            f"ORB-SLAM3 takes two cameras of one type; {names[0]} and {names[1]} are {' and '.join(sorted(types))}; "
            "export them one by one with --camera"
        )
    sizes = {h.model.image_size for h in held}
    if len(sizes) > 1:
        raise FileFormatError(
            f"ORB-SLAM3 has one image size (Camera.width, Camera.height); {names[0]} and {names[1]} differ; "
            "export them one by one with --camera"
        )
    w, h = held[0].model.image_size
    out = [
        "%YAML:1.0",
        "",
        "# Camera calibration written by rigcal",
        *(f"# Camera{i}: {json.dumps(n, ensure_ascii=True)}" for i, n in enumerate(names, start=1)),
        'File.version: "1.0"',
        "",
        f'Camera.type: "{held[0].kind.name}"',
        "",
    ]
    for i, hd in enumerate(held, start=1):
        out += _camera_lines(i, hd) + [""]
    if len(held) == 2:
        T_c1_c2 = relative_to_first(cal, names)[names[1]]
        out += _matrix_f("Stereo.T_c1_c2", T_c1_c2) + [""]
    out += [f"Camera.width: {int(w)}", f"Camera.height: {int(h)}", ""]
    if len(held) == 2 and held[0].kind.fisheye:
        for i in (1, 2):
            out += [f"Camera{i}.overlappingBegin: 0", f"Camera{i}.overlappingEnd: {int(w) - 1}"]
        out.append("")
    out.append("# Not calibration: ORB-SLAM3 requires these keys; the values are its EuRoC example's, set yours")
    if len(held) == 2:
        out.append(f"Stereo.ThDepth: {yaml_number(STEREO_TH_DEPTH)}")
    out += [f"{k}: {v if isinstance(v, int) else yaml_number(v)}" for k, v in REQUIRED_SETTINGS]
    return "\n".join(out) + "\n", report


def _camera_lines(i: int, h: Held) -> list[str]:
    m = h.model
    terms = m.distortion_names if h.kind.fisheye else h.kind.terms
    return [f"Camera{i}.{n}: {_number(m.param(n))}" for n in ("fx", "fy", "cx", "cy", *terms)]


def _matrix_f(name: str, M: np.ndarray) -> list[str]:
    """A 4x4 float matrix in the layout of ORB-SLAM3's example settings."""
    return matrix_lines(name, M, _number, dt="f", indent="  ", wrap=" " * 9)


def _number(v: float) -> str:
    return finite_yaml_number(v, "ORB-SLAM3 settings")


def write_orbslam3(
    cal: Calibration, path: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write ORB-SLAM3 settings of one camera or a stereo pair, atomically."""
    text, report = orbslam3_text(cal, cameras, approximate)
    return write_export_file(report, path, text)


# --- reading ------------------------------------------------------------------------------
def looks_like_orbslam3(d: Any) -> bool:
    """True for the parsed mapping of an ORB-SLAM3 settings file (1.0 or older)."""
    return isinstance(d, dict) and ("File.version" in d or "Camera.type" in d) and (
        "Camera1.fx" in d or "Camera.fx" in d)


def read_orbslam3(path: str | os.PathLike[str]) -> Calibration:
    """Read the cameras of an ORB-SLAM3 1.0 settings file (one, or a stereo pair with Stereo.T_c1_c2)."""
    text = read_text(path)
    d = parse_opencv_text(text, str(path))
    try:
        return orbslam3_from_dict(d, _names(text), Path(path).name)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def _names(text: str) -> list[str]:
    found: dict[int, str] = {}
    for m in _NAME_COMMENT.finditer(text):
        try:
            v = json.loads(m.group(2))
        except ValueError:
            continue
        if isinstance(v, str) and v:
            found[int(m.group(1))] = v
    names = [found.get(1, "cam0"), found.get(2, "cam1")]
    return names if names[0] != names[1] else ["cam0", "cam1"]


def orbslam3_from_dict(d: dict[str, Any], names: Sequence[str] = ("cam0", "cam1"), where: str = "") -> Calibration:
    """A Calibration from the parsed keys of an ORB-SLAM3 1.0 settings file."""
    version = d.get("File.version")
    if version is None:
        raise FileFormatError(
            'File.version: missing; rigcal reads ORB-SLAM3\'s 1.0 settings (File.version: "1.0", Camera1.fx, ...)'
        )
    if str(version) != "1.0":
        raise FileFormatError(f'File.version: {version!r}: rigcal reads ORB-SLAM3 settings version "1.0"')
    kind = F.text(F.require(d, "Camera.type", ""), "Camera.type")
    if kind not in ("PinHole", "KannalaBrandt8"):
        raise FileFormatError(
            f"Camera.type: {kind!r}: rigcal reads PinHole and KannalaBrandt8 cameras"
            + (" (a Rectified pair has no distortion to read; export it from the original calibration)"
               if kind == "Rectified" else "")
        )
    size = (
        F.integer(F.require(d, "Camera.width", ""), "Camera.width", 1),
        F.integer(F.require(d, "Camera.height", ""), "Camera.height", 1),
    )
    cameras: dict[str, CameraResult] = {}
    cameras[names[0]] = CameraResult(model=_model(d, 1, kind, size))
    if "Camera2.fx" in d:
        T = cv_matrix(F.require(d, "Stereo.T_c1_c2", ""), "Stereo.T_c1_c2", (4, 4))
        T_c1_c2 = F.foreign_rigid_transform(T.tolist(), "Stereo.T_c1_c2")
        cameras[names[1]] = CameraResult(model=_model(d, 2, kind, size), T_rig_cam=T_c1_c2)
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan"), views=0, points=0),
        extra={"imported_from": {"format": "orbslam3", "files": where}},
    )


def _model(d: dict[str, Any], i: int, kind: str, size: tuple[int, int]) -> CameraModel:
    def value(n: str) -> float:
        return F.number(F.require(d, f"Camera{i}.{n}", ""), f"Camera{i}.{n}")

    lin = {n: value(n) for n in ("fx", "fy", "cx", "cy")}
    try:
        if kind == "KannalaBrandt8":
            return KannalaBrandt(size, np.array([*lin.values(), *(value(k) for k in ("k1", "k2", "k3", "k4"))]))
        terms = OPENCV_TERMS[:5] if f"Camera{i}.k3" in d else OPENCV_TERMS[:4]
        return PinholeOpenCV.from_values(size, lin | {t: value(t) for t in terms}, distortion=terms)
    except ModelInputError as e:
        raise FileFormatError(f"Camera{i}: {e}") from None


__all__ = ["KINDS", "looks_like_orbslam3", "orbslam3_from_dict", "orbslam3_text", "read_orbslam3", "write_orbslam3"]
