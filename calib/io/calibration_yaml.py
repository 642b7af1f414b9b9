"""rigcal's own ``calibration.yaml``: versioned, exact round trip, enough to solve again.

The top of the file keeps to the shape of DESIGN.md (``schema_version``, ``method``,
``cameras``, ``rig``, ``residuals``), so that scripts can rely on it; then ``views``,
``outliers``, ``solve`` and ``extra``::

    schema_version: 1
    method: stereo
    cameras:
      cam0:
        model: pinhole-opencv
        image_size: [640, 480]
        intrinsics: {fx: 535.9, fy: 535.9, cx: 342.3, cy: 235.6}
        distortion: {k1: -0.266, k2: -0.039, p1: 0.0018, p2: -0.0003, k3: 0.238}
        sigma: {fx: 0.41, ...}
        T_rig_cam: [[1.0, 0.0, 0.0, 0.0], ...]
        rms_px: 0.39
        options: {distortion: [k1, k2]}     # only when not the model's default
    rig: {baseline_m: 0.0998}              # two or more cameras
    residuals: {rms_px: 0.41, views: 13, points: 702, outliers: 0}
    views:
    - {name: '000', T_rig_board: [[...]], rms_px: {cam0: 0.3}, points: {cam0: 54}}
    outliers:
    - {view: '003', camera: cam1, corner_id: 17, residual_px: 4.2}
    solve:
      inputs: {method: bundle, options: {...}, detector: {method: auto, version: 0.1.0},
               target: {...}, input: /bench/session-7, views: ['0', '1', ...]}   # a SolveRecord
      ...
    extra: {...}

Floats are written with ``repr`` precision and read back bit for bit. Statistics that were
not determined (NaN in memory: ``rms_px``, ``sigma``, ``residual_px``) are written as
``null``; everything else must be finite. A numpy array inside ``solve`` or ``extra`` is
stored as ``{__ndarray__: dtype, shape: [...], data: [...]}`` and read back as an array.

``solve.inputs`` is the :class:`SolveRecord`: what the result was solved from (method and its
options, the detector, the target, the input and the views used), as mrcal's ``.cameramodel``
carries its ``optimization_inputs``; :func:`solve_record` reads it back, exactly.
"""

from __future__ import annotations

import inspect
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Outlier, Residuals, ViewResult
from ..errors import FileFormatError, ModelInputError
from ..models.base import CameraModel
from ..verdict import Verdict, VerdictCheck
from . import fields as F
from .atomic import atomic_write_text
from .models import find_model_class
from .yamlsafe import dump_yaml, load_yaml, read_text

SCHEMA_VERSION = 1

_TOP_KEYS = ("schema_version", "method", "verdict", "checks", "cameras", "rig", "residuals", "views", "outliers",
             "solve", "extra")
_CAMERA_KEYS = ("model", "image_size", "intrinsics", "distortion", "sigma", "T_rig_cam", "rms_px", "options")
_ARRAY_TAG = "__ndarray__"
_ARRAY_DTYPES = ("float64", "float32", "int64", "int32", "int16", "int8", "uint8", "uint16", "uint32", "bool")
#: Tolerance (metres) between ``rig.baseline_m`` and the baseline of the cameras' transforms.
_BASELINE_TOL_M = 1e-9


# --- what a result was solved from ------------------------------------------------------------
SOLVE_RECORD_KEY = "inputs"


