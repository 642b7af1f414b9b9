"""OpenCV FileStorage YAML: the calibration files of OpenCV's samples, read by ``cv2.FileStorage``.

One camera, with the keys of OpenCV's calibration sample (tutorial ``camera_calibration.cpp``)::

    %YAML:1.0
    ---
    nr_of_frames: 13
    image_width: 640
    image_height: 480
    camera_name: "cam0"
    fisheye_model: 0                       # 1: cv2.fisheye (Kannala–Brandt), D = k1..k4
    camera_matrix: !!opencv-matrix {rows: 3, cols: 3, dt: d, data: [...]}
    distortion_coefficients: !!opencv-matrix {rows: N, cols: 1, ...}   # N = 4, 5, 8, 12
    avg_reprojection_error: 0.39

A stereo pair, with the keys of ``stereo_calib.cpp`` (M1 D1 M2 D2, R T, R1 R2 P1 P2 Q) plus
E and F of :mod:`.rectify`; ``R, T`` map camera 1 points into camera 2 (``T_c2_c1``).

Numbers are written with Python's shortest exact representation, which ``cv2.FileStorage``
reads back to the last bit. The reader takes files that ``cv2.FileStorage`` wrote: it drops
the ``%YAML:1.0`` / ``%YAML 1.2`` directive that PyYAML rejects, drops the ``!!opencv-matrix``
tags, reads the rest with ``yaml.safe_load``, and reads OpenCV's number spellings that
YAML 1.1 takes for text (``1e+17``, ``.Nan``).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..geometry import invert_T, make_T
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from ..rectify import essential_fundamental, stereo_rectify
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_file
from .yamlsafe import load_yaml, read_text, yaml_number

#: The camera models an OpenCV file holds: distCoeffs of length 4, 5, 8, 12, and cv2.fisheye.
KINDS: tuple[Kind, ...] = (
    Kind("opencv-4", OPENCV_TERMS[:4]),
    Kind("opencv-5", OPENCV_TERMS[:5]),
    Kind("opencv-8", OPENCV_TERMS[:8]),
    Kind("opencv-12", OPENCV_TERMS),
    Kind("fisheye", fisheye=True),
)
_DIRECTIVE = re.compile(r"\A\s*%YAML[: ]\s*1\.\d+[^\n]*\n")
_TAG = re.compile(r"(?<=[\s:\-])!!opencv-(?:nd-)?matrix(?=\s)")
_CV_NUMBER = re.compile(r"\A[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\Z")
_CV_SPECIAL = {".nan": float("nan"), ".inf": float("inf"), "-.inf": float("-inf"), "+.inf": float("inf")}


# --- writing ------------------------------------------------------------------------------
def write_opencv(
    cal: Calibration,
    path: str | os.PathLike[str],
    cameras: Sequence[str] | None = None,
    approximate: bool = False,
    alpha: float = 0.0,
) -> ExportReport:
    """Write one camera, a stereo pair or more cameras of ``cal`` as OpenCV FileStorage, atomically:
    XML when ``path`` ends in ``.xml`` (:mod:`.opencv_xml`, as ``cv2.FileStorage`` decides), YAML otherwise.

    ``cameras`` picks the cameras (default: all); ``alpha`` is the rectification's free
    scaling (:func:`.rectify.stereo_rectify`).
    """
    entries, report = opencv_entries(cal, cameras, approximate, alpha)
    if Path(path).suffix.lower() == ".xml":
        from .opencv_xml import xml_text

        text = xml_text(entries)
    else:
        text = yaml_text(entries)
    return write_export_file(report, path, text)


def opencv_text(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False, alpha: float = 0.0
) -> tuple[str, ExportReport]:
    """The OpenCV YAML text of one camera, a pair or more cameras, and how each camera was held."""
    entries, report = opencv_entries(cal, cameras, approximate, alpha)
    return yaml_text(entries), report


#: One key of an OpenCV file and its value: int, float, text or a matrix (float64 array).
Entry = tuple[str, "int | float | str | np.ndarray"]


def opencv_entries(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False, alpha: float = 0.0
) -> tuple[list[Entry], ExportReport]:
    """The keys and values of an OpenCV calibration file, in order, whatever its syntax (YAML, XML).

    One camera: the calibration sample's keys; two: ``stereo_calib.cpp``'s; three or more:
    the N-camera layout of :func:`_n_camera_entries`.
    """
    names = select_cameras(cal, cameras, "an OpenCV calibration file")
    report = ExportReport("opencv")
    held = [hold(n, cal.cameras[n].model, KINDS, "OpenCV", approximate) for n in names]
    report.held.extend(held)
    out: list[Entry] = []
    r = cal.residuals
    if r.views:
        out.append(("nr_of_frames", int(r.views)))
    if len(held) > 2:
        out += _n_camera_entries(cal, names, held)
        if np.isfinite(r.rms_px):
            out.append(("avg_reprojection_error", float(r.rms_px)))
        return out, report
    fisheye = [h.kind.fisheye for h in held]
    if len(set(fisheye)) > 1:
        raise FileFormatError(
            f"an OpenCV stereo file holds two cameras of one kind; {names[0]} and {names[1]} differ "
            "(pinhole and fisheye); export them one by one with --camera"
        )
    w, h = held[0].model.image_size
    out += [("image_width", int(w)), ("image_height", int(h))]
    if len(held) == 1:
        out.append(("camera_name", _string(names[0])))
        out.append(("fisheye_model", int(fisheye[0])))
        out.append(("camera_matrix", held[0].model.K()))
        out.append(("distortion_coefficients", _dist(held[0].model).reshape(-1, 1)))
        rms = cal.cameras[names[0]].rms_px
    else:
        if held[0].model.image_size != held[1].model.image_size:
            raise FileFormatError(
                f"an OpenCV stereo file has one image size; {names[0]} is {held[0].model.image_size}, "
                f"{names[1]} is {held[1].model.image_size}; export them one by one with --camera"
            )
        out.append(("camera_name_1", _string(names[0])))
        out.append(("camera_name_2", _string(names[1])))
        out.append(("fisheye_model", int(fisheye[0])))
        m0, m1 = held[0].model, held[1].model
        T_first = relative_to_first(cal, names)
        T_c2_c1 = invert_T(T_first[names[1]])
        E, Fm = essential_fundamental(m0, m1, T_c2_c1)
        rect = stereo_rectify(m0, m1, T_c2_c1, alpha)
        out += [("M1", m0.K()), ("D1", _dist(m0).reshape(1, -1)), ("M2", m1.K()), ("D2", _dist(m1).reshape(1, -1))]
        out += [("R", T_c2_c1[:3, :3]), ("T", T_c2_c1[:3, 3].reshape(3, 1)), ("E", E), ("F", Fm)]
        out += [("R1", rect.R0), ("R2", rect.R1), ("P1", rect.P0), ("P2", rect.P1), ("Q", rect.Q)]
        rms = r.rms_px
    if np.isfinite(rms):
        out.append(("avg_reprojection_error", float(rms)))
    return out, report


def _n_camera_entries(cal: Calibration, names: Sequence[str], held: Sequence[Held]) -> list[Entry]:
    """Three or more cameras: ``camera_count`` N, then per camera i = 0..N-1 ``camera_name_i``,
    ``image_width_i``, ``image_height_i``, ``fisheye_model_i``, ``camera_matrix_i``,
    ``distortion_coefficients_i`` (a column, as in the one-camera file) and, for i >= 1, ``R_i``
    (3x3) and ``T_i`` (3x1) mapping camera 0 points into camera i (``T_ci_c0``, the convention of
    the stereo file's R and T). Camera 0 is the reference; each camera keeps its own size and kind.
    """
    T_first = relative_to_first(cal, names)
    out: list[Entry] = [("camera_count", len(names))]
    for i, (n, h) in enumerate(zip(names, held)):
        w, hh = h.model.image_size
        out += [(f"camera_name_{i}", _string(n)), (f"image_width_{i}", int(w)), (f"image_height_{i}", int(hh))]
        out += [(f"fisheye_model_{i}", int(h.kind.fisheye)), (f"camera_matrix_{i}", h.model.K())]
        out.append((f"distortion_coefficients_{i}", _dist(h.model).reshape(-1, 1)))
        if i > 0:
            T_ci_c0 = invert_T(T_first[n])
            out += [(f"R_{i}", T_ci_c0[:3, :3]), (f"T_{i}", T_ci_c0[:3, 3].reshape(3, 1))]
    return out


def yaml_text(entries: Sequence[Entry]) -> str:
    """The FileStorage YAML text of ``entries``, numbers exact (shortest ``repr``)."""
    out = ["%YAML:1.0", "---"]
    for key, v in entries:
        if isinstance(v, np.ndarray):
            out += _matrix(key, v)
        elif isinstance(v, str):
            out.append(f"{key}: {v}")
        elif isinstance(v, float):
            out.append(f"{key}: {yaml_number(v)}")
        else:
            out.append(f"{key}: {int(v)}")
    return "\n".join(out) + "\n"


def _dist(m: CameraModel) -> np.ndarray:
    return np.asarray(m.dist_coeffs(), dtype=float)


def _string(s: str) -> str:
    if not re.fullmatch(r"[A-Za-z0-9_.\-/ ]+", s):
        raise FileFormatError(f"camera name {s!r}: OpenCV files take letters, digits and _ . - / only")
    return json.dumps(s)


def _matrix(name: str, M: np.ndarray) -> list[str]:
    """OpenCV's own layout of a double matrix, four numbers a line."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if not np.all(np.isfinite(M)):
        raise FileFormatError(f"{name}: contains NaN or infinity; cannot be written")
    return matrix_lines(name, M, yaml_number)


def matrix_lines(
    name: str,
    M: np.ndarray,
    number: Callable[[float], str],
    dt: str = "d",
    indent: str = "   ",
    wrap: str = "       ",
    pad: str = " ",
) -> list[str]:
    """The lines of a FileStorage ``!!opencv-matrix`` entry ``name`` of M, four numbers a line.

    ``number`` writes each number; ``dt`` is the element type (``d`` double, ``f`` float);
    ``indent`` leads the keys, ``wrap`` each further line of data, ``pad`` stands inside the
    brackets: by default OpenCV's own layout, otherwise that of a tool's example files.
    """
    M = np.atleast_2d(np.asarray(M, dtype=float))
    nums = [number(x) for x in M.ravel()]
    data = f",\n{wrap}".join(", ".join(nums[i : i + 4]) for i in range(0, len(nums), 4))
    return [
        f"{name}: !!opencv-matrix",
        f"{indent}rows: {M.shape[0]}",
        f"{indent}cols: {M.shape[1]}",
        f"{indent}dt: {dt}",
        f"{indent}data: [{pad}{data}{pad}]",
    ]


# --- reading ------------------------------------------------------------------------------
def parse_opencv_text(text: str, source: str) -> dict[str, Any]:
    """The top-level mapping of an OpenCV FileStorage YAML text (matrices left as mappings)."""
    text = _DIRECTIVE.sub("\n", text, count=1)  # a blank line keeps the line numbers of errors
    text = _TAG.sub("", text)
    return F.mapping(load_yaml(text, source), "")


def looks_like_opencv(text: str) -> bool:
    """True for a FileStorage YAML text (its directive or its matrix tag)."""
    return bool(_DIRECTIVE.match(text)) or "!!opencv-matrix" in text


def read_opencv(
    paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]],
    image_size: tuple[int, int] | None = None,
) -> Calibration:
    """Read an OpenCV calibration: one file, or several whose keys are merged (e.g. the
    ``intrinsics.yml`` and ``extrinsics.yml`` of ``stereo_calib.cpp``).

    ``image_size`` is needed only when the files carry no image_width / image_height.
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    merged: dict[str, Any] = {}
    for p in paths:
        text = read_text(p)
        d = _parse_xml(text, str(p)) if text.lstrip().startswith("<") else parse_opencv_text(text, str(p))
        for k, v in d.items():
            if k in merged:
                raise FileFormatError(f"{p}: {k}: given in two of the files {[str(x) for x in paths]}")
            merged[k] = v
    where = ", ".join(Path(p).name for p in paths)
    try:
        return opencv_from_dict(merged, image_size, where)
    except FileFormatError as e:
        raise FileFormatError(f"{where}: {e}") from None


def opencv_from_dict(d: dict[str, Any], image_size: tuple[int, int] | None = None, where: str = "") -> Calibration:
    """Build a Calibration from the parsed keys of OpenCV calibration file(s)."""
    if "camera_count" in d:
        return opencv_cameras_from_dict(d, where)
    if "xi" in d:
        raise FileFormatError("xi: a cv2.omnidir camera (K, D, xi), not a pinhole; read it with --from opencv-omnidir")
    size = _image_size(d, image_size)
    fisheye = bool(_integer(d["fisheye_model"], "fisheye_model")) if "fisheye_model" in d else False
    cameras: dict[str, CameraResult] = {}
    rms = _cv_float(d["avg_reprojection_error"], "avg_reprojection_error") if "avg_reprojection_error" in d else None
    if "camera_matrix" in d:
        name = F.text(d.get("camera_name", "cam0"), "camera_name")
        model = _model(d, "camera_matrix", "distortion_coefficients", size, fisheye)
        cameras[name] = CameraResult(model=model, rms_px=float("nan") if rms is None else rms)
    elif "M1" in d or "M2" in d:
        for key in ("M1", "D1", "M2", "D2", "R", "T"):
            if key not in d:
                hint = " (stereo_calib writes R and T to extrinsics.yml; read both files)" if key in "RT" else ""
                raise FileFormatError(f"{key}: missing; a stereo pair needs M1 D1 M2 D2 R T{hint}")
        n1 = F.text(d.get("camera_name_1", "cam0"), "camera_name_1")
        n2 = F.text(d.get("camera_name_2", "cam1"), "camera_name_2")
        if n1 == n2:
            raise FileFormatError(f"camera_name_2: {n2!r} is also camera_name_1; camera names must differ")
        m1 = _model(d, "M1", "D1", size, fisheye)
        m2 = _model(d, "M2", "D2", size, fisheye)
        R = cv_matrix(d["R"], "R", (3, 3))
        t = cv_matrix(d["T"], "T", (3, 1), (1, 3)).reshape(3)
        F.check_rotation(R, "R", F.FOREIGN_ROTATION_TOL)
        R = F.nearest_rotation(R)
        cameras[n1] = CameraResult(model=m1)
        cameras[n2] = CameraResult(model=m2, T_rig_cam=invert_T(make_T(R, t)))
    else:
        raise FileFormatError("camera_matrix: missing (nor M1/M2 of a stereo pair): not an OpenCV calibration file")
    frames = next((d[k] for k in ("nr_of_frames", "nframes") if k in d), 0)
    frames = _integer(frames, "nr_of_frames")
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan") if rms is None else rms, views=frames, points=0),
        extra={"imported_from": {"format": "opencv", "files": where}},
    )


def _parse_xml(text: str, source: str) -> dict[str, Any]:
    from .opencv_xml import parse_opencv_xml

    return parse_opencv_xml(text, source)


def opencv_cameras_from_dict(d: dict[str, Any], where: str = "") -> Calibration:
    """A Calibration from the N-camera layout (``camera_count``, ``*_i`` keys; see :func:`_n_camera_entries`)."""
    n = _integer(d["camera_count"], "camera_count")
    if not 1 <= n <= 1000:
        raise FileFormatError(f"camera_count: {n}: expected 1 to 1000 cameras")
    cameras: dict[str, CameraResult] = {}
    for i in range(n):
        name = F.text(d.get(f"camera_name_{i}", f"cam{i}"), f"camera_name_{i}")
        if name in cameras:
            raise FileFormatError(f"camera_name_{i}: {name!r} is also another camera's; camera names must differ")
        w = _integer(F.require(d, f"image_width_{i}", ""), f"image_width_{i}")
        h = _integer(F.require(d, f"image_height_{i}", ""), f"image_height_{i}")
        if w < 1 or h < 1:
            raise FileFormatError(f"image_width_{i}, image_height_{i}: must be positive, got {w}x{h}")
        fisheye = bool(_integer(d.get(f"fisheye_model_{i}", 0), f"fisheye_model_{i}"))
        model = _model(d, f"camera_matrix_{i}", f"distortion_coefficients_{i}", (w, h), fisheye)
        T = np.eye(4)
        if i > 0:
            R = cv_matrix(F.require(d, f"R_{i}", ""), f"R_{i}", (3, 3))
            t = cv_matrix(F.require(d, f"T_{i}", ""), f"T_{i}", (3, 1), (1, 3)).reshape(3)
            F.check_rotation(R, f"R_{i}", F.FOREIGN_ROTATION_TOL)
            T = invert_T(make_T(F.nearest_rotation(R), t))
        cameras[name] = CameraResult(model=model, T_rig_cam=T)
    rms = _cv_float(d["avg_reprojection_error"], "avg_reprojection_error") if "avg_reprojection_error" in d else None
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan") if rms is None else rms,
                            views=_integer(d.get("nr_of_frames", 0), "nr_of_frames"), points=0),
        extra={"imported_from": {"format": "opencv", "files": where}},
    )


def _image_size(d: dict[str, Any], image_size: tuple[int, int] | None) -> tuple[int, int]:
    if "image_width" in d or "image_height" in d:
        w = _integer(F.require(d, "image_width", ""), "image_width")
        h = _integer(F.require(d, "image_height", ""), "image_height")
        if w < 1 or h < 1:
            raise FileFormatError(f"image_width, image_height: must be positive, got {w}x{h}")
        if image_size is not None and tuple(image_size) != (w, h):
            raise FileFormatError(f"image_width, image_height: {w}x{h} in the file, {image_size} given")
        return w, h
    if image_size is None:
        raise FileFormatError("image_width: missing; give the image size (--image-size W H) for this file")
    return int(image_size[0]), int(image_size[1])


def _model(d: dict[str, Any], kkey: str, dkey: str, size: tuple[int, int], fisheye: bool) -> CameraModel:
    K = cv_matrix(F.require(d, kkey, ""), kkey, (3, 3))
    D = cv_matrix(F.require(d, dkey, ""), dkey).reshape(-1) if dkey in d else np.zeros(0)
    try:
        if fisheye:
            return KannalaBrandt.from_opencv(size, K, D)
        return PinholeOpenCV.from_opencv(size, K, D)
    except ModelInputError as e:
        raise FileFormatError(f"{kkey}, {dkey}: {e}") from None


def cv_matrix(v: Any, path: str, *shapes: tuple[int, int]) -> np.ndarray:
    """An OpenCV matrix node (rows, cols, dt, data) as float64; one of ``shapes`` when given.

    A one-row or one-column matrix is accepted either way round when ``shapes`` has none.
    """
    v = F.mapping(v, path)
    rows = _integer(F.require(v, "rows", path), F.join(path, "rows"))
    cols = _integer(F.require(v, "cols", path), F.join(path, "cols"))
    dt = v.get("dt", "d")
    if dt not in ("d", "f", "i", "u", "s", "w", "c"):
        raise FileFormatError(f"{F.join(path, 'dt')}: {dt!r} is not a single-channel OpenCV type (d, f, i, ...)")
    data = F.require(v, "data", path)
    if not isinstance(data, list):
        raise FileFormatError(f"{F.join(path, 'data')}: expected a list of numbers, got {F.describe(data)}")
    if len(data) != rows * cols:
        raise FileFormatError(f"{F.join(path, 'data')}: {rows}x{cols} needs {rows * cols} numbers, got {len(data)}")
    if shapes and (rows, cols) not in shapes:
        want = " or ".join(f"{r}x{c}" for r, c in shapes)
        raise FileFormatError(f"{path}: expected {want}, got {rows}x{cols}")
    values = [_cv_float(x, f"{F.join(path, 'data')}[{i}]") for i, x in enumerate(data)]
    return np.array(values, dtype=float).reshape(rows, cols)


def _cv_float(v: Any, path: str) -> float:
    """A finite number as OpenCV spells it (``1e+17`` and ``.Nan`` are text to YAML 1.1)."""
    if isinstance(v, str):
        s = v.strip()
        if _CV_NUMBER.match(s):
            v = float(s)
        elif s.lower() in _CV_SPECIAL:
            v = _CV_SPECIAL[s.lower()]
    return F.number(v, path)


def _integer(v: Any, path: str) -> int:
    return F.integer(_cv_float(v, path) if isinstance(v, str) else v, path)
