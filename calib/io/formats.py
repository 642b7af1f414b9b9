"""One entry point for every calibration file format: detect, read, write.

Formats: ``rigcal`` (calibration.yaml), ``json``, ``opencv`` (FileStorage YAML), ``ros``
(camera_info per camera), ``kalibr`` (camchain), ``colmap`` (cameras.txt / cameras.bin),
``mrcal`` (.cameramodel per camera), ``orbslam3`` (ORB-SLAM3 1.0 settings), ``vins`` (VINS-Fusion:
camodocal file per camera and a config with body_T_camN, in a folder), ``opencv-omnidir``
(cv2.omnidir's K, D, xi as OpenCV's omni_calibration sample saves them), ``basalt`` (Basalt's
calibration JSON).
Reading returns a Calibration; writing returns an :class:`ExportReport` (files written,
which cameras were refitted and by how much).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

from ..calibration import Calibration
from ..errors import FileFormatError, InputError
from .basalt import looks_like_basalt, read_basalt, write_basalt
from .calibration_yaml import read_calibration, write_calibration
from .colmap import looks_like_colmap_binary, looks_like_colmap_text, read_colmap, write_colmap
from .convert import ExportReport, select_cameras
from .json_format import looks_like_json, read_json, write_json
from .kalibr import looks_like_kalibr, read_kalibr, write_kalibr
from .mrcal_model import looks_like_mrcal, read_mrcal, write_mrcal
from .opencv_omnidir import looks_like_opencv_omnidir, read_opencv_omnidir, write_opencv_omnidir
from .opencv_xml import looks_like_opencv_xml, parse_opencv_xml
from .opencv_yaml import looks_like_opencv, parse_opencv_text, read_opencv, write_opencv
from .orbslam3 import looks_like_orbslam3, read_orbslam3, write_orbslam3
from .ros_camera_info import looks_like_ros, read_ros, write_ros
from .vins import looks_like_vins, read_vins, write_vins
from .yamlsafe import load_json, load_yaml, read_text

FORMATS: tuple[str, ...] = ("rigcal", "json", "opencv", "ros", "kalibr", "colmap", "mrcal", "orbslam3", "vins",
                            "opencv-omnidir", "basalt")
_SUFFIX = {"rigcal": ".yaml", "json": ".json", "opencv": ".yml", "ros": ".yaml", "kalibr": ".yaml", "colmap": ".txt",
           "mrcal": ".cameramodel", "orbslam3": ".yaml", "vins": "", "opencv-omnidir": ".yml", "basalt": ".json"}
#: Formats that write one file per camera: several cameras go to a folder.
PER_CAMERA: tuple[str, ...] = ("ros", "mrcal")
#: Formats whose export is always a folder.
FOLDER_FORMATS: tuple[str, ...] = ("vins",)


#: Readers of the formats that are one file, and of those that may be several.
_ONE_FILE_READERS: dict[str, Callable[..., Calibration]] = {
    "rigcal": read_calibration, "json": read_json, "colmap": read_colmap, "orbslam3": read_orbslam3,
    "opencv-omnidir": read_opencv_omnidir, "basalt": read_basalt,
}
_FILES_READERS: dict[str, Callable[..., Calibration]] = {"ros": read_ros, "mrcal": read_mrcal, "vins": read_vins}
#: Writers of the foreign formats: (calibration, out, cameras, approximate) -> report.
_WRITERS: dict[str, Callable[..., ExportReport]] = {
    "opencv": write_opencv, "ros": write_ros, "kalibr": write_kalibr, "colmap": write_colmap,
    "mrcal": write_mrcal, "orbslam3": write_orbslam3, "vins": write_vins,
    "opencv-omnidir": write_opencv_omnidir, "basalt": write_basalt,
}


def writes_folder(fmt: str, n_cameras: int) -> bool:
    """True when an export of ``n_cameras`` in ``fmt`` is a folder rather than one file."""
    return fmt in FOLDER_FORMATS or (fmt in PER_CAMERA and n_cameras > 1)

Paths = str | os.PathLike[str] | Sequence[str | os.PathLike[str]]


#: The files of an export folder that are calibration files (a ROS pair, mrcal cameras, VINS-Fusion).
_FOLDER_SUFFIXES: tuple[str, ...] = (".yaml", ".yml", ".cameramodel")


def _paths(paths: Paths) -> list[Path]:
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    out = [Path(p) for p in paths]
    if not out:
        raise InputError("no input file given")
    if len(out) == 1 and out[0].is_dir():
        return _folder_files(out[0])
    return out


def _folder_files(folder: Path) -> list[Path]:
    """The calibration files of an export folder (what ``--format ros``, ``mrcal`` or ``vins`` wrote):
    a VINS-Fusion config alone (it names its camera files), else every camera file, sorted."""
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in _FOLDER_SUFFIXES
                   and not p.name.startswith("."))
    configs = [p for p in files if p.name == "vins_config.yaml"]
    if configs:
        return configs
    if not files:
        raise InputError(f"{folder}: a folder without calibration files ({', '.join(_FOLDER_SUFFIXES)}); "
                         "give the calibration file, or the folder an export wrote")
    return files


def detect_format(path: str | os.PathLike[str]) -> str:
    """The format of a calibration file, from its content (not its name)."""
    if _is_colmap_binary(path):
        return "colmap"
    text = read_text(path)
    if looks_like_colmap_text(text):
        return "colmap"
    if looks_like_mrcal(text):
        return "mrcal"
    if looks_like_opencv_xml(text):
        d = parse_opencv_xml(text, str(path))
        if looks_like_opencv_omnidir(d):
            return "opencv-omnidir"
        if "camera_matrix" in d or "M1" in d or "M2" in d or "camera_count" in d:
            return "opencv"
    if looks_like_json(text):
        try:
            parsed = load_json(text, str(path), allow_nan=True)
            return "basalt" if looks_like_basalt(parsed) else "json"
        except FileFormatError:
            pass  # a YAML flow mapping also starts with "{"
    # The structure decides; a YAML directive or OpenCV's matrix tag alone does not.
    d = parse_opencv_text(text, str(path)) if looks_like_opencv(text) else load_yaml(text, str(path))
    if isinstance(d, dict):
        if "schema_version" in d and "cameras" in d:
            return "rigcal"
        if looks_like_orbslam3(d):
            return "orbslam3"
        if looks_like_vins(d):
            return "vins"
        if looks_like_ros(d):
            return "ros"
        if looks_like_kalibr(d):
            return "kalibr"
        if looks_like_opencv_omnidir(d):
            return "opencv-omnidir"
        if "camera_matrix" in d or "M1" in d or "M2" in d or "camera_count" in d:
            return "opencv"
    raise FileFormatError(
        f"{path}: not a calibration file rigcal recognises ({', '.join(FORMATS)}); "
        "name its format with --from"
    )


def _is_colmap_binary(path: str | os.PathLike[str]) -> bool:
    """True for a COLMAP cameras.bin (checked on its bytes; a missing file is left to read_text)."""
    try:
        with open(path, "rb") as f:
            head = f.read(1024 * 1024 + 1)
    except OSError:
        return False
    return len(head) <= 1024 * 1024 and looks_like_colmap_binary(head)


def read_any(
    paths: Paths, fmt: str | None = None, approximate: bool = False, image_size: tuple[int, int] | None = None
) -> tuple[Calibration, str]:
    """Read a calibration in ``fmt`` (detected from the first file when None); (calibration, format)."""
    ps = _paths(paths)
    fmt = fmt or detect_format(ps[0])
    if fmt not in FORMATS:
        raise InputError(f"--from {fmt}: unknown format; known: {', '.join(FORMATS)}")
    if fmt in ("rigcal", "json", "kalibr", "colmap", "orbslam3", "opencv-omnidir", "basalt") and len(ps) != 1:
        raise InputError(f"{fmt} calibrations are one file; got {len(ps)}")
    if fmt in _ONE_FILE_READERS:
        return _ONE_FILE_READERS[fmt](ps[0]), fmt
    if fmt in _FILES_READERS:
        return _FILES_READERS[fmt](ps), fmt
    if fmt == "opencv":
        return read_opencv(ps, image_size), fmt
    return read_kalibr(ps[0], approximate), fmt


def write_any(
    cal: Calibration,
    fmt: str,
    out: str | os.PathLike[str],
    cameras: Sequence[str] | None = None,
    approximate: bool = False,
) -> ExportReport:
    """Write ``cal`` (or the chosen ``cameras``) in ``fmt`` to ``out``."""
    if fmt in _WRITERS:
        return _WRITERS[fmt](cal, out, cameras, approximate)
    if fmt in ("rigcal", "json"):
        if cameras:
            cal = subset(cal, select_cameras(cal, cameras, fmt))
        (write_calibration if fmt == "rigcal" else write_json)(cal, out)
        return ExportReport(fmt, written=[str(out)])
    raise InputError(f"--format {fmt}: unknown format; known: {', '.join(FORMATS)}")


def subset(cal: Calibration, names: Sequence[str]) -> Calibration:
    """The calibration restricted to ``names`` (views and outliers of the other cameras dropped)."""
    keep = set(names)
    views = []
    for v in cal.views:
        rms = {c: x for c, x in v.rms_px.items() if c in keep}
        pts = {c: x for c, x in v.points.items() if c in keep}
        if rms or pts:
            views.append(type(v)(name=v.name, T_rig_board=v.T_rig_board, rms_px=rms, points=pts))
    return Calibration(
        method=cal.method,
        cameras={n: cal.cameras[n] for n in names},
        residuals=cal.residuals,
        views=views,
        outliers=[o for o in cal.outliers if o.camera in keep],
        solve=cal.solve,
        extra=cal.extra,
    )


def default_output(source: str | os.PathLike[str], fmt: str, n_cameras: int) -> Path:
    """Where an export goes when no --out is given: beside the source, named by the format.

    A ROS stereo pair goes to a folder ``<stem>.ros/`` with one ``<camera>.yaml`` each, several
    mrcal cameras to ``<stem>.mrcal/`` with one ``<camera>.cameramodel`` each, VINS-Fusion always
    to ``<stem>.vins/``.
    """
    src = Path(source)
    stem = src.stem
    if writes_folder(fmt, n_cameras):
        return src.with_name(f"{stem}.{fmt}")
    suffix = _SUFFIX[fmt]
    if suffix == f".{fmt}" and src.with_name(stem + suffix) != src:
        return src.with_name(stem + suffix)  # calibration.json, not calibration.json.json
    return src.with_name(f"{stem}.{fmt}{suffix}")


__all__ = [
    "FORMATS",
    "default_output",
    "detect_format",
    "parse_opencv_text",
    "read_any",
    "select_cameras",
    "subset",
    "write_any",
]