@dataclass(frozen=True)
class SolveRecord:
    """What a calibration was solved from, enough to solve it again.

    ``method`` the calibration method (``rigcal calibrate --method``) and ``options`` its options
    as plain data; ``detector`` what found the points (``{method, version}``; None when the method
    matched the images itself); ``target`` the target's spec mapping (None: none used); ``input``
    the input reference (a session folder, an image folder or glob, a bag); ``views`` the names of
    the views used (a session's pose indices as text), in order.
    """

    method: str
    options: dict[str, Any] = field(default_factory=dict)
    detector: dict[str, Any] | None = None
    target: dict[str, Any] | None = None
    input: str = ""
    views: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "options": _plain(self.options, "solve.inputs.options"),
                "detector": _plain(self.detector, "solve.inputs.detector"),
                "target": _plain(self.target, "solve.inputs.target"), "input": self.input,
                "views": list(self.views)}

    @classmethod
    def from_dict(cls, d: Any, path: str = "solve.inputs") -> SolveRecord:
        """The record of ``solve.inputs``; FileFormatError naming the key when a field has the wrong type."""
        d = F.mapping(d, path)
        unknown = [k for k in d if k not in ("method", "options", "detector", "target", "input", "views")]
        if unknown:
            raise FileFormatError(f"{F.join(path, unknown[0])}: unknown key of the solve record")

        def optional_mapping(key: str) -> dict[str, Any] | None:
            v = d.get(key)
            return None if v is None else F.mapping(v, F.join(path, key))

        views = d.get("views") or []
        if not isinstance(views, list):
            raise FileFormatError(f"{F.join(path, 'views')}: expected a list of view names, got {F.describe(views)}")
        return cls(method=F.text(F.require(d, "method", path), F.join(path, "method")),
                   options=F.mapping(d.get("options") or {}, F.join(path, "options")),
                   detector=optional_mapping("detector"), target=optional_mapping("target"),
                   input=F.text(d.get("input", ""), F.join(path, "input")) if d.get("input") else "",
                   views=tuple(F.text(v, F.join(F.join(path, "views"), i)) for i, v in enumerate(views)))


def solve_record(cal: Calibration) -> SolveRecord | None:
    """The :class:`SolveRecord` of ``cal`` (``solve.inputs``), or None when the result has none."""
    raw = cal.solve.get(SOLVE_RECORD_KEY)
    return None if raw is None else SolveRecord.from_dict(raw)


def set_solve_record(cal: Calibration, record: SolveRecord) -> None:
    """Keep ``record`` in ``cal.solve`` (as plain data, as the file stores it)."""
    cal.solve[SOLVE_RECORD_KEY] = record.to_dict()


# --- writing ------------------------------------------------------------------------------
def write_calibration(cal: Calibration, path: str | os.PathLike[str]) -> None:
    """Write ``cal`` to ``path`` as calibration.yaml, atomically.

    The content is checked by reading it back before anything touches the disk, so that no
    file is written that :func:`read_calibration` would refuse.
    """
    d = calibration_to_dict(cal)
    calibration_from_dict(d)
    atomic_write_text(path, dump_yaml(d))


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The calibration.yaml content of ``cal`` as plain data (dicts, lists, floats, ints, text)."""
    d: dict[str, Any] = {"schema_version": SCHEMA_VERSION, "method": str(cal.method)}
    # the verdict first: it is what a person opening the file looks for
    if cal.verdict is not None:
        d["verdict"] = cal.verdict.to_dict()
    elif cal.checks:  # a method's own checks, not yet joined into a verdict
        d["checks"] = [c.to_dict() for c in cal.checks]
    d["cameras"] = {str(name): camera_to_dict(cr) for name, cr in cal.cameras.items()}
    if len(cal.cameras) >= 2:
        d["rig"] = {"baseline_m": cal.baseline_m}
    r = cal.residuals
    d["residuals"] = {
        "rms_px": _stat(r.rms_px),
        "views": int(r.views),
        "points": int(r.points),
        "outliers": int(r.outliers),
    }
    d["views"] = [
        {
            "name": str(v.name),
            "T_rig_board": _matrix_out(v.T_rig_board),
            "rms_px": {str(k): _stat(x) for k, x in v.rms_px.items()},
            "points": {str(k): int(x) for k, x in v.points.items()},
        }
        for v in cal.views
    ]
    d["outliers"] = [
        {
            "view": str(o.view),
            "camera": str(o.camera),
            "corner_id": int(o.corner_id),
            "residual_px": _stat(o.residual_px),
        }
        for o in cal.outliers
    ]
    d["solve"] = _plain(cal.solve, "solve")
    d["extra"] = _plain(cal.extra, "extra")
    return d


def camera_to_dict(cr: CameraResult) -> dict[str, Any]:
    """The ``cameras.<name>`` entry of one camera."""
    m = cr.model
    values = m.params_dict()
    d: dict[str, Any] = {
        "model": m.name,
        "image_size": [int(m.image_size[0]), int(m.image_size[1])],
        "intrinsics": {n: values[n] for n in m.intrinsic_names},
        "distortion": {n: values[n] for n in m.distortion_names},
        "sigma": {str(k): _stat(v) for k, v in cr.sigma.items()},
        "T_rig_cam": _matrix_out(cr.T_rig_cam),
        "rms_px": _stat(cr.rms_px),
    }
    options = non_default_options(m) if m.options_key == "options" else _plain(m.options(), m.options_key)
    if options:
        d[m.options_key] = options
    for key, values in m.equivalents().items():
        d[key] = {k: float(v) for k, v in values.items()}
    return d


def non_default_options(model: CameraModel) -> dict[str, Any]:
    """``model.options()`` without the entries equal to the defaults of the model's constructor."""
    options = _plain(model.options(), "options")
    try:
        sig = inspect.signature(type(model).__init__)
    except (TypeError, ValueError):
        return options
    out = {}
    for k, v in options.items():
        p = sig.parameters.get(k)
        if p is not None and p.default is not inspect.Parameter.empty and _plain(p.default, k) == v:
            continue
        out[k] = v
    return out


