"""mrcal ``.cameramodel`` files: one camera each, as ``mrcal.cameramodel.write()`` lays them out.

A ``.cameramodel`` is a Python dict literal (mrcal reads it with ``ast.literal_eval`` and
with the C parser of ``cameramodel-parser.re``)::

    {
        'lensmodel':  'LENSMODEL_OPENCV8',

        # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....
        'intrinsics': [ 1761.18, 1761.25, 1965.7, 1087.5, -0.0127, 0.0359, ...,],

        'rt_cam_ref': [ rx, ry, rz, tx, ty, tz,],
        'extrinsics': [ rx, ry, rz, tx, ty, tz,], # for compatibility with mrcal < 2.5

        'imagersize': [ 4000, 2200,],
    }

Lens models: ``LENSMODEL_PINHOLE`` (fx fy cx cy) and ``LENSMODEL_OPENCV4/5/8/12``, whose
distortion0.. are OpenCV's distCoeffs in OpenCV's order (k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4;
mrcal's documentation, "Lens models"), so a rigcal pinhole-opencv camera is held exactly.
Pixel convention and camera frame are rigcal's (mrcal: (0, 0) the centre of the top-left
pixel, x right, y down, z forward). ``LENSMODEL_CAHVOR``, ``CAHVORE``, the stereographic,
lat/lon and splined models have no rigcal model and are refused on reading.

Extrinsics ``rt_cam_ref`` (mrcal < 2.5 ``extrinsics``): Rodrigues vector then translation
(metres) of ``T_cam_ref``, mapping reference points into the camera. The writer takes the rig
frame as mrcal's reference (``T_cam_ref = T_rig_cam⁻¹``) and writes both keys with the same
numbers, as mrcal 2.5 does; the reader takes the first file's camera as the rig frame and
keeps that camera's own ``rt_cam_ref`` in ``extra["mrcal"]["rt_rig_ref"]`` so that writing
again restores mrcal's reference. Numbers are written with Python's shortest exact ``repr``
(mrcal itself prints 10 significant digits), so intrinsics round-trip to the bit; poses go
through a rotation matrix and back to about 1e-16.

Not kept: ``valid_intrinsics_region`` and ``optimization_inputs`` (mrcal's uncertainty
data, tied to mrcal's solve) are read past and not written.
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
from ..geometry import invert_T, make_T, rotation_from_rvec, rvec_from_rotation
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from .convert import ExportReport, Held, Kind, hold, select_cameras
from .export import write_per_camera
from .yamlsafe import MAX_YAML_BYTES, read_text

#: The mrcal lens models rigcal writes and reads, each with the OpenCV terms it carries.
KINDS: tuple[Kind, ...] = (
    Kind("LENSMODEL_PINHOLE", ()),
    Kind("LENSMODEL_OPENCV4", OPENCV_TERMS[:4]),
    Kind("LENSMODEL_OPENCV5", OPENCV_TERMS[:5]),
    Kind("LENSMODEL_OPENCV8", OPENCV_TERMS[:8]),
    Kind("LENSMODEL_OPENCV12", OPENCV_TERMS),
)
_TERMS = {k.name: k.terms for k in KINDS}
SUFFIX = ".cameramodel"
#: Deepest nesting of a .cameramodel literal read (mrcal's own files nest 2 levels).
MAX_DEPTH = 8


# --- writing ------------------------------------------------------------------------------
def mrcal_texts(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[dict[str, str], ExportReport]:
    """The ``.cameramodel`` text of each chosen camera (default: all), and the report."""
    names = select_cameras(cal, cameras, "mrcal")
    report = ExportReport("mrcal")
    held = [hold(n, cal.cameras[n].model, KINDS, "mrcal", approximate) for n in names]
    report.held.extend(held)
    kept = cal.extra.get("mrcal") if isinstance(cal.extra.get("mrcal"), dict) else {}
    rt_rig_ref = _rt_list(kept.get("rt_rig_ref"))
    T_rig_ref = np.eye(4) if rt_rig_ref is None else _T_from_rt(rt_rig_ref)
    texts = {}
    for h in held:
        T_rig_cam = cal.cameras[h.camera].T_rig_cam
        if np.array_equal(T_rig_cam, np.eye(4)):
            rt = rt_rig_ref if rt_rig_ref is not None else [0.0] * 6
        else:
            rt = _rt_from_T(invert_T(T_rig_cam) @ T_rig_ref)
        texts[h.camera] = cameramodel_text(h, rt)
    return texts, report


def cameramodel_text(h: Held, rt_cam_ref: Sequence[float]) -> str:
    """One camera's ``.cameramodel`` text in the key order and layout of mrcal's writer."""
    m = h.model
    w, hh = m.image_size
    intrinsics = [m.param(n) for n in ("fx", "fy", "cx", "cy", *h.kind.terms)]
    return (
        f"# camera {_comment(h.camera)}, written by rigcal\n"
        "{\n"
        f"    'lensmodel':  '{h.kind.name}',\n"
        "\n"
        "    # intrinsics are fx,fy,cx,cy,distortion0,distortion1,....\n"
        f"    'intrinsics': [{_numbers(intrinsics)}],\n"
        "\n"
        f"    'rt_cam_ref': [{_numbers(rt_cam_ref)}],\n"
        f"    'extrinsics': [{_numbers(rt_cam_ref)}], # for compatibility with mrcal < 2.5\n"
        "\n"
        f"    'imagersize': [ {int(w)}, {int(hh)},],\n"
        "}\n"
    )


def write_mrcal(
    cal: Calibration, out: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write ``.cameramodel`` files: one camera to the file ``out``; several to ``out/<camera>.cameramodel``.

    File names are the cameras' names made safe (:func:`.names.safe_file_name`); several files
    are written all or nothing, and a folder ``out`` created here is removed again when they fail.
    """
    texts, report = mrcal_texts(cal, cameras, approximate)
    return write_per_camera(report, out, texts, SUFFIX, "the mrcal export")


