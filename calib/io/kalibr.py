"""Kalibr camchain YAML (``camchain.yaml``), as Kalibr writes it and its wiki documents it.

One entry per camera ``camN`` (keys in Kalibr's own, alphabetical order)::

    cam1:
      T_cn_cnm1:                          # cam0 points into cam1 coordinates (absent for cam0)
      - [r11, r12, r13, t1]
      - ...
      cam_overlaps: [0]
      camera_model: pinhole               # | omni | ds | eucm
      distortion_coeffs: [k1, k2, r1, r2]
      distortion_model: radtan            # | equidistant | none
      intrinsics: [fu, fv, pu, pv]        # omni: [xi, fu, fv, pu, pv]; ds: [xi, alpha, fu, fv, pu, pv];
                                          # eucm: [alpha, beta, fu, fv, pu, pv]
      resolution: [752, 480]
      rostopic: /cam1/image_raw

The camera models (Kalibr wiki, "Supported models") and the rigcal model each one is, exactly:

* pinhole-radtan: OpenCV's k1 k2 p1 p2 (``pinhole-opencv``); pinhole-equidistant: cv2.fisheye's
  Kannala–Brandt k1..k4 (``kannala-brandt``); pinhole-none: a pinhole without distortion;
* omni-radtan (and omni-none): Mei's unified model with radtan on its plane, which is
  ``omnidir`` without skew (intrinsics ξ fu fv pu pv = ξ fx fy cx cy, coefficients k1 k2 p1 p2);
* ds-none: the double sphere model of Usenko et al. 2018 (``double-sphere``: ξ α fx fy cx cy);
* eucm-none: the extended unified model (``eucm``: α β fx fy cx cy).

Kalibr's pixel origin is the centre of the top-left pixel, as rigcal's: values are copied.
The writer names each camera's topic ``/<camera>/image_raw`` and the reader takes the
camera's name back from such a topic, else uses the ``camN`` key. ``T_cam_imu`` and
``timeshift_cam_imu`` are kept in ``extra["kalibr"]`` and written back.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..geometry import invert_T
from ..models.base import CameraModel
from ..models.double_sphere import DoubleSphere
from ..models.eucm import EUCM
from ..models.kannala_brandt import KannalaBrandt
from ..models.omnidir import Omnidir
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_file
from .yamlsafe import dump_yaml, load_yaml, read_text

KINDS: tuple[Kind, ...] = (
    Kind("none", ()),
    Kind("radtan", OPENCV_TERMS[:4]),
    Kind("equidistant", fisheye=True),
)
#: The wide-angle models, each held exactly by one Kalibr camera: (camera_model, distortion_model).
OMNI = Kind("omni-radtan")
DS = Kind("ds-none")
EUCM_KIND = Kind("eucm-none")
#: Kalibr's intrinsics vector of each wide-angle camera model, in rigcal's parameter names.
_INTRINSICS: dict[str, tuple[str, ...]] = {
    "omni": ("xi", "fx", "fy", "cx", "cy"),
    "ds": ("xi", "alpha", "fx", "fy", "cx", "cy"),
    "eucm": ("alpha", "beta", "fx", "fy", "cx", "cy"),
}
_CAM_KEY = re.compile(r"\Acam(\d+)\Z")
_TOPIC = re.compile(r"\A/([A-Za-z0-9_.\-]+)/image_raw\Z")
_KEPT = ("T_cam_imu", "timeshift_cam_imu")


# --- writing ------------------------------------------------------------------------------
def kalibr_text(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[str, ExportReport]:
    """The camchain YAML text of the chosen cameras (default: all, in order) and the report."""
    names = select_cameras(cal, cameras, "Kalibr camchain")
    report = ExportReport("kalibr")
    held = [hold_kalibr(n, cal.cameras[n].model, approximate) for n in names]
    report.held.extend(held)
    T_first = relative_to_first(cal, names)
    overlaps = _overlaps(cal, names)
    kept = cal.extra.get("kalibr", {}) if isinstance(cal.extra.get("kalibr"), dict) else {}
    chain: dict[str, Any] = {}
    for i, h in enumerate(held):
        entry: dict[str, Any] = {}
        if i > 0:
            T = invert_T(T_first[names[i]]) @ T_first[names[i - 1]]
            entry["T_cn_cnm1"] = [[float(x) for x in row] for row in T]
        for k in _KEPT:
            if k in kept.get(h.camera, {}):
                entry[k] = kept[h.camera][k]
        entry["cam_overlaps"] = overlaps[h.camera]
        entry.update(_camera_entry(h))
        entry["rostopic"] = f"/{h.camera}/image_raw" if _TOPIC.match(f"/{h.camera}/image_raw") else f"/cam{i}/image_raw"
        chain[f"cam{i}"] = dict(sorted(entry.items(), key=lambda kv: kv[0] != "T_cn_cnm1"))
    return dump_yaml(chain), report


def hold_kalibr(camera: str, model: CameraModel, approximate: bool) -> Held:
    """How a camchain stores ``model``: omni-radtan for an omnidir camera without skew, ds-none for
    a double sphere, eucm-none for an EUCM camera (all exact), else a pinhole kind (:data:`KINDS`)."""
    if isinstance(model, Omnidir) and model.params_dict().get("s", 0.0) == 0.0:
        values = model.params_dict()
        values.pop("s", None)
        return Held(camera, Omnidir.from_values(model.image_size, values, skew=False), OMNI)
    if isinstance(model, DoubleSphere):
        return Held(camera, model, DS)
    if isinstance(model, EUCM):
        return Held(camera, model, EUCM_KIND)
    return hold(camera, model, KINDS, "Kalibr", approximate)


def _camera_entry(h: Held) -> dict[str, Any]:
    m = h.model
    v = m.params_dict()
    size = [int(m.image_size[0]), int(m.image_size[1])]
    wide = {OMNI: "omni", DS: "ds", EUCM_KIND: "eucm"}.get(h.kind)
    if wide is not None:
        return {
            "camera_model": wide,
            "distortion_coeffs": [v[n] for n in ("k1", "k2", "p1", "p2")] if h.kind is OMNI else [],
            "distortion_model": "radtan" if h.kind is OMNI else "none",
            "intrinsics": [v[n] for n in _INTRINSICS[wide]],
            "resolution": size,
        }
    lin = [m.param(n) for n in ("fx", "fy", "cx", "cy")]
    coeffs = [m.param(n) for n in m.distortion_names] if h.kind.fisheye else [m.param(t) for t in h.kind.terms]
    return {
        "camera_model": "pinhole",
        "distortion_coeffs": coeffs,
        "distortion_model": h.kind.name,
        "intrinsics": lin,
        "resolution": size,
    }


def _overlaps(cal: Calibration, names: list[str]) -> dict[str, list[int]]:
    """Camera indices that saw the target in a common view; every other camera when no views."""
    idx = {n: i for i, n in enumerate(names)}
    if not cal.views:
        return {n: [j for j in range(len(names)) if j != idx[n]] for n in names}
    seen = {n: set() for n in names}
    for v in cal.views:
        cams = [c for c in names if v.points.get(c, 0) > 0]
        for a in cams:
            seen[a].update(idx[b] for b in cams if b != a)
    return {n: sorted(seen[n]) for n in names}


def write_kalibr(
    cal: Calibration, path: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write a Kalibr camchain YAML of ``cal``, atomically."""
    text, report = kalibr_text(cal, cameras, approximate)
    return write_export_file(report, path, text)