def _stat(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _matrix_out(T: np.ndarray) -> list[list[float]]:
    return [[float(x) for x in row] for row in np.asarray(T, dtype=float)]


def _plain(v: Any, path: str) -> Any:
    """Plain data for YAML/JSON: numpy scalars to Python, tuples to lists, arrays tagged."""
    if isinstance(v, np.ndarray):
        if v.dtype.name not in _ARRAY_DTYPES:
            raise FileFormatError(f"{path}: arrays of dtype {v.dtype} cannot be stored; use one of {_ARRAY_DTYPES}")
        return {_ARRAY_TAG: v.dtype.name, "shape": list(v.shape), "data": v.reshape(-1).tolist()}
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, dict):
        out = {}
        for k, x in v.items():
            if not isinstance(k, str):
                raise FileFormatError(f"{path}: keys must be text, got {k!r}")
            out[k] = _plain(x, F.join(path, k))
        return out
    if isinstance(v, list | tuple):
        return [_plain(x, F.join(path, i)) for i, x in enumerate(v)]
    if v is None or isinstance(v, bool | int | float | str):
        return v
    raise FileFormatError(f"{path}: cannot store a {type(v).__name__}; use numbers, text, lists, mappings or arrays")


# --- reading ------------------------------------------------------------------------------
def read_calibration(path: str | os.PathLike[str], strict: bool = True) -> Calibration:
    """Read a calibration.yaml written by :func:`write_calibration` (or by hand).

    ``strict=False`` ignores unknown top-level keys (e.g. the stage motions of ``truth.yaml``)
    instead of refusing them. Raises FileFormatError naming the file and the key path.
    """
    path = Path(path)
    data = load_yaml(read_text(path), str(path))
    try:
        return calibration_from_dict(data, strict=strict)
    except FileFormatError as e:
        raise FileFormatError(f"{path}: {e}") from None


def calibration_from_dict(d: Any, strict: bool = True) -> Calibration:
    """Build a Calibration from calibration.yaml content; FileFormatError names the key path."""
    d = F.mapping(d, "")
    version = F.integer(F.require(d, "schema_version", ""), "schema_version")
    if version > SCHEMA_VERSION:
        raise FileFormatError(
            f"schema_version: {version} is newer than this rigcal reads ({SCHEMA_VERSION}); update rigcal"
        )
    if version < 1:
        raise FileFormatError(f"schema_version: expected {SCHEMA_VERSION}, got {version}")
    unknown = [k for k in d if k not in _TOP_KEYS]
    if unknown and strict:
        raise FileFormatError(
            f"{unknown[0]}: unknown top-level key; known: {', '.join(_TOP_KEYS)} "
            "(method-specific data belongs under extra)"
        )
    method = F.text(F.require(d, "method", ""), "method")

    cams_raw = F.mapping(F.require(d, "cameras", ""), "cameras")
    if not cams_raw:
        raise FileFormatError("cameras: expected at least one camera")
    cameras = {name: camera_from_dict(v, F.join("cameras", name)) for name, v in cams_raw.items()}

    cal_rig = d.get("rig")
    res = F.mapping(F.require(d, "residuals", ""), "residuals")
    residuals = Residuals(
        rms_px=F.statistic(F.require(res, "rms_px", "residuals"), "residuals.rms_px"),
        views=F.integer(F.require(res, "views", "residuals"), "residuals.views", 0),
        points=F.integer(F.require(res, "points", "residuals"), "residuals.points", 0),
        outliers=F.integer(res.get("outliers", 0), "residuals.outliers", 0),
    )
    views = [_view_from_dict(v, F.join("views", i), cameras) for i, v in enumerate(_list(d, "views"))]
    outliers = [_outlier_from_dict(o, F.join("outliers", i), cameras) for i, o in enumerate(_list(d, "outliers"))]
    cal = Calibration(
        method=method,
        cameras=cameras,
        residuals=residuals,
        views=views,
        outliers=outliers,
        solve=_from_plain(F.mapping(d.get("solve") or {}, "solve"), "solve"),
        extra=_from_plain(F.mapping(d.get("extra") or {}, "extra"), "extra"),
    )
    if d.get("verdict") is not None:
        cal.verdict = Verdict.from_dict(d["verdict"])
    raw_checks = d.get("checks") or []
    if not isinstance(raw_checks, list):
        raise FileFormatError(f"checks: a list of checks, got {type(raw_checks).__name__}")
    cal.checks = [VerdictCheck.from_dict(c, f"checks[{i}]") for i, c in enumerate(raw_checks)]
    _check_rig(cal_rig, cal)
    return cal