def _numbers(values: Sequence[float]) -> str:
    for v in values:
        if not np.isfinite(v):
            raise FileFormatError(f"mrcal: value {v} is not finite; cannot be written")
    return "".join(f" {float(v)!r}," for v in values)


def _comment(name: str) -> str:
    return re.sub(r"[\x00-\x1f\x7f]", "?", name)


def _rt_from_T(T_cam_ref: np.ndarray) -> list[float]:
    return [float(x) for x in (*rvec_from_rotation(T_cam_ref[:3, :3]), *T_cam_ref[:3, 3])]


def _T_from_rt(rt: Sequence[float]) -> np.ndarray:
    return make_T(rotation_from_rvec(np.array(rt[:3])), np.array(rt[3:]))


def _rt_list(v: Any) -> list[float] | None:
    if isinstance(v, list | tuple) and len(v) == 6 and all(isinstance(x, int | float) for x in v):
        return [float(x) for x in v]
    return None


# --- reading ------------------------------------------------------------------------------
def looks_like_mrcal(text: str) -> bool:
    """True for a ``.cameramodel`` text: a dict literal naming a lens model."""
    body = re.sub(r"(?m)^\s*#.*$", "", text).lstrip()
    named = re.search(r"['\"](lensmodel|lens_model|distortion_model)['\"]\s*:", text)
    return body.startswith("{") and named is not None