# --- reading ------------------------------------------------------------------------------
def looks_like_kalibr(d: Any) -> bool:
    return (
        isinstance(d, dict)
        and bool(d)
        and all(isinstance(k, str) and _CAM_KEY.match(k) for k in d)
        and all(isinstance(v, dict) and "camera_model" in v for v in d.values())
    )


def read_kalibr(path: str | os.PathLike[str], approximate: bool = False) -> Calibration:
    """Read a Kalibr camchain; every camera model it reads is a rigcal model exactly.

    ``approximate`` is taken for the signature every reader shares; no camera read here needs it.
    """
    d = load_yaml(read_text(path), str(path))
    try:
        return kalibr_from_dict(d, approximate, Path(path).name)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def kalibr_from_dict(d: Any, approximate: bool = False, where: str = "") -> Calibration:
    d = F.mapping(d, "")
    keys = sorted(d, key=lambda k: int(_CAM_KEY.match(k).group(1)) if _CAM_KEY.match(k) else -1)
    if not keys:
        raise FileFormatError("cam0: missing; a camchain has cam0, cam1, ...")
    for i, k in enumerate(keys):
        if k != f"cam{i}":
            raise FileFormatError(f"{k}: unexpected key; a camchain has cam0, cam1, ... in sequence")
    topics = [_TOPIC.match(str(F.mapping(d[k], k).get("rostopic", ""))) for k in keys]
    names = [t.group(1) if t else k for t, k in zip(topics, keys)]
    if len(set(names)) != len(names):
        names = list(keys)
    cameras: dict[str, CameraResult] = {}
    kept: dict[str, dict[str, Any]] = {}
    T_prev = np.eye(4)
    for i, (k, name) in enumerate(zip(keys, names)):
        c = F.mapping(d[k], k)
        model = _camera(c, k)
        if i == 0:
            T = np.eye(4)
        else:
            T_cn_cnm1 = F.foreign_rigid_transform(F.require(c, "T_cn_cnm1", k), F.join(k, "T_cn_cnm1"))
            T = T_prev @ invert_T(T_cn_cnm1)
        T_prev = T
        cameras[name] = CameraResult(model=model, T_rig_cam=T)
        extra = {key: c[key] for key in _KEPT if key in c}
        if "T_cam_imu" in extra:  # kept verbatim, not used: only its shape and numbers are checked
            F.matrix(extra["T_cam_imu"], 4, 4, F.join(k, "T_cam_imu"))
        if "timeshift_cam_imu" in extra:
            F.number(extra["timeshift_cam_imu"], F.join(k, "timeshift_cam_imu"))
        if extra:
            kept[name] = extra
    extra_out: dict[str, Any] = {"imported_from": {"format": "kalibr", "files": where}}
    if kept:
        extra_out["kalibr"] = kept
    return Calibration(
        method="import", cameras=cameras, residuals=Residuals(rms_px=float("nan"), views=0, points=0), extra=extra_out
    )


