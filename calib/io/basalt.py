"""Basalt's calibration JSON (cereal's JSON archive of ``basalt::Calibration``), as in Basalt's
``data/euroc_ds_calib.json`` and ``data/t265_kb4_calib.json``::

    {"value0": {
        "T_imu_cam": [{"px": .., "py": .., "pz": .., "qx": .., "qy": .., "qz": .., "qw": ..}, ...],
        "intrinsics": [{"camera_type": "ds", "intrinsics": {"fx": .., "fy": .., "cx": .., "cy": ..,
                                                             "xi": .., "alpha": ..}}, ...],
        "resolution": [[752, 480], ...],
        "calib_accel_bias": [9 numbers], "calib_gyro_bias": [12 numbers], "imu_update_rate": 200.0,
        "accel_noise_std": [..], "gyro_noise_std": [..], "accel_bias_std": [..], "gyro_bias_std": [..],
        "cam_time_offset_ns": 0, "vignette": [...]}}

``T_imu_cam`` is each camera's pose in the IMU frame (camera points into IMU coordinates),
translation in metres and the rotation as a unit quaternion (x, y, z, w). The camera types and
the rigcal model each one is, exactly (Basalt's camera models, ``basalt-headers``):

* ``ds``: double sphere, fx fy cx cy xi alpha (``double-sphere``);
* ``eucm``: extended unified, fx fy cx cy alpha beta (``eucm``);
* ``kb4``: Kannala–Brandt, fx fy cx cy k1 k2 k3 k4 (``kannala-brandt``, as cv2.fisheye);
* ``pinhole``: fx fy cx cy without distortion (``pinhole-opencv`` without terms).

Basalt's pixel origin is the centre of the top-left pixel, as rigcal's: values are copied.

Basalt reads every key of ``value0``; the IMU keys are not camera calibration. A file read
here keeps them (and cam0's ``T_imu_cam``) in ``extra["basalt"]`` and writes them back; a
calibration without them gets the defaults of ``basalt::Calibration``'s constructor (zero
biases, 200 Hz, the EuRoC noise figures), which the export's notes say. Without an IMU the
IMU frame is the rig frame, so ``T_imu_cam`` is ``T_rig_cam``. Basalt has no camera names:
cameras are read back as cam0, cam1, ...
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..geometry import invert_T, make_T
from ..models.base import CameraModel
from ..models.double_sphere import DoubleSphere
from ..models.eucm import EUCM
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import PinholeOpenCV
from . import fields as F
from .convert import ExportReport, Held, Kind, hold, relative_to_first, select_cameras
from .export import write_export_file
from .yamlsafe import load_json, read_text

#: Basalt's camera types and their parameter names, in Basalt's order.
CAMERA_TYPES: dict[str, tuple[str, ...]] = {
    "ds": ("fx", "fy", "cx", "cy", "xi", "alpha"),
    "eucm": ("fx", "fy", "cx", "cy", "alpha", "beta"),
    "kb4": ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "k4"),
    "pinhole": ("fx", "fy", "cx", "cy"),
}
DS, EUCM_KIND, KB4, PINHOLE = Kind("ds"), Kind("eucm"), Kind("kb4", fisheye=True), Kind("pinhole", ())
#: The values of ``basalt::Calibration()`` for the keys that are not camera calibration.
IMU_DEFAULTS: dict[str, Any] = {
    "calib_accel_bias": [0.0] * 9,
    "calib_gyro_bias": [0.0] * 12,
    "imu_update_rate": 200.0,
    "accel_noise_std": [0.016] * 3,
    "gyro_noise_std": [0.000282] * 3,
    "accel_bias_std": [0.001] * 3,
    "gyro_bias_std": [0.0001] * 3,
    "cam_time_offset_ns": 0,
    "vignette": [],
}
_CAMERA_KEYS = ("T_imu_cam", "intrinsics", "resolution")
#: A quaternion further than this from unit length is refused (Sophus would refuse it too).
QUATERNION_TOL = 1e-6


# --- writing ------------------------------------------------------------------------------
def hold_basalt(camera: str, model: CameraModel, approximate: bool) -> Held:
    """How Basalt stores ``model``: ds, eucm exactly; kb4 or pinhole exactly or refitted."""
    if isinstance(model, DoubleSphere):
        return Held(camera, model, DS)
    if isinstance(model, EUCM):
        return Held(camera, model, EUCM_KIND)
    return hold(camera, model, (PINHOLE, KB4), "Basalt", approximate)


def basalt_text(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[str, ExportReport]:
    """The calibration JSON text of the chosen cameras (default: all, in order) and the report."""
    names = select_cameras(cal, cameras, "a Basalt calibration")
    report = ExportReport("basalt")
    held = [hold_basalt(n, cal.cameras[n].model, approximate) for n in names]
    report.held.extend(held)
    kept = cal.extra.get("basalt") if isinstance(cal.extra.get("basalt"), dict) else {}
    T_imu_first = np.asarray(kept.get("T_imu_cam0", np.eye(4)), dtype=float)
    T_first = relative_to_first(cal, names)
    value: dict[str, Any] = {
        "T_imu_cam": [_pose(T_imu_first @ T_first[n], n) for n in names],
        "intrinsics": [_intrinsics(h) for h in held],
        "resolution": [[int(h.model.image_size[0]), int(h.model.image_size[1])] for h in held],
    }
    imu = kept.get("imu") if isinstance(kept.get("imu"), dict) else {}
    missing = [k for k in IMU_DEFAULTS if k not in imu]
    value |= {k: imu.get(k, IMU_DEFAULTS[k]) for k in (*imu, *IMU_DEFAULTS) if k not in _CAMERA_KEYS}
    if missing:
        report.notes.append(
            "Basalt reads IMU keys that are not camera calibration; written with basalt::Calibration's defaults "
            f"({', '.join(missing)}): replace them with your IMU's before running Basalt's VIO"
        )
    if any(n != f"cam{i}" for i, n in enumerate(names)):
        report.notes.append(f"Basalt has no camera names: {', '.join(names)} are read back as cam0, cam1, ...")
    try:
        text = json.dumps({"value0": value}, indent=4, allow_nan=False)
    except ValueError:
        raise FileFormatError("a value is NaN or infinite; Basalt's JSON cannot hold it") from None
    return text + "\n", report


def _pose(T: np.ndarray, camera: str) -> dict[str, float]:
    q = Rotation.from_matrix(T[:3, :3]).as_quat()  # (x, y, z, w)
    if q[3] < 0:
        q = -q  # the same rotation; Basalt's own files have w >= 0
    t = T[:3, 3]
    return {"px": float(t[0]), "py": float(t[1]), "pz": float(t[2]),
            "qx": float(q[0]), "qy": float(q[1]), "qz": float(q[2]), "qw": float(q[3])}


def _intrinsics(h: Held) -> dict[str, Any]:
    v = h.model.params_dict()
    return {"camera_type": h.kind.name, "intrinsics": {n: float(v[n]) for n in CAMERA_TYPES[h.kind.name]}}


def write_basalt(
    cal: Calibration, path: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write a Basalt calibration JSON of ``cal``, atomically."""
    text, report = basalt_text(cal, cameras, approximate)
    return write_export_file(report, path, text)


