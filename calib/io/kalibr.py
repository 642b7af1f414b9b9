"""Kalibr camchain YAML (``camchain.yaml``), as Kalibr writes it and its wiki documents it.

One entry per camera ``camN`` (keys in Kalibr's own, alphabetical order)::

    cam1:
      T_cn_cnm1:                          # cam0 points into cam1 coordinates (absent for cam0)
      - [r11, r12, r13, t1]
      - ...
      cam_overlaps: [0]
      camera_model: pinhole               # | omni
      distortion_coeffs: [k1, k2, r1, r2]
      distortion_model: radtan            # | equidistant | none
      intrinsics: [fu, fv, pu, pv]        # omni: [xi, fu, fv, pu, pv]
      resolution: [752, 480]
      rostopic: /cam1/image_raw

pinhole-radtan is OpenCV's k1 k2 p1 p2, pinhole-equidistant is cv2.fisheye's Kannala–Brandt
(k1..k4). The writer names each camera's topic ``/<camera>/image_raw`` and the reader takes the
camera's name back from such a topic, else uses the ``camN`` key. ``T_cam_imu`` and
``timeshift_cam_imu`` are kept in ``extra["kalibr"]`` and written back.

Kalibr's omni (unified, Mei) camera has no rigcal model: reading one needs ``approximate=True``,
which refits a rigcal model to it (:mod:`.refit`) with the projection of :class:`OmniRadtan`.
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
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV, distort, undistort
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_file
from .yamlsafe import dump_yaml, load_yaml, read_text

KINDS: tuple[Kind, ...] = (
    Kind("none", ()),
    Kind("radtan", OPENCV_TERMS[:4]),
    Kind("equidistant", fisheye=True),
)
#: What a rigcal calibration becomes when it reads a camera Kalibr holds and rigcal does not.
IMPORT_KINDS: tuple[Kind, ...] = (
    Kind("pinhole-opencv", OPENCV_TERMS[:5]),
    Kind("pinhole-opencv", OPENCV_TERMS[:8]),
    Kind("kannala-brandt", fisheye=True),
)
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
    held = [hold(n, cal.cameras[n].model, KINDS, "Kalibr", approximate) for n in names]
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


def _camera_entry(h: Held) -> dict[str, Any]:
    m = h.model
    lin = [m.param(n) for n in ("fx", "fy", "cx", "cy")]
    coeffs = [m.param(n) for n in m.distortion_names] if h.kind.fisheye else [m.param(t) for t in h.kind.terms]
    return {
        "camera_model": "pinhole",
        "distortion_coeffs": coeffs,
        "distortion_model": h.kind.name,
        "intrinsics": lin,
        "resolution": [int(m.image_size[0]), int(m.image_size[1])],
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
    """Read a Kalibr camchain; omni cameras need ``approximate`` (refit to a rigcal model)."""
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
    refits: dict[str, dict[str, float]] = {}
    T_prev = np.eye(4)
    for i, (k, name) in enumerate(zip(keys, names)):
        c = F.mapping(d[k], k)
        model, held = _camera(c, k, name, approximate)
        if held is not None and held.refit is not None:
            refits[name] = {"max_px": held.refit.max_px, "rms_px": held.refit.rms_px}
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
    if refits:
        extra_out["refit"] = refits
    return Calibration(
        method="import", cameras=cameras, residuals=Residuals(rms_px=float("nan"), views=0, points=0), extra=extra_out
    )


def _camera(c: dict[str, Any], path: str, name: str, approximate: bool) -> tuple[CameraModel, Held | None]:
    proj = F.text(F.require(c, "camera_model", path), F.join(path, "camera_model"))
    dist = F.text(F.require(c, "distortion_model", path), F.join(path, "distortion_model"))
    res = F.number_list(F.require(c, "resolution", path), F.join(path, "resolution"), 2)
    size = (
        F.integer(res[0], F.join(path, "resolution") + "[0]", 1),
        F.integer(res[1], F.join(path, "resolution") + "[1]", 1),
    )
    n_intr = {"pinhole": 4, "omni": 5}.get(proj)
    if n_intr is None:
        raise FileFormatError(f"{F.join(path, 'camera_model')}: {proj!r}: rigcal reads pinhole and omni cameras")
    intr = F.number_list(F.require(c, "intrinsics", path), F.join(path, "intrinsics"), n_intr)
    n_dist = {"radtan": 4, "equidistant": 4, "none": 0}.get(dist)
    if n_dist is None:
        raise FileFormatError(f"{F.join(path, 'distortion_model')}: {dist!r}: rigcal reads radtan, equidistant, none")
    coeffs = F.number_list(c.get("distortion_coeffs", []), F.join(path, "distortion_coeffs"), n_dist)
    where = F.join(path, "intrinsics")
    try:
        if proj == "omni":
            if dist == "equidistant":
                raise FileFormatError(f"{F.join(path, 'distortion_model')}: omni cameras take radtan or none")
            source = OmniRadtan(size, intr[0], intr[1:], coeffs or [0.0] * 4)
            held = hold(name, source, IMPORT_KINDS, "rigcal", approximate, source=source)  # type: ignore[arg-type]
            return held.model, held
        fu, fv, pu, pv = intr
        if dist == "equidistant":
            return KannalaBrandt(size, np.array([fu, fv, pu, pv, *coeffs])), None
        values = {"fx": fu, "fy": fv, "cx": pu, "cy": pv} | dict(zip(OPENCV_TERMS[:4], coeffs))
        return PinholeOpenCV.from_values(size, values, distortion=OPENCV_TERMS[:n_dist]), None
    except ModelInputError as e:
        raise FileFormatError(f"{where}: {e}") from None


class OmniRadtan:
    """Kalibr's omni camera (unified model of Mei & Rives) with radtan distortion, for refits.

    Projection: s = p / |p|, m = (s_x, s_y) / (s_z + ξ), m_d = radtan(m),
    q = (fu m_d,x + pu, fv m_d,y + pv). Unprojection inverts radtan by Newton's method and
    lifts m to the sphere: η = (ξ + √(1 + (1 − ξ²) r²)) / (1 + r²), d = (η m, η − ξ).
    """

    name = "kalibr omni-radtan"
    central = True

    def __init__(self, image_size: tuple[int, int], xi: float, fk: Sequence[float], radtan: Sequence[float]) -> None:
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.xi = float(xi)
        self.fu, self.fv, self.pu, self.pv = (float(v) for v in fk)
        self._c = np.zeros(len(OPENCV_TERMS))
        self._c[:4] = radtan

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        p = np.asarray(p_cam, dtype=float).reshape(-1, 3)
        s = p / np.linalg.norm(p, axis=1, keepdims=True)
        with np.errstate(divide="ignore", invalid="ignore"):
            den = s[:, 2] + self.xi
            m = s[:, :2] / np.where(den > 0, den, np.nan)[:, None]
        md = distort(m, self._c)
        return np.stack([self.fu * md[:, 0] + self.pu, self.fv * md[:, 1] + self.pv], axis=1)

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        md = np.stack([(q[:, 0] - self.pu) / self.fu, (q[:, 1] - self.pv) / self.fv], axis=1)
        m, _ = undistort(md, self._c)
        r2 = np.sum(m**2, axis=1)
        with np.errstate(invalid="ignore"):
            eta = (self.xi + np.sqrt(1.0 + (1.0 - self.xi**2) * r2)) / (1.0 + r2)
        d = np.concatenate([eta[:, None] * m, (eta - self.xi)[:, None]], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.zeros_like(d), d