def _camera(c: dict[str, Any], path: str) -> CameraModel:
    proj = F.text(F.require(c, "camera_model", path), F.join(path, "camera_model"))
    dist = F.text(F.require(c, "distortion_model", path), F.join(path, "distortion_model"))
    res = F.number_list(F.require(c, "resolution", path), F.join(path, "resolution"), 2)
    size = (
        F.integer(res[0], F.join(path, "resolution") + "[0]", 1),
        F.integer(res[1], F.join(path, "resolution") + "[1]", 1),
    )
    n_intr = {"pinhole": 4, "omni": 5, "ds": 6, "eucm": 6}.get(proj)
    if n_intr is None:
        raise FileFormatError(
            f"{F.join(path, 'camera_model')}: {proj!r}: rigcal reads pinhole, omni, ds and eucm cameras"
        )
    takes = {"omni": ("radtan", "none"), "ds": ("none",), "eucm": ("none",)}.get(proj)
    if takes is not None and dist not in takes:
        raise FileFormatError(
            f"{F.join(path, 'distortion_model')}: {proj} cameras take {' or '.join(takes)}, not {dist}"
        )
    intr = F.number_list(F.require(c, "intrinsics", path), F.join(path, "intrinsics"), n_intr)
    n_dist = {"radtan": 4, "equidistant": 4, "none": 0}.get(dist)
    if n_dist is None:
        raise FileFormatError(f"{F.join(path, 'distortion_model')}: {dist!r}: rigcal reads radtan, equidistant, none")
    coeffs = F.number_list(c.get("distortion_coeffs", []), F.join(path, "distortion_coeffs"), n_dist)
    where = F.join(path, "intrinsics")
    try:
        if proj == "omni":
            values = dict(zip(_INTRINSICS["omni"], intr)) | dict(zip(("k1", "k2", "p1", "p2"), coeffs or [0.0] * 4))
            return Omnidir.from_values(size, values, skew=False)
        if proj in ("ds", "eucm"):
            cls = DoubleSphere if proj == "ds" else EUCM
            values = dict(zip(_INTRINSICS[proj], intr))
            return cls(size, np.array([values[n] for n in cls.NAMES]))
        fu, fv, pu, pv = intr
        if dist == "equidistant":
            return KannalaBrandt(size, np.array([fu, fv, pu, pv, *coeffs]))
        values = {"fx": fu, "fy": fv, "cx": pu, "cy": pv} | dict(zip(OPENCV_TERMS[:4], coeffs))
        return PinholeOpenCV.from_values(size, values, distortion=OPENCV_TERMS[:n_dist])
    except ModelInputError as e:
        raise FileFormatError(f"{where}: {e}") from None