def read_mrcal(paths: str | os.PathLike[str] | Sequence[str | os.PathLike[str]]) -> Calibration:
    """Read one or more ``.cameramodel`` files (one camera each, named by the file's stem).

    The first file's camera is the rig frame; the others' ``T_rig_cam`` come from the
    extrinsics of each relative to it.
    """
    if isinstance(paths, str | os.PathLike):
        paths = [paths]
    cameras: dict[str, CameraResult] = {}
    T_ref_cam: list[np.ndarray] = []
    first_rt: list[float] = []
    for p in paths:
        text = read_text(p)
        try:
            name, model, rt = cameramodel_from_text(text, str(p))
        except FileFormatError as e:
            msg = str(e)
            raise FileFormatError(msg if msg.startswith(str(p)) else f"{p}: {msg}") from None
        if name in cameras:
            raise FileFormatError(f"{p}: camera {name!r} is also another file's; give each camera once")
        if not first_rt:
            first_rt = rt
        T_ref_cam.append(invert_T(_T_from_rt(rt)))
        cameras[name] = CameraResult(model=model)
    T_rig_ref = invert_T(T_ref_cam[0])
    for c, T in zip(list(cameras.values())[1:], T_ref_cam[1:]):
        c.T_rig_cam = T_rig_ref @ T
    extra: dict[str, Any] = {"imported_from": {"format": "mrcal", "files": ", ".join(Path(p).name for p in paths)}}
    if any(first_rt):
        extra["mrcal"] = {"rt_rig_ref": first_rt}
    return Calibration(
        method="import", cameras=cameras, residuals=Residuals(rms_px=float("nan"), views=0, points=0), extra=extra
    )


def cameramodel_from_text(text: str, source: str) -> tuple[str, PinholeOpenCV, list[float]]:
    """(camera name from the file name, model, rt_cam_ref (6,)) of one ``.cameramodel`` text."""
    if len(text) > MAX_YAML_BYTES:
        raise FileFormatError(f"{source}: larger than {MAX_YAML_BYTES} bytes; not a camera model")
    d = parse_literal(text, source)
    if not isinstance(d, dict):
        raise FileFormatError(f"{source}: expected a dict literal {{ 'lensmodel': ..., ... }}")
    for old in ("distortion_model", "lens_model"):  # names of mrcal < 2.0
        if old in d and "lensmodel" not in d:
            d["lensmodel"] = d.pop(old)
    for key in ("lensmodel", "intrinsics", "imagersize"):
        if key not in d:
            raise FileFormatError(f"{key}: missing; a .cameramodel needs lensmodel, intrinsics, rt_cam_ref, imagersize")
    lens = d["lensmodel"]
    if not isinstance(lens, str):
        raise FileFormatError(f"lensmodel: expected text, got {lens!r}")
    lens = lens.replace("DISTORTION_", "LENSMODEL_", 1)
    if lens not in _TERMS:
        raise FileFormatError(
            f"lensmodel: {lens}: rigcal has no such model (it reads {', '.join(_TERMS)}); "
            "convert it with mrcal-convert-lensmodel --radius 0 LENSMODEL_OPENCV8 first"
        )
    terms = _TERMS[lens]
    intr = _number_list(d["intrinsics"], "intrinsics", 4 + len(terms))
    size = _number_list(d["imagersize"], "imagersize", 2)
    if not all(float(v).is_integer() and v > 0 for v in size):
        raise FileFormatError(f"imagersize: expected two positive integers, got {size}")
    rt = _extrinsics(d)
    try:
        model = PinholeOpenCV.from_values(
            (int(size[0]), int(size[1])), dict(zip(("fx", "fy", "cx", "cy", *terms), intr)), distortion=terms
        )
    except ModelInputError as e:
        raise FileFormatError(f"intrinsics: {e}") from None
    name = Path(source).name
    name = name[: -len(SUFFIX)] if name.endswith(SUFFIX) else Path(name).stem
    return name or "cam0", model, rt


def _extrinsics(d: dict[str, Any]) -> list[float]:
    given = {k: _number_list(d[k], k, 6) for k in ("rt_cam_ref", "extrinsics") if k in d}
    if not given:
        raise FileFormatError("rt_cam_ref: missing (nor extrinsics); a .cameramodel needs the camera's pose")
    if len(given) == 2 and np.max(np.abs(np.subtract(given["rt_cam_ref"], given["extrinsics"]))) > 1e-9:
        raise FileFormatError("rt_cam_ref, extrinsics: both given and they differ; keep one")
    return given.get("rt_cam_ref", given.get("extrinsics"))