def camera_from_dict(c: Any, path: str) -> CameraResult:
    """One ``cameras.<name>`` entry; ``path`` is its key path for errors."""
    c = F.mapping(c, path)
    for k in c:
        if k not in _CAMERA_KEYS and k not in _model_keys(c):
            raise FileFormatError(f"{F.join(path, k)}: unknown key; a camera has {', '.join(_CAMERA_KEYS)}")
    name = F.text(F.require(c, "model", path), F.join(path, "model"))
    try:
        cls = find_model_class(name)
    except ModelInputError as e:
        raise FileFormatError(f"{F.join(path, 'model')}: {e}") from None
    size = F.require(c, "image_size", path)
    if not isinstance(size, list) or len(size) != 2:
        raise FileFormatError(f"{F.join(path, 'image_size')}: expected [width, height], got {F.describe(size)}")
    image_size = (
        F.integer(size[0], F.join(path, "image_size") + "[0]", 1),
        F.integer(size[1], F.join(path, "image_size") + "[1]", 1),
    )
    values: dict[str, float] = {}
    for part in ("intrinsics", "distortion"):
        p = F.join(path, part)
        raw = F.mapping(c.get(part) or {}, p) if part == "distortion" else F.mapping(F.require(c, part, path), p)
        for k, v in raw.items():
            if k in values:
                raise FileFormatError(f"{F.join(p, k)}: given twice (under intrinsics and distortion)")
            values[k] = F.number(v, F.join(p, k))
    okey = cls.options_key
    options = _from_plain(F.mapping(c.get(okey) or {}, F.join(path, okey)), F.join(path, okey))
    try:
        model = cls.from_values(image_size, values, **options)
    except (ModelInputError, TypeError, KeyError, ValueError) as e:
        raise FileFormatError(f"{path}: not a valid {name} camera ({e})") from None
    got = model.params_dict()
    if set(got) != set(values):
        missing = sorted(set(got) - set(values))
        extra = sorted(set(values) - set(got))
        what = f"missing {missing}" if missing else f"unexpected {extra}"
        raise FileFormatError(f"{path}: {name} parameters {what}; expected {list(model.param_names)}")
    for k, v in values.items():
        if got[k] != v:
            raise FileFormatError(f"{path}: {name} did not keep {k} = {v!r} (got {got[k]!r})")
    sigma_raw = F.mapping(c.get("sigma") or {}, F.join(path, "sigma"))
    sigma = {k: F.statistic(v, F.join(F.join(path, "sigma"), k)) for k, v in sigma_raw.items()}
    T = F.rigid_transform(F.require(c, "T_rig_cam", path), F.join(path, "T_rig_cam"))
    rms = F.statistic(c.get("rms_px"), F.join(path, "rms_px"))
    return CameraResult(model=model, T_rig_cam=T, sigma=sigma, rms_px=rms)


def _model_keys(c: Any) -> tuple[str, ...]:
    """Camera keys a model adds: its options key and its derived ``equivalents`` (ignored on read)."""
    try:
        cls = find_model_class(str(c.get("model")))
    except ModelInputError:
        return ()
    return (cls.options_key, *cls.example().equivalents())


def _list(d: dict[str, Any], key: str) -> list[Any]:
    v = d.get(key)
    if v is None:
        return []
    if not isinstance(v, list):
        raise FileFormatError(f"{key}: expected a list, got {F.describe(v)}")
    return v


