"""COLMAP ``cameras.txt`` and ``cameras.bin``: the intrinsics of a sparse model, as COLMAP writes them.

Text (COLMAP documentation, "Output Format", ``cameras.txt``), one line per camera::

    # Camera list with one line of data per camera:
    #   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
    # Number of cameras: 2
    1 FULL_OPENCV 640 480 fx fy cx cy k1 k2 p1 p2 k3 k4 k5 k6
    2 OPENCV_FISHEYE 1024 1024 fx fy cx cy k1 k2 k3 k4

Binary (``WriteCamerasBinary`` of COLMAP's ``reconstruction_io_binary.cc``, little endian):
``uint64`` number of cameras, then per camera ``uint32`` camera id, ``int32`` model id,
``uint64`` width, ``uint64`` height and the model's parameters as ``float64``.

Models written: ``PINHOLE`` (fx fy cx cy), ``OPENCV`` (+ k1 k2 p1 p2), ``FULL_OPENCV``
(+ k1 k2 p1 p2 k3 k4 k5 k6) and ``OPENCV_FISHEYE`` (Kannala–Brandt k1..k4); read also:
``SIMPLE_PINHOLE`` (f cx cy), ``SIMPLE_RADIAL`` (f cx cy k), ``RADIAL`` (f cx cy k1 k2).
COLMAP's fisheye projects points in front of the camera only (z > 0): a Kannala–Brandt camera
seeing beyond 90° is held exactly for those rays and COLMAP cannot use the others.

Pixel convention: COLMAP puts (0, 0) at the top-left *corner* of the top-left pixel (its
centre is (0.5, 0.5)); rigcal, like OpenCV and mrcal, puts (0, 0) at that pixel's centre. So a
COLMAP principal point is rigcal's plus :data:`PIXEL_SHIFT` (``cx_colmap = cx + 0.5``,
``cy_colmap = cy + 0.5``) and every COLMAP pixel is rigcal's plus 0.5 in both coordinates;
focal lengths and distortion are the same numbers. The shift is exact in floating point
except when it carries cx or cy across a power of two (e.g. 511.7 -> 512.2), where at most
the last bit (about 1e-13 px) is lost.

COLMAP keeps no camera names and no rig poses in these files. The text file carries the
cameras' names in a comment line (``# Camera names: ["left", "right"]``, JSON) that COLMAP
ignores and :func:`read_colmap` reads back; without it cameras are named ``camera<ID>``.
"""

from __future__ import annotations

import json
import os
import re
import struct
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals
from ..errors import FileFormatError, ModelInputError
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import OPENCV_TERMS, PinholeOpenCV
from .convert import ExportReport, Held, Kind, hold, select_cameras
from .export import write_export_file
from .yamlsafe import MAX_YAML_BYTES

#: The COLMAP models a rigcal camera is written as.
KINDS: tuple[Kind, ...] = (
    Kind("PINHOLE", ()),
    Kind("OPENCV", OPENCV_TERMS[:4]),
    Kind("FULL_OPENCV", OPENCV_TERMS[:8]),
    Kind("OPENCV_FISHEYE", fisheye=True),
)
#: COLMAP's model ids (``CameraModelId``) and parameter counts of the models read and written.
MODEL_IDS: dict[str, int] = {
    "SIMPLE_PINHOLE": 0,
    "PINHOLE": 1,
    "SIMPLE_RADIAL": 2,
    "RADIAL": 3,
    "OPENCV": 4,
    "OPENCV_FISHEYE": 5,
    "FULL_OPENCV": 6,
}
N_PARAMS: dict[str, int] = {
    "SIMPLE_PINHOLE": 3,
    "PINHOLE": 4,
    "SIMPLE_RADIAL": 4,
    "RADIAL": 5,
    "OPENCV": 8,
    "OPENCV_FISHEYE": 8,
    "FULL_OPENCV": 12,
}
#: COLMAP pixel = rigcal pixel + PIXEL_SHIFT (pixels, both coordinates).
PIXEL_SHIFT = 0.5
#: Largest cameras file read (bytes).
MAX_BYTES = MAX_YAML_BYTES

