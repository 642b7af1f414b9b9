"""VINS-Fusion cameras: camodocal camera YAML per camera, and the config that names them with ``body_T_camN``.

One camodocal file per camera (the layout of camodocal's ``writeToYamlFile``, as in VINS-Fusion's
``config/euroc/cam0_pinhole.yaml`` and ``cam0_mei.yaml``)::

    %YAML:1.0
    ---
    model_type: PINHOLE                    # | KANNALA_BRANDT | MEI
    camera_name: left
    image_width: 752
    image_height: 480
    mirror_parameters: {xi}                                 # MEI only
    distortion_parameters: {k1, k2, p1, p2}                 # PINHOLE, MEI
    projection_parameters: {fx, fy, cx, cy}                 # PINHOLE
    projection_parameters: {k2, k3, k4, k5, mu, mv, u0, v0} # KANNALA_BRANDT
    projection_parameters: {gamma1, gamma2, u0, v0}         # MEI

PINHOLE is OpenCV's k1 k2 p1 p2; KANNALA_BRANDT is rigcal's kannala-brandt with camodocal's
names shifted by one (its k2..k5 are k1..k4, mu mv u0 v0 are fx fy cx cy); MEI is rigcal's
omnidir without skew (ξ, k1 k2 p1 p2, gamma1 gamma2 = fx fy, u0 v0 = cx cy). Pixel convention
and camera frame are OpenCV's, as rigcal's.

The config (the keys VINS-Fusion's ``parameters.cpp`` reads for cameras, as in
``config/euroc/euroc_stereo_config.yaml``): ``imu: 0``, ``num_of_cam`` (1 or 2), ``cam0_calib``
/ ``cam1_calib`` (the camera files, relative to the config), ``image_width``/``image_height``,
and ``body_T_cam0`` / ``body_T_cam1`` (4x4, camera points into the body frame). Without an IMU
the body frame is the rig frame, so ``body_T_camN`` is ``T_rig_cam`` (cam0 the identity). The
other keys VINS-Fusion needs (topics, feature tracker and solver settings) are not calibration
and are not written: take them from one of VINS-Fusion's example configs.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.omnidir import Omnidir
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_folder
from .names import safe_file_names
from .opencv_yaml import cv_matrix, matrix_lines, parse_opencv_text
from .yamlsafe import finite_yaml_number, read_text

KINDS: tuple[Kind, ...] = (Kind("PINHOLE", OPENCV_TERMS[:4]), Kind("KANNALA_BRANDT", fisheye=True))
MEI = Kind("MEI")
CONFIG_NAME = "vins_config.yaml"


# --- writing ------------------------------------------------------------------------------
def hold_vins(camera: str, model: CameraModel, approximate: bool) -> Held:
    """How camodocal stores ``model``: MEI for an omnidir camera without skew, else PINHOLE or KANNALA_BRANDT."""
    if isinstance(model, Omnidir) and model.params_dict().get("s", 0.0) == 0.0:
        values = model.params_dict()
        values.pop("s", None)
        return Held(camera, Omnidir.from_values(model.image_size, values, skew=False), MEI)
    return hold(camera, model, KINDS, "VINS-Fusion (camodocal)", approximate)


def camodocal_text(h: Held) -> str:
    """One camera's camodocal YAML text, keys in camodocal's order."""
    m = h.model
    v = m.params_dict()
    w, hh = m.image_size
    out = ["%YAML:1.0", "---", f"model_type: {h.kind.name}", f"camera_name: {json.dumps(h.camera)}",
           f"image_width: {int(w)}", f"image_height: {int(hh)}"]

    def block(name: str, pairs: Sequence[tuple[str, float]]) -> None:
        out.append(f"{name}:")
        out.extend(f"   {k}: {_number(x)}" for k, x in pairs)

    if h.kind is MEI:
        block("mirror_parameters", [("xi", v["xi"])])
        block("distortion_parameters", [(k, v[k]) for k in ("k1", "k2", "p1", "p2")])
        block("projection_parameters", [("gamma1", v["fx"]), ("gamma2", v["fy"]), ("u0", v["cx"]), ("v0", v["cy"])])
    elif h.kind.fisheye:
        block("projection_parameters", [("k2", v["k1"]), ("k3", v["k2"]), ("k4", v["k3"]), ("k5", v["k4"]),
                                        ("mu", v["fx"]), ("mv", v["fy"]), ("u0", v["cx"]), ("v0", v["cy"])])
    else:
        block("distortion_parameters", [(k, v.get(k, 0.0)) for k in ("k1", "k2", "p1", "p2")])
        block("projection_parameters", [(k, v[k]) for k in ("fx", "fy", "cx", "cy")])
    return "\n".join(out) + "\n"


def vins_texts(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[dict[str, str], ExportReport]:
    """File name -> text: one camodocal file per camera (``<camera>.yaml``) and :data:`CONFIG_NAME`."""
    names = select_cameras(cal, cameras, "VINS-Fusion (one or two cameras)", most=2)
    report = ExportReport("vins")
    held = [hold_vins(n, cal.cameras[n].model, approximate) for n in names]
    report.held.extend(held)
    if len({h.model.image_size for h in held}) > 1:
        raise FileFormatError(
            f"VINS-Fusion has one image size (image_width, image_height); {names[0]} and {names[1]} differ; "
            "export them one by one with --camera"
        )
    files = safe_file_names(names)
    if any(f"{files[n]}.yaml" == CONFIG_NAME for n in names):
        raise FileFormatError(f"camera name {CONFIG_NAME[:-5]!r} is the config's file name; rename the camera")
    texts = {f"{files[h.camera]}.yaml": camodocal_text(h) for h in held}
    T = relative_to_first(cal, names)
    w, hh = held[0].model.image_size
    cfg = ["%YAML:1.0", "", "# Camera calibration written by rigcal: the camera keys of a VINS-Fusion config.",
           "# Add the topics, feature tracker and solver keys of a VINS-Fusion example config.",
           "imu: 0", f"num_of_cam: {len(names)}", ""]
    cfg += [f'cam{i}_calib: "{files[n]}.yaml"' for i, n in enumerate(names)]
    cfg += [f"image_width: {int(w)}", f"image_height: {int(hh)}", ""]
    for i, n in enumerate(names):
        cfg += _matrix(f"body_T_cam{i}", T[n]) + [""]
    texts[CONFIG_NAME] = "\n".join(cfg)
    return texts, report


def write_vins(
    cal: Calibration, out: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write the folder ``out``: ``<camera>.yaml`` per camera and :data:`CONFIG_NAME`, all or nothing."""
    texts, report = vins_texts(cal, cameras, approximate)
    return write_export_folder(report, out, texts, "the VINS-Fusion export")