def _number_list(v: Any, key: str, n: int) -> list[float]:
    if not isinstance(v, list | tuple) or len(v) != n:
        got = f"a list of {len(v)}" if isinstance(v, list | tuple) else repr(v)[:40]
        raise FileFormatError(f"{key}: expected a list of {n} numbers, got {got}")
    if not all(isinstance(x, int | float) and not isinstance(x, bool) and np.isfinite(x) for x in v):
        raise FileFormatError(f"{key}: expected {n} finite numbers")
    return [float(x) for x in v]


# --- the literal --------------------------------------------------------------------------
_TOKEN = re.compile(
    r"""(?P<ws>[ \t\r\n]+|\#[^\n]*)
      | (?P<str>[bB]?(?:'(?:[^'\\\n]|\\.)*'|"(?:[^"\\\n]|\\.)*"))
      | (?P<num>[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)
      | (?P<punct>[{}\[\](),:])
    """,
    re.VERBOSE,
)


def parse_literal(text: str, source: str) -> Any:
    """The dict/list/str/bytes/number literal of a ``.cameramodel`` (comments and trailing commas allowed).

    A small parser of the subset mrcal writes, so that no code is evaluated, nesting is bounded
    by :data:`MAX_DEPTH` and every error names the line.
    """
    tokens: list[tuple[str, str, int]] = []
    pos, line = 0, 1
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if not m:
            raise FileFormatError(f"{source}: line {line}: unexpected {text[pos:pos + 20]!r}")
        kind = m.lastgroup
        if kind != "ws":
            tokens.append((kind, m.group(), line))
        line += m.group().count("\n")
        pos = m.end()
    at = 0

    def peek() -> tuple[str, str, int]:
        return tokens[at] if at < len(tokens) else ("end", "", line)

    def take(value: str | None = None) -> tuple[str, str, int]:
        nonlocal at
        tok = peek()
        if tok[0] == "end" or (value is not None and tok[1] != value):
            want = f"{value!r}" if value else "a value"
            raise FileFormatError(f"{source}: line {tok[2]}: expected {want}, got {tok[1] or 'the end of the file'!r}")
        at += 1
        return tok

    def value(depth: int) -> Any:
        if depth > MAX_DEPTH:
            raise FileFormatError(f"{source}: line {peek()[2]}: nested more than {MAX_DEPTH} levels deep")
        kind, s, tline = take()
        if kind == "num":
            if len(s) > 100:
                raise FileFormatError(f"{source}: line {tline}: a number of {len(s)} characters; not a camera model")
            return float(s) if any(c in s for c in ".eE") else int(s)
        if kind == "str":
            if s[0] in "bB":
                return s[2:-1].encode("latin-1", "replace")
            return s[1:-1]
        if s in "[(":
            close = "]" if s == "[" else ")"
            out = []
            while peek()[1] != close:
                out.append(value(depth + 1))
                if peek()[1] != close:
                    take(",")
            take(close)
            return out
        if s == "{":
            d: dict[str, Any] = {}
            while peek()[1] != "}":
                kind, key, kline = take()
                if kind != "str" or key[0] in "bB":
                    raise FileFormatError(f"{source}: line {kline}: dict keys must be text, got {key!r}")
                take(":")
                k = key[1:-1]
                if k in d:
                    raise FileFormatError(f"{source}: line {kline}: key {k!r} given twice")
                d[k] = value(depth + 1)
                if peek()[1] != "}":
                    take(",")
            take("}")
            return d
        raise FileFormatError(f"{source}: line {tline}: unexpected {s!r}")

    result = value(0)
    if at != len(tokens):
        raise FileFormatError(f"{source}: line {tokens[at][2]}: unexpected {tokens[at][1]!r} after the model")
    return result


__all__ = [
    "KINDS",
    "cameramodel_from_text",
    "cameramodel_text",
    "looks_like_mrcal",
    "mrcal_texts",
    "parse_literal",
    "read_mrcal",
    "write_mrcal",
]
