"""Readers of stereo point-correspondence sets: conjugate corners per view, and tracker poses.

Formats (board points converted to metres; pixels stay pixels, (0, 0) the centre of the
top-left pixel in every source):

* ``opencv-fisheye``: OpenCV's ``left.xml``, ``right.xml``, ``object.xml`` (FileStorage nodes
  ``image_<k>`` holding raw ``u v`` / ``X Y Z`` sequences, board in metres).
* ``niftycal-points``: NiftyCal's ``Left/left-<id>.png.points.txt`` and
  ``Right/right-<id>.png.points.txt`` (``pointId u v``) with the model ``chessboard_*.txt``
  (``pointId X Y Z``, millimetres).
* ``niftycal-tracked``: NiftyCal's ``Left|RightImagePoints.xml``, ``Left|RightObjectPoints.xml``
  (``opencv-matrix`` rows, millimetres), ``Left|RightPointCount.xml`` and tracker poses
  ``TrackerMatrices1/<k>.txt`` (4 x 4, millimetres).

Each reader returns ``detections[camera][view]`` with ``ids``, ``q``, ``p_board`` (the shape
``calibrate_rig`` and ``calibrate_stereo`` take).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..detect import Detection
from ..errors import FileFormatError

MM = 1e-3


@dataclass
class StereoPoints:
    """Conjugate detections ``detections[camera][view]``, image size (w, h) if the source says
    it (else None), and tracker poses ``T_base_tool[view]`` (4, 4, metres) when present."""

    detections: dict[str, dict[str, Detection]]
    image_size: tuple[int, int] | None
    T_base_tool: dict[str, np.ndarray]


def _text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise FileFormatError(f"{path} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FileFormatError(f"{path} cannot be read as text: {e}") from None


def _numbers(text: str, where: str) -> np.ndarray:
    try:
        return np.array([float(v) for v in text.split()], dtype=float)
    except ValueError as e:
        raise FileFormatError(f"{where}: not a list of numbers ({e})") from None


def read_storage_nodes(path: Path) -> dict[str, np.ndarray]:
    """The top-level nodes of an OpenCV FileStorage XML as flat float arrays.

    A node is either a raw number sequence or an ``opencv-matrix`` (its ``<data>`` is returned,
    reshaped to rows x cols).
    """
    text = _text(path)
    body = re.search(r"<opencv_storage>(.*)</opencv_storage>", text, re.S)
    if body is None:
        raise FileFormatError(f"{path}: not an OpenCV FileStorage XML (no <opencv_storage> element)")
    out: dict[str, np.ndarray] = {}
    for m in re.finditer(r"<(\w+)(\s[^>]*)?>(.*?)</\1>", body.group(1), re.S):
        name, attrs, inner = m.group(1), m.group(2) or "", m.group(3)
        if "opencv-matrix" in attrs:
            rows = re.search(r"<rows>\s*(\d+)\s*</rows>", inner)
            cols = re.search(r"<cols>\s*(\d+)\s*</cols>", inner)
            data = re.search(r"<data>(.*?)</data>", inner, re.S)
            if not (rows and cols and data):
                raise FileFormatError(f"{path}: matrix {name} lacks rows, cols or data")
            a = _numbers(data.group(1), f"{path} node {name}")
            r, c = int(rows.group(1)), int(cols.group(1))
            if a.size != r * c:
                raise FileFormatError(f"{path}: matrix {name} says {r}x{c} but holds {a.size} numbers")
            out[name] = a.reshape(r, c)
        else:
            out[name] = _numbers(inner, f"{path} node {name}")
    if not out:
        raise FileFormatError(f"{path}: no nodes in the FileStorage")
    return out


def read_opencv_fisheye_stereo(folder: Path) -> StereoPoints:
    """``opencv-fisheye``: views ``image_<k>`` of left.xml / right.xml / object.xml (metres)."""
    folder = Path(folder)
    left = read_storage_nodes(folder / "left.xml")
    right = read_storage_nodes(folder / "right.xml")
    obj = read_storage_nodes(folder / "object.xml")
    dets: dict[str, dict[str, Detection]] = {"cam0": {}, "cam1": {}}
    for name in sorted(obj, key=lambda n: int(re.sub(r"\D", "", n) or 0)):
        if name not in left or name not in right:
            raise FileFormatError(f"{folder}: view {name} is in object.xml but not in left.xml and right.xml")
        P = obj[name].reshape(-1, 3)
        for cam, src in (("cam0", left), ("cam1", right)):
            q = src[name].reshape(-1, 2)
            if q.shape[0] != P.shape[0]:
                raise FileFormatError(
                    f"{folder}: view {name} has {q.shape[0]} {cam} points and {P.shape[0]} board points"
                )
            dets[cam][name.removeprefix("image_")] = Detection(np.arange(P.shape[0]), q, P.copy())
    return StereoPoints(dets, None, {})


def _id_table(path: Path, cols: int) -> dict[int, np.ndarray]:
    rows = {}
    for ln, line in enumerate(_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != cols + 1:
            raise FileFormatError(f"{path} line {ln}: expected an id and {cols} numbers, got {line.strip()!r}")
        try:
            rows[int(parts[0])] = np.array([float(v) for v in parts[1:]])
        except ValueError:
            raise FileFormatError(f"{path} line {ln}: not numbers: {line.strip()!r}") from None
    return rows


def read_niftycal_points(folder: Path, model: str | None = None) -> StereoPoints:
    """``niftycal-points``: Left/ and Right/ corner files matched by point id to the model (mm)."""
    folder = Path(folder)
    model_path = Path(model) if model else next(iter(sorted(folder.glob("chessboard_*.txt"))), None)
    if model_path is None:
        raise FileFormatError(f"{folder}: no board model chessboard_*.txt; give its path")
    board = _id_table(model_path, 3)
    dets: dict[str, dict[str, Detection]] = {"cam0": {}, "cam1": {}}
    for cam, sub, prefix in (("cam0", "Left", "left-"), ("cam1", "Right", "right-")):
        files = sorted((folder / sub).glob(f"{prefix}*.points.txt"))
        if not files:
            raise FileFormatError(f"{folder / sub}: no {prefix}<id>.png.points.txt corner files")
        for f in files:
            view = f.name.removeprefix(prefix).split(".")[0]
            pts = _id_table(f, 2)
            unknown = sorted(set(pts) - set(board))
            if unknown:
                raise FileFormatError(f"{f}: point ids {unknown[:5]} are not in the board model {model_path.name}")
            ids = np.array(sorted(pts), dtype=np.int64)
            dets[cam][view] = Detection(ids, np.array([pts[i] for i in ids]), np.array([board[i] for i in ids]) * MM)
    return StereoPoints(dets, None, {})


def read_tracker_matrix(path: Path) -> np.ndarray:
    """A 4 x 4 pose in millimetres (text) -> (4, 4) in metres."""
    a = _numbers(_text(path), str(path))
    if a.size != 16:
        raise FileFormatError(f"{path}: a tracker pose has 16 numbers (4 x 4), found {a.size}")
    T = a.reshape(4, 4)
    if not np.allclose(T[3], [0, 0, 0, 1]) or abs(np.linalg.det(T[:3, :3]) - 1) > 1e-3:
        raise FileFormatError(f"{path}: not a rigid transform (last row {T[3]}, det R {np.linalg.det(T[:3, :3]):.4f})")
    T[:3, 3] *= MM
    return T


def read_niftycal_tracked(folder: Path) -> StereoPoints:
    """``niftycal-tracked``: concatenated frames of both cameras and the tracker pose of each frame."""
    folder = Path(folder)
    dets: dict[str, dict[str, Detection]] = {"cam0": {}, "cam1": {}}
    counts_seen = None
    for cam, side in (("cam0", "Left"), ("cam1", "Right")):
        img = next(iter(read_storage_nodes(folder / f"{side}ImagePoints.xml").values()))
        obj = next(iter(read_storage_nodes(folder / f"{side}ObjectPoints.xml").values()))
        counts = next(iter(read_storage_nodes(folder / f"{side}PointCount.xml").values())).astype(int).ravel()
        if img.shape[0] != counts.sum() or obj.shape[0] != counts.sum():
            raise FileFormatError(f"{folder}: {side} point counts add up to {counts.sum()}, but the files hold "
                                  f"{img.shape[0]} image and {obj.shape[0]} object points")
        counts_seen = counts
        start = 0
        for k, n in enumerate(counts):
            P = obj[start:start + n] * MM
            # board point id from its grid position (pitch = the smallest non-zero spacing)
            dets[cam][str(k)] = Detection(_grid_ids(P), img[start:start + n].copy(), P)
            start += n
    poses = {}
    for k in range(len(counts_seen)):
        p = folder / "TrackerMatrices1" / f"{k}.txt"
        if p.is_file():
            poses[str(k)] = read_tracker_matrix(p)
    return StereoPoints(dets, None, poses)


def _grid_ids(P: np.ndarray) -> np.ndarray:
    xs = np.unique(np.round(P[:, 0], 9))
    ys = np.unique(np.round(P[:, 1], 9))
    ix = np.searchsorted(xs, np.round(P[:, 0], 9))
    iy = np.searchsorted(ys, np.round(P[:, 1], 9))
    return (iy * len(xs) + ix).astype(np.int64)


#: the formats :func:`read_stereo_points` reads, by the files that make them out
STEREO_POINT_FORMATS = ("opencv-fisheye", "niftycal-points", "niftycal-tracked")


def stereo_points_format(folder: str | Path) -> str | None:
    """The stereo point format of ``folder`` by its files (None: not a stereo point folder)."""
    f = Path(folder)
    if not f.is_dir():
        return None
    if all((f / n).is_file() for n in ("left.xml", "right.xml", "object.xml")):
        return "opencv-fisheye"
    if (f / "LeftImagePoints.xml").is_file() and (f / "RightImagePoints.xml").is_file():
        return "niftycal-tracked"
    if (f / "Left").is_dir() and (f / "Right").is_dir() and any(f.glob("chessboard_*.txt")):
        return "niftycal-points"
    return None


def read_stereo_points(folder: str | Path) -> StereoPoints:
    """The conjugate detections of a stereo point folder in any of :data:`STEREO_POINT_FORMATS`."""
    fmt = stereo_points_format(folder)
    if fmt is None:
        raise FileFormatError(f"{folder}: not a stereo point folder (left.xml + right.xml + object.xml, "
                              "Left/ + Right/ + chessboard_*.txt, or Left/RightImagePoints.xml)")
    reader = {"opencv-fisheye": read_opencv_fisheye_stereo, "niftycal-points": read_niftycal_points,
              "niftycal-tracked": read_niftycal_tracked}[fmt]
    return reader(Path(folder))