def _matrix(name: str, M: np.ndarray) -> list[str]:
    """A 4x4 matrix in the layout of VINS-Fusion's example configs."""
    return matrix_lines(name, M, _number, wrap=" " * 11, pad="")


def _number(v: float) -> str:
    return finite_yaml_number(v, "VINS-Fusion")


# --- reading ------------------------------------------------------------------------------
def looks_like_vins(d: Any) -> bool:
    """True for a camodocal camera file or a VINS-Fusion config (parsed mappings)."""
    return isinstance(d, dict) and ("model_type" in d and "projection_parameters" in d or "cam0_calib" in d)


def read_vins(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> Calibration:
    """Read a VINS-Fusion config (its camera files and ``body_T_camN``) or one or two camodocal files.

    Camera files named by a config are read from the config's folder only (a name with a folder
    part is refused). Without a config the cameras have no poses (identity).
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    parsed = [(Path(p), parse_opencv_text(read_text(p), str(p))) for p in paths]
    configs = [(p, d) for p, d in parsed if "cam0_calib" in d]
    if configs:
        if len(parsed) != 1:
            raise FileFormatError(f"{configs[0][0]}: give the VINS-Fusion config alone; it names its camera files")
        return _from_config(*configs[0])
    cameras: dict[str, CameraResult] = {}
    for p, d in parsed:
        name, model = _camera(d, str(p))
        if name in cameras:
            name = f"{name}_{len(cameras)}"
        cameras[name] = CameraResult(model=model)
    return _calibration(cameras, [p for p, _ in parsed])


def _from_config(path: Path, d: dict[str, Any]) -> Calibration:
    n = F.integer(F.require(d, "num_of_cam", str(path)), "num_of_cam")
    if n not in (1, 2):
        raise FileFormatError(f"{path}: num_of_cam: {n}; VINS-Fusion takes 1 or 2 cameras")
    cameras: dict[str, CameraResult] = {}
    files = [path]
    for i in range(n):
        ref = F.text(F.require(d, f"cam{i}_calib", str(path)), f"cam{i}_calib")
        if Path(ref).name != ref or ref in ("", ".", ".."):
            raise FileFormatError(f"{path}: cam{i}_calib: {ref!r}: rigcal reads camera files beside the config only")
        cam_path = path.parent / ref
        name, model = _camera(parse_opencv_text(read_text(cam_path), str(cam_path)), str(cam_path))
        if name in cameras:
            name = f"{name}_{i}"
        key = f"body_T_cam{i}"
        T = np.eye(4)
        if key in d:
            try:
                T = F.foreign_rigid_transform(cv_matrix(d[key], key, (4, 4)).tolist(), key)
            except FileFormatError as e:
                raise FileFormatError(f"{path}: {e}") from None
        cameras[name] = CameraResult(model=model, T_rig_cam=T)
        files.append(cam_path)
    T0 = next(iter(cameras.values())).T_rig_cam
    if not np.array_equal(T0, np.eye(4)):  # body frame is an IMU: the rig frame is cam0
        inv0 = np.linalg.inv(T0)
        for c in cameras.values():
            c.T_rig_cam = inv0 @ c.T_rig_cam
        next(iter(cameras.values())).T_rig_cam = np.eye(4)
    return _calibration(cameras, files)


def _calibration(cameras: dict[str, CameraResult], files: Sequence[Path]) -> Calibration:
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan"), views=0, points=0),
        extra={"imported_from": {"format": "vins", "files": ", ".join(p.name for p in files)}},
    )


def _camera(d: dict[str, Any], where: str) -> tuple[str, CameraModel]:
    """(camera_name, model) of one camodocal camera mapping."""
    try:
        kind = F.text(F.require(d, "model_type", ""), "model_type")
        name = d.get("camera_name", "camera")
        name = F.text(str(name) if isinstance(name, int | float) and not isinstance(name, bool) else name,
                      "camera_name")
        size = (F.integer(F.require(d, "image_width", ""), "image_width", 1),
                F.integer(F.require(d, "image_height", ""), "image_height", 1))

        def group(key: str, names: Sequence[str]) -> list[float]:
            g = F.mapping(F.require(d, key, ""), key)
            return [F.number(F.require(g, n, key), F.join(key, n)) for n in names]

        try:
            if kind == "PINHOLE":
                dist = group("distortion_parameters", ("k1", "k2", "p1", "p2"))
                lin = group("projection_parameters", ("fx", "fy", "cx", "cy"))
                return name, PinholeOpenCV(size, np.array(lin + dist), OPENCV_TERMS[:4])
            if kind == "KANNALA_BRANDT":
                k2, k3, k4, k5, mu, mv, u0, v0 = group("projection_parameters",
                                                       ("k2", "k3", "k4", "k5", "mu", "mv", "u0", "v0"))
                return name, KannalaBrandt(size, np.array([mu, mv, u0, v0, k2, k3, k4, k5]))
            if kind == "MEI":
                (xi,) = group("mirror_parameters", ("xi",))
                k1, k2, p1, p2 = group("distortion_parameters", ("k1", "k2", "p1", "p2"))
                g1, g2, u0, v0 = group("projection_parameters", ("gamma1", "gamma2", "u0", "v0"))
                return name, Omnidir(size, np.array([xi, g1, g2, u0, v0, k1, k2, p1, p2]))
        except ModelInputError as e:
            raise FileFormatError(f"projection_parameters: {e}") from None
        raise FileFormatError(f"model_type: {kind!r}: rigcal reads PINHOLE, KANNALA_BRANDT and MEI cameras")
    except FileFormatError as e:
        raise FileFormatError(f"{where}: {e}") from None


__all__ = ["CONFIG_NAME", "KINDS", "camodocal_text", "looks_like_vins", "read_vins", "vins_texts", "write_vins"]