# --- reading ------------------------------------------------------------------------------
def looks_like_basalt(d: Any) -> bool:
    """True for a parsed Basalt calibration: ``value0`` holding ``intrinsics`` and ``T_imu_cam``."""
    return (isinstance(d, dict) and isinstance(d.get("value0"), dict)
            and "intrinsics" in d["value0"] and "T_imu_cam" in d["value0"])


def read_basalt(path: str | os.PathLike[str]) -> Calibration:
    """Read a Basalt calibration JSON; cam0 is the rig frame."""
    d = load_json(read_text(path), str(path))
    try:
        return _calibration(d, os.path.basename(path))
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def _calibration(d: Any, name: str) -> Calibration:
    value = F.mapping(F.require(F.mapping(d, ""), "value0", ""), "value0")
    poses = F.require(value, "T_imu_cam", "value0")
    intr = F.require(value, "intrinsics", "value0")
    res = F.require(value, "resolution", "value0")
    for key, v in (("T_imu_cam", poses), ("intrinsics", intr), ("resolution", res)):
        if not isinstance(v, list) or not v:
            raise FileFormatError(f"value0.{key}: expected a list with one entry per camera, got {F.describe(v)}")
    if not len(poses) == len(intr) == len(res):
        raise FileFormatError(
            f"value0: T_imu_cam, intrinsics and resolution differ in length ({len(poses)}, {len(intr)}, {len(res)}); "
            "they have one entry per camera"
        )
    T_imu = [_read_pose(p, f"value0.T_imu_cam[{i}]") for i, p in enumerate(poses)]
    inv0 = invert_T(T_imu[0])
    cameras: dict[str, CameraResult] = {}
    for i, (c, r) in enumerate(zip(intr, res)):
        model = _read_camera(c, r, i)
        T = np.eye(4) if i == 0 else inv0 @ T_imu[i]
        cameras[f"cam{i}"] = CameraResult(model=model, T_rig_cam=T)
    imu = {k: v for k, v in value.items() if k not in _CAMERA_KEYS}
    kept = {"T_imu_cam0": T_imu[0].tolist(), "imu": imu}
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan"), views=0, points=0),
        extra={"imported_from": {"format": "basalt", "files": name}, "basalt": kept},
    )