_NAMES_PREFIX = "# Camera names:"
_LINE = re.compile(r"\A\s*(\d{1,10})\s+([A-Z_]+)\s+(\d{1,10})\s+(\d{1,10})((?:\s+\S+)+)\s*\Z")
_ID_NAMES = {v: k for k, v in MODEL_IDS.items()}


# --- writing ------------------------------------------------------------------------------
def colmap_cameras(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[list[tuple[int, str, int, int, list[float]]], ExportReport]:
    """(camera id, model, width, height, params in COLMAP's pixels) per chosen camera, ids 1..N."""
    names = select_cameras(cal, cameras, "COLMAP cameras")
    report = ExportReport("colmap")
    held = [hold(n, cal.cameras[n].model, KINDS, "COLMAP", approximate) for n in names]
    report.held.extend(held)
    if len(names) > 1:
        report.notes.append("COLMAP's cameras file holds intrinsics only; the rig's camera poses are not written")
    rows = []
    for i, h in enumerate(held, start=1):
        w, hh = h.model.image_size
        rows.append((i, h.kind.name, int(w), int(hh), colmap_params(h)))
    return rows, report


def colmap_params(h: Held) -> list[float]:
    """The COLMAP parameters of a held camera: fx fy cx+0.5 cy+0.5 then the kind's terms."""
    m = h.model
    lin = [m.param("fx"), m.param("fy"), m.param("cx") + PIXEL_SHIFT, m.param("cy") + PIXEL_SHIFT]
    terms = list(m.distortion_names) if h.kind.fisheye else list(h.kind.terms)
    return lin + [m.param(t) for t in terms]


def colmap_text(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[str, ExportReport]:
    """The ``cameras.txt`` text of the chosen cameras (default: all) and the report."""
    rows, report = colmap_cameras(cal, cameras, approximate)
    names = [h.camera for h in report.held]
    out = [
        "# Camera list with one line of data per camera:",
        "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
        f"# Number of cameras: {len(rows)}",
        f"{_NAMES_PREFIX} {json.dumps(names, ensure_ascii=True)}",
    ]
    for cid, model, w, h, params in rows:
        out.append(" ".join([str(cid), model, str(w), str(h), *(_number(p) for p in params)]))
    return "\n".join(out) + "\n", report


def colmap_binary(
    cal: Calibration, cameras: Sequence[str] | None = None, approximate: bool = False
) -> tuple[bytes, ExportReport]:
    """The ``cameras.bin`` bytes of the chosen cameras (default: all) and the report."""
    rows, report = colmap_cameras(cal, cameras, approximate)
    parts = [struct.pack("<Q", len(rows))]
    for cid, model, w, h, params in rows:
        parts.append(struct.pack("<IiQQ", cid, MODEL_IDS[model], w, h))
        parts.append(struct.pack(f"<{len(params)}d", *params))
    return b"".join(parts), report


def write_colmap(
    cal: Calibration, path: str | os.PathLike[str], cameras: Sequence[str] | None = None, approximate: bool = False
) -> ExportReport:
    """Write COLMAP cameras atomically: binary when ``path`` ends in ``.bin``, text otherwise."""
    if Path(path).suffix.lower() == ".bin":
        data, report = colmap_binary(cal, cameras, approximate)
    else:
        text, report = colmap_text(cal, cameras, approximate)
        data = text.encode("utf-8")
    return write_export_file(report, path, data)


def _number(v: float) -> str:
    if not np.isfinite(v):
        raise FileFormatError(f"COLMAP camera parameter {v}: not finite; cannot be written")
    return repr(float(v))


# --- reading ------------------------------------------------------------------------------
def looks_like_colmap_text(text: str) -> bool:
    """True when every line is a comment, blank, or ``ID MODEL WIDTH HEIGHT PARAMS...``."""
    lines = [s for s in text.splitlines() if s.strip() and not s.lstrip().startswith("#")]
    return bool(lines) and all(_LINE.match(s) and _LINE.match(s).group(2) in N_PARAMS for s in lines)


def looks_like_colmap_binary(data: bytes) -> bool:
    """True when ``data`` parses as a complete cameras.bin of models rigcal reads."""
    try:
        _parse_binary(data, "")
    except FileFormatError:
        return False
    return True


def read_colmap(path: str | os.PathLike[str]) -> Calibration:
    """Read a COLMAP ``cameras.txt`` or ``cameras.bin`` (decided by content) into a Calibration.

    Principal points are shifted back by :data:`PIXEL_SHIFT`; the cameras have no poses
    (each ``T_rig_cam`` is the identity).
    """
    p = Path(path)
    try:
        data = p.read_bytes() if p.stat().st_size <= MAX_BYTES else None
    except FileNotFoundError:
        raise FileFormatError(f"{p}: no such file") from None
    except OSError as e:
        raise FileFormatError(f"{p}: cannot be read ({e})") from None
    if data is None:
        raise FileFormatError(f"{p}: larger than {MAX_BYTES} bytes; not a COLMAP cameras file")
    rows, names = _parse(data, str(p))
    cameras: dict[str, CameraResult] = {}
    for (cid, model, w, h, params), name in zip(rows, names):
        try:
            cameras[name] = CameraResult(model=_model(model, (w, h), params))
        except ModelInputError as e:
            raise FileFormatError(f"{p}: camera {cid} ({model}): {e}") from None
    return Calibration(
        method="import",
        cameras=cameras,
        residuals=Residuals(rms_px=float("nan"), views=0, points=0),
        extra={"imported_from": {"format": "colmap", "files": p.name}},
    )


def _parse(data: bytes, where: str) -> tuple[list[tuple[int, str, int, int, list[float]]], list[str]]:
    if looks_like_colmap_binary(data):
        rows = _parse_binary(data, where)
        return rows, [f"camera{r[0]}" for r in rows]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise FileFormatError(f"{where}: neither a COLMAP cameras.bin nor a UTF-8 cameras.txt") from None
    return _parse_text(text, where)


def _parse_text(text: str, where: str) -> tuple[list[tuple[int, str, int, int, list[float]]], list[str]]:
    rows = []
    names: list[str] | None = None
    for no, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if s.startswith(_NAMES_PREFIX):
            try:
                names = json.loads(s[len(_NAMES_PREFIX):])
            except ValueError:
                names = None
            continue
        if not s or s.startswith("#"):
            continue
        m = _LINE.match(s)
        if not m:
            raise FileFormatError(
                f"{where}: line {no}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS..., got {s[:60]!r}"
            )
        cid, model, w, h = int(m.group(1)), m.group(2), int(m.group(3)), int(m.group(4))
        if model not in N_PARAMS:
            raise FileFormatError(
                f"{where}: line {no}: COLMAP model {model!r}: rigcal reads {', '.join(N_PARAMS)}; "
                "convert the camera in COLMAP first"
            )
        fields = m.group(5).split()
        if len(fields) != N_PARAMS[model]:
            raise FileFormatError(
                f"{where}: line {no}: {model} takes {N_PARAMS[model]} parameters, got {len(fields)}"
            )
        try:
            params = [float(x) for x in fields]
        except ValueError:
            got = " ".join(fields)[:60]
            raise FileFormatError(f"{where}: line {no}: parameters must be numbers, got {got!r}") from None
        if not all(np.isfinite(params)):
            raise FileFormatError(f"{where}: line {no}: parameters must be finite numbers")
        rows.append(_checked(cid, model, w, h, params, f"{where}: line {no}"))
    if not rows:
        raise FileFormatError(f"{where}: no camera line; not a COLMAP cameras.txt")
    _unique_ids(rows, where)
    ok = isinstance(names, list) and len(names) == len(rows) and all(isinstance(n, str) and n for n in names)
    if not ok or len(set(names)) != len(names):
        names = [f"camera{r[0]}" for r in rows]
    return rows, names


def _parse_binary(data: bytes, where: str) -> list[tuple[int, str, int, int, list[float]]]:
    if len(data) < 8:
        raise FileFormatError(f"{where}: too short for a COLMAP cameras.bin")
    (n,) = struct.unpack_from("<Q", data, 0)
    if n == 0 or n > len(data) // 28:
        raise FileFormatError(f"{where}: {n} cameras cannot fit in {len(data)} bytes; not a COLMAP cameras.bin")
    rows = []
    at = 8
    for i in range(n):
        if at + 24 > len(data):
            raise FileFormatError(f"{where}: camera {i + 1} of {n}: the file ends early")
        cid, mid, w, h = struct.unpack_from("<IiQQ", data, at)
        at += 24
        model = _ID_NAMES.get(mid)
        if model is None:
            raise FileFormatError(f"{where}: camera {cid}: COLMAP model id {mid}: rigcal reads {', '.join(N_PARAMS)}")
        k = N_PARAMS[model]
        if at + 8 * k > len(data):
            raise FileFormatError(f"{where}: camera {cid}: the file ends early")
        params = list(struct.unpack_from(f"<{k}d", data, at))
        at += 8 * k
        if not all(np.isfinite(params)):
            raise FileFormatError(f"{where}: camera {cid}: parameters must be finite numbers")
        rows.append(_checked(cid, model, w, h, params, f"{where}: camera {cid}"))
    if at != len(data):
        raise FileFormatError(f"{where}: {len(data) - at} bytes after the last camera; not a COLMAP cameras.bin")
    _unique_ids(rows, where)
    return rows


def _checked(cid: int, model: str, w: int, h: int, params: list[float], where: str):
    if not (0 < w < 2**31 and 0 < h < 2**31):
        raise FileFormatError(f"{where}: image size {w}x{h}: width and height must be positive")
    return cid, model, int(w), int(h), params


def _unique_ids(rows: list, where: str) -> None:
    ids = [r[0] for r in rows]
    if len(set(ids)) != len(ids):
        dup = next(i for i in ids if ids.count(i) > 1)
        raise FileFormatError(f"{where}: camera id {dup} is given twice; camera ids must be unique")


def _model(model: str, size: tuple[int, int], params: list[float]) -> CameraModel:
    """The rigcal model of one COLMAP camera (COLMAP's principal point shifted back)."""
    if model.startswith("SIMPLE_") or model == "RADIAL":
        f, cx, cy, *k = params
        params = [f, f, cx, cy, *k]
    fx, fy, cx, cy, *rest = params
    lin = {"fx": fx, "fy": fy, "cx": cx - PIXEL_SHIFT, "cy": cy - PIXEL_SHIFT}
    if model == "OPENCV_FISHEYE":
        return KannalaBrandt(size, np.array([*lin.values(), *rest]))
    terms = {
        "SIMPLE_PINHOLE": (),
        "PINHOLE": (),
        "SIMPLE_RADIAL": ("k1",),
        "RADIAL": ("k1", "k2"),
        "OPENCV": OPENCV_TERMS[:4],
        "FULL_OPENCV": OPENCV_TERMS[:8],
    }[model]
    return PinholeOpenCV.from_values(size, lin | dict(zip(terms, rest)), distortion=terms)


__all__ = [
    "KINDS",
    "PIXEL_SHIFT",
    "colmap_binary",
    "colmap_text",
    "looks_like_colmap_binary",
    "looks_like_colmap_text",
    "read_colmap",
    "write_colmap",
]