def _camera_name(v: Any, path: str, cameras: dict[str, CameraResult]) -> str:
    name = F.text(v, path)
    if name not in cameras:
        raise FileFormatError(f"{path}: camera {name!r} is not among cameras ({', '.join(cameras)})")
    return name


def _view_from_dict(v: Any, path: str, cameras: dict[str, CameraResult]) -> ViewResult:
    v = F.mapping(v, path)
    name = F.require(v, "name", path)
    if isinstance(name, int) and not isinstance(name, bool):
        name = str(name)
    name = F.text(name, F.join(path, "name"))
    T = F.rigid_transform(F.require(v, "T_rig_board", path), F.join(path, "T_rig_board"))
    rms_p = F.join(path, "rms_px")
    rms = {
        _camera_name(k, rms_p, cameras): F.statistic(x, F.join(rms_p, k))
        for k, x in F.mapping(v.get("rms_px") or {}, rms_p).items()
    }
    pts_p = F.join(path, "points")
    pts = {
        _camera_name(k, pts_p, cameras): F.integer(x, F.join(pts_p, k), 0)
        for k, x in F.mapping(v.get("points") or {}, pts_p).items()
    }
    return ViewResult(name=name, T_rig_board=T, rms_px=rms, points=pts)


def _outlier_from_dict(o: Any, path: str, cameras: dict[str, CameraResult]) -> Outlier:
    o = F.mapping(o, path)
    view = F.require(o, "view", path)
    if isinstance(view, int) and not isinstance(view, bool):
        view = str(view)
    return Outlier(
        view=F.text(view, F.join(path, "view")),
        camera=_camera_name(F.require(o, "camera", path), F.join(path, "camera"), cameras),
        corner_id=F.integer(F.require(o, "corner_id", path), F.join(path, "corner_id")),
        residual_px=F.statistic(o.get("residual_px"), F.join(path, "residual_px")),
    )


def _check_rig(rig: Any, cal: Calibration) -> None:
    b = cal.baseline_m
    if rig is None:
        return
    rig = F.mapping(rig, "rig")
    if "baseline_m" not in rig:
        return
    got = F.statistic(rig["baseline_m"], "rig.baseline_m")
    if b is None:
        raise FileFormatError("rig.baseline_m: given for a single camera; a baseline needs two or more")
    if math.isfinite(got) and abs(got - b) > _BASELINE_TOL_M:
        raise FileFormatError(
            f"rig.baseline_m: {got!r} disagrees with the cameras' T_rig_cam ({b!r} m); "
            "correct or remove it (it is derived from T_rig_cam)"
        )


def _from_plain(v: Any, path: str) -> Any:
    """Inverse of :func:`_plain`: tagged mappings back to numpy arrays."""
    if isinstance(v, dict):
        if _ARRAY_TAG in v:
            return _array_from_plain(v, path)
        return {k: _from_plain(x, F.join(path, str(k))) for k, x in v.items()}
    if isinstance(v, list):
        return [_from_plain(x, F.join(path, i)) for i, x in enumerate(v)]
    return v


def _array_from_plain(v: dict[str, Any], path: str) -> np.ndarray:
    dtype = v[_ARRAY_TAG]
    if dtype not in _ARRAY_DTYPES:
        raise FileFormatError(f"{F.join(path, _ARRAY_TAG)}: unknown dtype {dtype!r}; known: {_ARRAY_DTYPES}")
    shape_raw = F.require(v, "shape", path)
    if not isinstance(shape_raw, list):
        raise FileFormatError(f"{F.join(path, 'shape')}: expected a list of sizes, got {F.describe(shape_raw)}")
    shape = tuple(F.integer(s, F.join(F.join(path, "shape"), i), 0) for i, s in enumerate(shape_raw))
    data = F.require(v, "data", path)
    if not isinstance(data, list) or len(data) != math.prod(shape):
        raise FileFormatError(f"{F.join(path, 'data')}: expected {math.prod(shape)} values for shape {list(shape)}")
    for i, x in enumerate(data):
        ok = isinstance(x, bool) if dtype == "bool" else isinstance(x, int | float) and not isinstance(x, bool)
        if not ok:
            raise FileFormatError(f"{F.join(F.join(path, 'data'), i)}: expected a {dtype} value, got {F.describe(x)}")
    return np.array(data, dtype=dtype).reshape(shape)