def _read_pose(p: Any, path: str) -> np.ndarray:
    p = F.mapping(p, path)
    t = [F.number(F.require(p, k, path), F.join(path, k)) for k in ("px", "py", "pz")]
    q = np.array([F.number(F.require(p, k, path), F.join(path, k)) for k in ("qx", "qy", "qz", "qw")])
    norm = float(np.linalg.norm(q))
    if abs(norm - 1.0) > QUATERNION_TOL:
        raise FileFormatError(f"{path}: the quaternion (qx, qy, qz, qw) has length {norm:.9g}, not 1")
    return make_T(Rotation.from_quat(q).as_matrix(), np.array(t))


def _read_camera(c: Any, r: Any, i: int) -> CameraModel:
    path = f"value0.intrinsics[{i}]"
    c = F.mapping(c, path)
    kind = F.text(F.require(c, "camera_type", path), F.join(path, "camera_type"))
    if kind not in CAMERA_TYPES:
        raise FileFormatError(
            f"{F.join(path, 'camera_type')}: {kind!r}: rigcal reads Basalt's {', '.join(CAMERA_TYPES)} cameras"
        )
    where = F.join(path, "intrinsics")
    g = F.mapping(F.require(c, "intrinsics", path), where)
    v = {n: F.number(F.require(g, n, where), F.join(where, n)) for n in CAMERA_TYPES[kind]}
    rp = f"value0.resolution[{i}]"
    wh = F.number_list(r, rp, 2)
    size = (F.integer(wh[0], rp + "[0]", 1), F.integer(wh[1], rp + "[1]", 1))
    try:
        if kind == "ds":
            return DoubleSphere(size, np.array([v[n] for n in DoubleSphere.NAMES]))
        if kind == "eucm":
            return EUCM(size, np.array([v[n] for n in EUCM.NAMES]))
        if kind == "kb4":
            return KannalaBrandt(size, np.array([v[n] for n in CAMERA_TYPES["kb4"]]))
        return PinholeOpenCV.from_values(size, v, distortion=())
    except ModelInputError as e:
        raise FileFormatError(f"{where}: {e}") from None


__all__ = ["CAMERA_TYPES", "IMU_DEFAULTS", "basalt_text", "hold_basalt", "looks_like_basalt", "read_basalt",
           "write_basalt"]
