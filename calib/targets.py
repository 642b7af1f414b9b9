"""Calibration targets: what is printed, where every detectable point lies, and its exact image.

A target comes from a small YAML file or a short command-line form (see :func:`load_target`):

=====================  ===========================================  =================================
type                   YAML fields                                  short form
=====================  ===========================================  =================================
``chessboard``         ``squares: [across, down]``, ``square``      ``chessboard:10x7:0.030``
``charuco``            + ``marker``, ``dictionary``, ``legacy``     ``charuco:11x8:0.030:0.022:DICT_5X5_100``
``circles``            ``points: [cols, rows]``, ``spacing``,       ``circles:4x11:0.02[:0.01]``
                       ``diameter`` (default spacing / 2)
``circles-asymmetric`` as ``circles``                               ``circles-asymmetric:4x11:0.02``
``aprilgrid``          ``tagCols``, ``tagRows``, ``tagSize``,       ``aprilgrid:6x6:0.088:0.3``
                       ``tagSpacing`` (a ratio, as Kalibr)
=====================  ===========================================  =================================

Squares are counted: a chessboard of 10 x 7 squares has 9 x 6 inner corners. A ChArUco
``dictionary`` may also be given by OpenCV's number (``-d=10`` of OpenCV's samples is DICT_6X6_250). Kalibr's own
``target.yaml`` (``target_type: aprilgrid`` or ``checkerboard``) is read unchanged.

Board frame (all types): origin at the OUTER top-left corner of the pattern area, x across, y down
the board, z into the board (right-handed), metres; every point has z = 0. The pattern area is

* chessboard, ChArUco: the squares (as OpenCV's ChArUco board object points);
* circle grids: the circle centres' bounding box grown by half a ``spacing`` on every side. The
  symmetric grid has centre (i, j) at ((i + 1/2) s, (j + 1/2) s). The asymmetric grid follows
  OpenCV's object points ((2 i + j mod 2) s, j s) for column i of row j, shifted by s / 2: ``spacing``
  is the distance between rows and half the distance between neighbours in a row;
* aprilgrid: Kalibr's layout (tag 0 at the bottom left, ids along rows, upwards), including the
  black squares of side ``tagSpacing * tagSize`` at every tag corner, the outer ones too.

Point ids are row-major in the board frame: chessboard and ChArUco corner (i, j) (i across, counted
from the first inner corner) has id ``j * (across - 1) + i``, as OpenCV's ChArUco corner ids; circle k
of row j has id ``j * cols + k``; an aprilgrid's 2 tagCols x 2 tagRows tag corners are numbered
row-major from the top left.
"""

from __future__ import annotations

import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .errors import TargetSpecError

TARGET_TYPES = ("chessboard", "charuco", "circles", "circles-asymmetric", "aprilgrid")

#: the one tag family of Kalibr's aprilgrid
APRILGRID_DICTIONARY = "DICT_APRILTAG_36h11"
#: black border of a Kalibr tag, in bits (kalibr_create_target_pdf draws two)
APRILGRID_BORDER_BITS = 2

_SQUARES_HINT = "squares are counted: a 9x6 inner-corner board is chessboard:10x7"


@dataclass(frozen=True)
class BoardShapes:
    """The black parts of a board on white paper, in board-frame metres.

    ``rects`` (K, 4) rows ``[x0, y0, x1, y1]`` axis-aligned and pairwise disjoint (they may touch);
    ``discs`` (L, 3) rows ``[cx, cy, r]``.
    """

    rects: np.ndarray
    discs: np.ndarray


@dataclass(frozen=True)
class BoardTexture:
    """A board rasterised on white paper.

    ``image`` (H, W) uint8, 255 paper and 0 ink, antialiased by exact area coverage; board point
    (x, y) metres is at texture pixel ``origin_px + (x, y) * px_per_m``, where pixel (0, 0) is the
    centre of the top-left pixel.
    """

    image: np.ndarray
    px_per_m: float
    origin_px: np.ndarray

    def board_to_px(self, p_board: np.ndarray) -> np.ndarray:
        """Texture pixel coordinates (N, 2) of board points (N, 2) or (N, 3) metres."""
        p = np.asarray(p_board, dtype=np.float64)
        return self.origin_px + p[..., :2] * self.px_per_m


@dataclass(frozen=True)
class Target(ABC):
    """A printed calibration target (abstract; one frozen subclass per ``type``)."""

    type: ClassVar[str]

    # -- construction -------------------------------------------------------------------------
    @staticmethod
    def from_dict(d: dict[str, Any], *, source: str = "target") -> Target:
        """The target described by a mapping in the YAML shape (or Kalibr's ``target.yaml``)."""
        if not isinstance(d, dict):
            raise TargetSpecError(f"{source}: a target is a mapping with a 'type' key, got {type(d).__name__}")
        if "target_type" in d:
            return _from_kalibr(d, source)
        kind = d.get("type")
        if not isinstance(kind, str) or kind not in _CLASSES:
            raise TargetSpecError(
                f"{source}: unknown target type {kind!r}; use one of {', '.join(TARGET_TYPES)}"
            )
        cls = _CLASSES[kind]
        allowed = {"type", *cls._yaml_fields()}
        unknown = sorted(set(d) - allowed, key=str)
        if unknown:
            raise TargetSpecError(
                f"{source}: unknown key(s) {', '.join(map(repr, unknown))} for a {kind} target; "
                f"allowed: {', '.join(sorted(allowed))}"
            )
        return cls._from_fields({k: v for k, v in d.items() if k != "type"}, source)

    @classmethod
    @abstractmethod
    def _yaml_fields(cls) -> tuple[str, ...]: ...

    @classmethod
    @abstractmethod
    def _from_fields(cls, d: dict[str, Any], source: str) -> Target: ...

    # -- description --------------------------------------------------------------------------
    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """The YAML shape of this target (plain Python types), read back by :meth:`from_dict`."""

    @abstractmethod
    def describe(self) -> str:
        """One line a person reads on the print and in logs, sizes in millimetres."""

    @abstractmethod
    def short_form(self) -> str:
        """The command-line form that :func:`load_target` reads back to this target."""

    # -- geometry -----------------------------------------------------------------------------
    @abstractmethod
    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        """Every detectable point: ids (M,) int64 row-major, p_board (M, 3) float64 metres, z = 0."""

    @abstractmethod
    def size_m(self) -> tuple[float, float]:
        """(width, height) of the printed pattern area, metres."""

    @abstractmethod
    def shapes(self) -> BoardShapes:
        """The black rectangles and discs that make the pattern, board-frame metres."""

    @property
    def n_points(self) -> int:
        """How many detectable points the board has."""
        return int(self.corners()[0].size)

    def texture(self, px_per_m: float, margin_m: float = 0.01) -> BoardTexture:
        """The board on white paper at ``px_per_m`` with a white margin of ``margin_m`` around it.

        Exact geometry at any scale: every pixel's grey level is its area covered by ink (discs:
        8 x 8 supersampled), so edges and corners lie where the board frame puts them.
        """
        ppm = float(px_per_m)
        if not (math.isfinite(ppm) and ppm > 0):
            raise TargetSpecError(f"texture px_per_m must be a positive number, got {px_per_m!r}")
        if not (math.isfinite(margin_m) and margin_m >= 0):
            raise TargetSpecError(f"texture margin_m must be >= 0 metres, got {margin_m!r}")
        w, h = self.size_m()
        cols = math.ceil((w + 2 * margin_m) * ppm - 1e-9)
        rows = math.ceil((h + 2 * margin_m) * ppm - 1e-9)
        if cols * rows > 400_000_000:
            raise TargetSpecError(
                f"texture of {cols}x{rows} px is too large; lower px_per_m (asked {ppm:g})"
            )
        origin = np.array([margin_m * ppm - 0.5, margin_m * ppm - 0.5])
        ink = rasterise(self.shapes(), (rows, cols), ppm, origin)
        image = np.rint(255.0 * (1.0 - ink)).astype(np.uint8)
        return BoardTexture(image=image, px_per_m=ppm, origin_px=origin)


# =============================================================================================
# chessboard and ChArUco
# =============================================================================================


@dataclass(frozen=True)
class ChessboardTarget(Target):
    """A chessboard of ``squares`` = (across, down) squares of side ``square`` metres.

    The top-left square is black. Inner corners: (across - 1) x (down - 1).
    """

    squares: tuple[int, int]
    square: float
    type: ClassVar[str] = "chessboard"

    def __post_init__(self) -> None:
        _check_counts("squares", self.squares, minimum=3, hint=_SQUARES_HINT)
        _check_length("square", self.square)

    @classmethod
    def _yaml_fields(cls) -> tuple[str, ...]:
        return ("squares", "square")

    @classmethod
    def _from_fields(cls, d: dict[str, Any], source: str) -> Target:
        _require(d, ("squares", "square"), "chessboard", source)
        return cls(squares=_as_pair(d["squares"], "squares", source), square=_as_length(d["square"], "square", source))

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, "squares": list(self.squares), "square": self.square}

    def describe(self) -> str:
        nx, ny = self.squares
        return (
            f"chessboard {nx}x{ny} squares ({nx - 1}x{ny - 1} inner corners), "
            f"square {_mm(self.square)} mm"
        )

    def short_form(self) -> str:
        return f"chessboard:{self.squares[0]}x{self.squares[1]}:{self.square!r}"

    @property
    def inner(self) -> tuple[int, int]:
        """Inner corners (across, down), OpenCV's ``patternSize``."""
        return self.squares[0] - 1, self.squares[1] - 1

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        return _grid_corners(self.inner, self.square, self.square)

    def size_m(self) -> tuple[float, float]:
        return self.squares[0] * self.square, self.squares[1] * self.square

    def square_is_black(self, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Whether square (i across, j down) is black; the top-left square (0, 0) is."""
        return (np.asarray(i) + np.asarray(j)) % 2 == 0

    def shapes(self) -> BoardShapes:
        nx, ny = self.squares
        j, i = np.mgrid[0:ny, 0:nx]
        black = self.square_is_black(i, j)
        s = self.square
        rects = np.stack([i[black] * s, j[black] * s, (i[black] + 1) * s, (j[black] + 1) * s], -1)
        return BoardShapes(rects=rects.astype(np.float64), discs=np.zeros((0, 3)))


@dataclass(frozen=True)
class CharucoTarget(Target):
    """OpenCV's ChArUco board: chessboard squares with ArUco markers in the white ones.

    ``legacy`` selects the layout of OpenCV before 4.6 (differs when ``down`` is even).
    """

    squares: tuple[int, int]
    square: float
    marker: float
    dictionary: str = "DICT_5X5_100"
    legacy: bool = False
    type: ClassVar[str] = "charuco"
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        _check_counts("squares", self.squares, minimum=2)
        _check_length("square", self.square)
        _check_length("marker", self.marker)
        if not self.marker < self.square:
            raise TargetSpecError(
                f"marker ({_mm(self.marker)} mm) must be smaller than square ({_mm(self.square)} mm); "
                "marker and square are side lengths in metres"
            )
        if not isinstance(self.legacy, bool):
            raise TargetSpecError(f"legacy must be true or false, got {self.legacy!r}")
        size = dictionary_size(self.dictionary)
        needed = self.squares[0] * self.squares[1] // 2
        if needed > size:
            raise TargetSpecError(
                f"dictionary {self.dictionary} holds {size} markers but a {self.squares[0]}x{self.squares[1]} "
                f"ChArUco board needs {needed}; choose a larger dictionary (e.g. DICT_5X5_1000)"
            )

    @classmethod
    def _yaml_fields(cls) -> tuple[str, ...]:
        return ("squares", "square", "marker", "dictionary", "legacy")

    @classmethod
    def _from_fields(cls, d: dict[str, Any], source: str) -> Target:
        _require(d, ("squares", "square", "marker"), "charuco", source)
        legacy = d.get("legacy", False)
        if not isinstance(legacy, bool):
            raise TargetSpecError(f"{source}: legacy must be true or false, got {legacy!r}")
        dictionary = d.get("dictionary", "DICT_5X5_100")
        if isinstance(dictionary, int) and not isinstance(dictionary, bool):
            dictionary = dictionary_name(dictionary)
        if not isinstance(dictionary, str):
            raise TargetSpecError(f"{source}: dictionary must be a name such as DICT_5X5_100, got {dictionary!r}")
        return cls(
            squares=_as_pair(d["squares"], "squares", source),
            square=_as_length(d["square"], "square", source),
            marker=_as_length(d["marker"], "marker", source),
            dictionary=dictionary,
            legacy=legacy,
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.type,
            "squares": list(self.squares),
            "square": self.square,
            "marker": self.marker,
            "dictionary": self.dictionary,
            "legacy": self.legacy,
        }

    def describe(self) -> str:
        nx, ny = self.squares
        legacy = ", legacy layout" if self.legacy else ""
        return (
            f"ChArUco {nx}x{ny} squares, square {_mm(self.square)} mm, marker {_mm(self.marker)} mm, "
            f"{self.dictionary}{legacy}"
        )

    def short_form(self) -> str:
        s = f"charuco:{self.squares[0]}x{self.squares[1]}:{self.square!r}:{self.marker!r}:{self.dictionary}"
        return s + (":legacy" if self.legacy else "")

    def board(self) -> Any:
        """The ``cv2.aruco.CharucoBoard`` of this target (built once)."""
        if "board" not in self._cache:
            import cv2

            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
            b = cv2.aruco.CharucoBoard(tuple(self.squares), self.square, self.marker, dictionary)
            if self.legacy:
                b.setLegacyPattern(True)
            self._cache["board"] = b
        return self._cache["board"]

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        return _grid_corners((self.squares[0] - 1, self.squares[1] - 1), self.square, self.square)

    def size_m(self) -> tuple[float, float]:
        return self.squares[0] * self.square, self.squares[1] * self.square

    def markers(self) -> tuple[np.ndarray, np.ndarray]:
        """Marker ids (K,) and their corners (K, 4, 3) in the board frame (TL, TR, BR, BL)."""
        b = self.board()
        return np.asarray(b.getIds()).ravel().astype(np.int64), np.asarray(b.getObjPoints(), dtype=np.float64)

    def shapes(self) -> BoardShapes:
        import cv2

        nx, ny = self.squares
        s = self.square
        ids, quads = self.markers()
        # a square is white exactly when it holds a marker; this follows both layouts of OpenCV
        centres = quads[:, :, :2].mean(axis=1)
        white = np.zeros((ny, nx), dtype=bool)
        white[np.floor(centres[:, 1] / s).astype(int), np.floor(centres[:, 0] / s).astype(int)] = True
        j, i = np.nonzero(~white)
        rects = [np.stack([i * s, j * s, (i + 1) * s, (j + 1) * s], -1).astype(np.float64)]
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        cells = dictionary.markerSize + 2
        for marker_id, quad in zip(ids, quads):
            bits = cv2.aruco.generateImageMarker(dictionary, int(marker_id), cells, borderBits=1)
            rects.append(_cell_rects(bits < 128, quad[0, 0], quad[0, 1], self.marker / cells))
        return BoardShapes(rects=np.concatenate(rects), discs=np.zeros((0, 3)))


# =============================================================================================
# circle grids
# =============================================================================================


@dataclass(frozen=True)
class CirclesTarget(Target):
    """A symmetric grid of ``points`` = (cols, rows) black discs, centres ``spacing`` metres apart."""

    points: tuple[int, int]
    spacing: float
    diameter: float
    type: ClassVar[str] = "circles"

    def __post_init__(self) -> None:
        _check_counts("points", self.points, minimum=2)
        _check_length("spacing", self.spacing)
        _check_length("diameter", self.diameter)
        if not self.diameter < self.spacing:
            raise TargetSpecError(
                f"diameter ({_mm(self.diameter)} mm) must be smaller than spacing ({_mm(self.spacing)} mm)"
            )

    @property
    def asymmetric(self) -> bool:
        return self.type == "circles-asymmetric"

    @classmethod
    def _yaml_fields(cls) -> tuple[str, ...]:
        return ("points", "spacing", "diameter")

    @classmethod
    def _from_fields(cls, d: dict[str, Any], source: str) -> Target:
        _require(d, ("points", "spacing"), cls.type, source)
        spacing = _as_length(d["spacing"], "spacing", source)
        diameter = _as_length(d["diameter"], "diameter", source) if "diameter" in d else spacing / 2
        return cls(points=_as_pair(d["points"], "points", source), spacing=spacing, diameter=diameter)

    def to_dict(self) -> dict[str, Any]:
        return {"type": self.type, "points": list(self.points), "spacing": self.spacing, "diameter": self.diameter}

    def describe(self) -> str:
        kind = "asymmetric circle grid" if self.asymmetric else "circle grid"
        return (
            f"{kind} {self.points[0]}x{self.points[1]} points, spacing {_mm(self.spacing)} mm, "
            f"diameter {_mm(self.diameter)} mm"
        )

    def short_form(self) -> str:
        return f"{self.type}:{self.points[0]}x{self.points[1]}:{self.spacing!r}:{self.diameter!r}"

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        cols, rows = self.points
        s = self.spacing
        j, i = np.mgrid[0:rows, 0:cols]
        if self.asymmetric:
            x = (2 * i + j % 2 + 0.5) * s
        else:
            x = (i + 0.5) * s
        y = (j + 0.5) * s
        p = np.stack([x.ravel(), y.ravel(), np.zeros(cols * rows)], -1).astype(np.float64)
        return np.arange(cols * rows, dtype=np.int64), p

    def size_m(self) -> tuple[float, float]:
        cols, rows = self.points
        if self.asymmetric:
            # odd rows are shifted by one spacing, so a grid of two rows or more is 2 cols wide
            across = 2 * cols if rows > 1 else 2 * cols - 1
        else:
            across = cols
        return across * self.spacing, rows * self.spacing

    def shapes(self) -> BoardShapes:
        _, p = self.corners()
        discs = np.column_stack([p[:, :2], np.full(len(p), self.diameter / 2)])
        return BoardShapes(rects=np.zeros((0, 4)), discs=discs)


@dataclass(frozen=True)
class AsymmetricCirclesTarget(CirclesTarget):
    """OpenCV's asymmetric circle grid: odd rows shifted by ``spacing`` (see the module text)."""

    type: ClassVar[str] = "circles-asymmetric"


# =============================================================================================
# aprilgrid (Kalibr)
# =============================================================================================


@dataclass(frozen=True)
class AprilGridTarget(Target):
    """Kalibr's aprilgrid: tagCols x tagRows AprilTags 36h11 of side ``tagSize`` metres.

    Tags are ``tagSpacing * tagSize`` apart, with black squares of that side at every tag corner,
    tag 0 at the bottom left and ids increasing along rows, then upwards (as Kalibr prints them).
    """

    tagCols: int  # noqa: N815 - Kalibr's field names, so that its target.yaml reads unchanged
    tagRows: int  # noqa: N815
    tagSize: float  # noqa: N815
    tagSpacing: float  # noqa: N815
    type: ClassVar[str] = "aprilgrid"

    def __post_init__(self) -> None:
        _check_counts("tagCols/tagRows", (self.tagCols, self.tagRows), minimum=1)
        _check_length("tagSize", self.tagSize)
        if not (isinstance(self.tagSpacing, float) and 0 < self.tagSpacing <= 1):
            raise TargetSpecError(
                f"tagSpacing is the ratio of the gap between tags to tagSize, in (0, 1]; got {self.tagSpacing!r}"
            )
        size = dictionary_size(APRILGRID_DICTIONARY)
        if self.tagCols * self.tagRows > size:
            raise TargetSpecError(
                f"an aprilgrid of {self.tagCols}x{self.tagRows} tags needs {self.tagCols * self.tagRows} ids "
                f"but the 36h11 family has {size}"
            )

    @classmethod
    def _yaml_fields(cls) -> tuple[str, ...]:
        return ("tagCols", "tagRows", "tagSize", "tagSpacing")

    @classmethod
    def _from_fields(cls, d: dict[str, Any], source: str) -> Target:
        _require(d, cls._yaml_fields(), "aprilgrid", source)
        return cls(
            tagCols=_as_count(d["tagCols"], "tagCols", source),
            tagRows=_as_count(d["tagRows"], "tagRows", source),
            tagSize=_as_length(d["tagSize"], "tagSize", source),
            tagSpacing=_as_number(d["tagSpacing"], "tagSpacing", source),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "type": self.type,
            "tagCols": self.tagCols,
            "tagRows": self.tagRows,
            "tagSize": self.tagSize,
            "tagSpacing": self.tagSpacing,
        }

    def to_kalibr(self) -> dict[str, Any]:
        """Kalibr's ``target.yaml`` for this board."""
        return {
            "target_type": "aprilgrid",
            "tagCols": self.tagCols,
            "tagRows": self.tagRows,
            "tagSize": self.tagSize,
            "tagSpacing": self.tagSpacing,
        }

    def describe(self) -> str:
        return (
            f"aprilgrid {self.tagCols}x{self.tagRows} tags 36h11, tag {_mm(self.tagSize)} mm, "
            f"spacing {self.tagSpacing:g} ({_mm(self.gap)} mm)"
        )

    def short_form(self) -> str:
        return f"aprilgrid:{self.tagCols}x{self.tagRows}:{self.tagSize!r}:{self.tagSpacing!r}"

    @property
    def gap(self) -> float:
        """Gap between neighbouring tags and side of the corner squares, metres."""
        return self.tagSpacing * self.tagSize

    @property
    def pitch(self) -> float:
        """Distance between the same corner of neighbouring tags, metres."""
        return self.tagSize + self.gap

    def tag_origin(self, tag_id: np.ndarray) -> np.ndarray:
        """Board-frame top-left corner (..., 2) of tags with Kalibr id ``tag_id``."""
        tag_id = np.asarray(tag_id)
        col = tag_id % self.tagCols
        row_from_top = self.tagRows - 1 - tag_id // self.tagCols
        return np.stack([self.gap + col * self.pitch, self.gap + row_from_top * self.pitch], -1)

    def tag_corner_ids(self, tag_id: np.ndarray) -> np.ndarray:
        """Point ids (..., 4) of the tag's corners top-left, top-right, bottom-right, bottom-left."""
        tag_id = np.asarray(tag_id)
        col = tag_id % self.tagCols
        row_from_top = self.tagRows - 1 - tag_id // self.tagCols
        base = (2 * row_from_top) * (2 * self.tagCols) + 2 * col
        w = 2 * self.tagCols
        return np.stack([base, base + 1, base + w + 1, base + w], -1).astype(np.int64)

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        r, c = np.mgrid[0 : 2 * self.tagRows, 0 : 2 * self.tagCols]
        x = self.gap + (c // 2) * self.pitch + (c % 2) * self.tagSize
        y = self.gap + (r // 2) * self.pitch + (r % 2) * self.tagSize
        p = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], -1).astype(np.float64)
        return np.arange(x.size, dtype=np.int64), p

    def size_m(self) -> tuple[float, float]:
        return (
            self.tagCols * self.tagSize + (self.tagCols + 1) * self.gap,
            self.tagRows * self.tagSize + (self.tagRows + 1) * self.gap,
        )

    def shapes(self) -> BoardShapes:
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, APRILGRID_DICTIONARY))
        cells = dictionary.markerSize + 2 * APRILGRID_BORDER_BITS
        rects = []
        for tag_id in range(self.tagCols * self.tagRows):
            bits = cv2.aruco.generateImageMarker(dictionary, tag_id, cells, borderBits=APRILGRID_BORDER_BITS)
            # Kalibr prints a tag turned by 180 degrees against OpenCV's marker image (most
            # significant code bit at the top left); detect.py undoes the turn for the corner order
            x0, y0 = self.tag_origin(tag_id)
            rects.append(_cell_rects(np.rot90(bits, 2) < 128, x0, y0, self.tagSize / cells))
        # corner squares: one on each of the (tagCols + 1) x (tagRows + 1) crossings of the gaps
        gy, gx = np.mgrid[0 : self.tagRows + 1, 0 : self.tagCols + 1]
        x0 = (gx * self.pitch).ravel()
        y0 = (gy * self.pitch).ravel()
        rects.append(np.stack([x0, y0, x0 + self.gap, y0 + self.gap], -1))
        return BoardShapes(rects=np.concatenate(rects).astype(np.float64), discs=np.zeros((0, 3)))


_CLASSES: dict[str, type[Target]] = {
    "chessboard": ChessboardTarget,
    "charuco": CharucoTarget,
    "circles": CirclesTarget,
    "circles-asymmetric": AsymmetricCirclesTarget,
    "aprilgrid": AprilGridTarget,
}


# =============================================================================================
# loading
# =============================================================================================


def load_target(spec: str | Path | dict[str, Any]) -> Target:
    """A target from a YAML file (read within the budgets of ``calib/io/yamlsafe``), a short form such as
    ``chessboard:10x7:0.030`` (see the module text), or a mapping in the YAML shape."""
    if isinstance(spec, dict):
        return Target.from_dict(spec)
    if isinstance(spec, Path) or (isinstance(spec, str) and _looks_like_file(spec)):
        return _load_file(Path(spec))
    if not isinstance(spec, str):
        raise TargetSpecError(f"a target is a YAML file or a short form string, got {type(spec).__name__}")
    return parse_short_form(spec)


def _looks_like_file(spec: str) -> bool:
    return spec.lower().endswith((".yaml", ".yml")) or Path(spec).is_file()


def _load_file(path: Path) -> Target:
    from .errors import FileFormatError
    from .io.yamlsafe import load_yaml

    if not path.is_file():
        raise FileFormatError(f"target file {path} does not exist")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FileFormatError(f"target file {path}: byte {e.start} is not UTF-8; a target file is YAML text") from None
    except OSError as e:
        raise FileFormatError(f"target file {path} cannot be read ({e.strerror or e})") from None
    data = load_yaml(text, f"target file {path}")
    if not isinstance(data, dict):
        raise TargetSpecError(f"{path}: a target file holds a mapping with a 'type' key")
    return Target.from_dict(data, source=str(path))


_PAIR = re.compile(r"^(\d+)[xX](\d+)$")


def parse_short_form(spec: str) -> Target:
    """A target from its short form ``type:AxB:size[:...]`` (see the module text)."""
    parts = spec.strip().split(":")
    kind = parts[0].strip().lower()
    if kind not in _CLASSES:
        raise TargetSpecError(
            f"target {spec!r}: unknown type {kind!r}; use one of {', '.join(TARGET_TYPES)} "
            "(e.g. chessboard:10x7:0.030) or a YAML file"
        )
    usage = {
        "chessboard": "chessboard:ACROSSxDOWN:SQUARE_M (" + _SQUARES_HINT + ")",
        "charuco": "charuco:ACROSSxDOWN:SQUARE_M:MARKER_M[:DICTIONARY][:legacy]",
        "circles": "circles:COLSxROWS:SPACING_M[:DIAMETER_M]",
        "circles-asymmetric": "circles-asymmetric:COLSxROWS:SPACING_M[:DIAMETER_M]",
        "aprilgrid": "aprilgrid:COLSxROWS:TAGSIZE_M:TAGSPACING_RATIO",
    }[kind]
    n_min, n_max = {"chessboard": (3, 3), "charuco": (4, 6), "circles": (3, 4),
                    "circles-asymmetric": (3, 4), "aprilgrid": (4, 4)}[kind]
    if not n_min <= len(parts) <= n_max:
        raise TargetSpecError(f"target {spec!r}: expected {usage}")
    m = _PAIR.match(parts[1].strip())
    if not m:
        raise TargetSpecError(f"target {spec!r}: {parts[1]!r} is not COUNTxCOUNT; expected {usage}")
    a, b = int(m.group(1)), int(m.group(2))
    nums = [_short_number(p, spec, usage) for p in parts[2:]] if kind != "charuco" else []
    if kind == "chessboard":
        return ChessboardTarget(squares=(a, b), square=nums[0])
    if kind == "charuco":
        square = _short_number(parts[2], spec, usage)
        marker = _short_number(parts[3], spec, usage)
        rest = [p.strip() for p in parts[4:]]
        legacy = "legacy" in [r.lower() for r in rest]
        names = [r for r in rest if r.lower() != "legacy"]
        if len(names) > 1:
            raise TargetSpecError(f"target {spec!r}: expected {usage}")
        return CharucoTarget(
            squares=(a, b), square=square, marker=marker,
            dictionary=dictionary_name(names[0]) if names else "DICT_5X5_100", legacy=legacy,
        )
    if kind in ("circles", "circles-asymmetric"):
        diameter = nums[1] if len(nums) > 1 else nums[0] / 2
        return _CLASSES[kind](points=(a, b), spacing=nums[0], diameter=diameter)
    return AprilGridTarget(tagCols=a, tagRows=b, tagSize=nums[0], tagSpacing=nums[1])


def _short_number(text: str, spec: str, usage: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise TargetSpecError(f"target {spec!r}: {text!r} is not a number; expected {usage}") from None
    return v


def _from_kalibr(d: dict[str, Any], source: str) -> Target:
    """Kalibr's ``target.yaml``: aprilgrid, and checkerboard with equal row and column spacing."""
    kind = d.get("target_type")
    if kind == "aprilgrid":
        fields = {k: v for k, v in d.items() if k != "target_type"}
        unknown = sorted(set(fields) - set(AprilGridTarget._yaml_fields()))
        if unknown:
            raise TargetSpecError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))} in a Kalibr aprilgrid")
        return AprilGridTarget._from_fields(fields, source)
    if kind == "checkerboard":
        need = ("targetCols", "targetRows", "rowSpacingMeters", "colSpacingMeters")
        _require(d, need, "Kalibr checkerboard", source)
        row = _as_length(d["rowSpacingMeters"], "rowSpacingMeters", source)
        col = _as_length(d["colSpacingMeters"], "colSpacingMeters", source)
        if not math.isclose(row, col, rel_tol=1e-9):
            raise TargetSpecError(
                f"{source}: rowSpacingMeters {row} and colSpacingMeters {col} differ; "
                "rigcal chessboards have square squares"
            )
        # Kalibr counts inner corners; rigcal counts squares
        cols = _as_count(d["targetCols"], "targetCols", source) + 1
        rows = _as_count(d["targetRows"], "targetRows", source) + 1
        return ChessboardTarget(squares=(cols, rows), square=row)
    raise TargetSpecError(
        f"{source}: Kalibr target_type {kind!r} is not read; rigcal reads 'aprilgrid' and 'checkerboard'"
    )


# =============================================================================================
# validation helpers
# =============================================================================================


def dictionary_size(name: str) -> int:
    """Number of markers in the OpenCV predefined dictionary ``name`` (e.g. ``DICT_5X5_100``)."""
    import cv2

    if not (isinstance(name, str) and name.startswith("DICT_") and hasattr(cv2.aruco, name)):
        # OpenCV also spells the AprilTag and MIP names in capitals (DICT_APRILTAG_36H11); list one
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and not re.search(r"\d+H\d+$", n))
        raise TargetSpecError(f"unknown dictionary {name!r}; use one of {', '.join(known)}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    return int(d.bytesList.shape[0])


def dictionary_name(value: int | str) -> str:
    """The name of an OpenCV predefined dictionary given by name or by OpenCV's number (as the
    ``-d`` option of OpenCV's ChArUco samples: 10 is DICT_6X6_250)."""
    import cv2

    if isinstance(value, str):
        text = value.strip()
        if not text.isdigit():
            dictionary_size(text)
            return text
        value = int(text)
    names = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_") and not re.search(r"\d+H\d+$", n))
    for n in names:
        if getattr(cv2.aruco, n) == value:
            return n
    raise TargetSpecError(f"no OpenCV dictionary has the number {value}; use a name such as DICT_5X5_100")


def _check_counts(name: str, value: Any, *, minimum: int, hint: str = "") -> None:
    if not (
        isinstance(value, tuple)
        and len(value) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
    ):
        raise TargetSpecError(f"{name} must be two whole numbers [across, down], got {value!r}")
    if min(value) < minimum:
        more = f"; {hint}" if hint else ""
        raise TargetSpecError(f"{name} must be at least {minimum} each, got {list(value)}{more}")


def _check_length(name: str, value: Any) -> None:
    if not (isinstance(value, float) and math.isfinite(value) and value > 0):
        raise TargetSpecError(f"{name} must be a positive length in metres, got {value!r}")
    if value > 10:
        raise TargetSpecError(f"{name} = {value} m is not a plausible board size; lengths are in metres")


def _require(d: dict[str, Any], keys: tuple[str, ...], kind: str, source: str) -> None:
    missing = [k for k in keys if k not in d]
    if missing:
        raise TargetSpecError(f"{source}: a {kind} target needs {', '.join(missing)}")


def _as_number(v: Any, name: str, source: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise TargetSpecError(f"{source}: {name} must be a number, got {v!r} ({type(v).__name__})")
    return float(v)


def _as_length(v: Any, name: str, source: str) -> float:
    x = _as_number(v, name, source)
    try:
        _check_length(name, x)
    except TargetSpecError as e:
        raise TargetSpecError(f"{source}: {e}") from None
    return x


def _as_count(v: Any, name: str, source: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise TargetSpecError(f"{source}: {name} must be a whole number, got {v!r} ({type(v).__name__})")
    return v


def _as_pair(v: Any, name: str, source: str) -> tuple[int, int]:
    if not (isinstance(v, list | tuple) and len(v) == 2):
        raise TargetSpecError(f"{source}: {name} must be [across, down], got {v!r}")
    return (_as_count(v[0], f"{name}[0]", source), _as_count(v[1], f"{name}[1]", source))


def _mm(v: float) -> str:
    return f"{v * 1000:.6g}"


# =============================================================================================
# geometry and rasterisation
# =============================================================================================


def _grid_corners(pattern: tuple[int, int], dx: float, dy: float) -> tuple[np.ndarray, np.ndarray]:
    """Inner corners of a squares grid: corner (i, j) at ((i + 1) dx, (j + 1) dy), row-major."""
    cols, rows = pattern
    j, i = np.mgrid[0:rows, 0:cols]
    p = np.stack([((i + 1) * dx).ravel(), ((j + 1) * dy).ravel(), np.zeros(cols * rows)], -1)
    return np.arange(cols * rows, dtype=np.int64), p.astype(np.float64)


def _cell_rects(black: np.ndarray, x0: float, y0: float, cell: float) -> np.ndarray:
    """Rectangles (K, 4) of the black cells of a bit image (rows top-down), runs merged per row."""
    out = []
    for r, row in enumerate(black):
        c = 0
        n = len(row)
        while c < n:
            if row[c]:
                e = c
                while e + 1 < n and row[e + 1]:
                    e += 1
                out.append((x0 + c * cell, y0 + r * cell, x0 + (e + 1) * cell, y0 + (r + 1) * cell))
                c = e + 1
            else:
                c += 1
    return np.asarray(out, dtype=np.float64).reshape(-1, 4)


def _coverage_1d(a: float, b: float, n: int) -> tuple[int, np.ndarray]:
    """Overlap of [a, b] with pixels k = 0..n-1 spanning [k - 1/2, k + 1/2]: (first k, overlaps)."""
    k0 = max(0, math.floor(a + 0.5))
    k1 = min(n - 1, math.ceil(b - 0.5))
    if k1 < k0:
        return k0, np.zeros(0)
    k = np.arange(k0, k1 + 1)
    return k0, np.clip(np.minimum(b, k + 0.5) - np.maximum(a, k - 0.5), 0.0, 1.0)


def rasterise(shapes: BoardShapes, shape_hw: tuple[int, int], px_per_m: float, origin_px: np.ndarray) -> np.ndarray:
    """Ink coverage (H, W) float64 in [0, 1] of ``shapes`` on a pixel grid.

    Board point (x, y) is at pixel ``origin_px + (x, y) * px_per_m`` (pixel centres at integers).
    Rectangles: exact area (the product of the two 1-D overlaps); discs: 8 x 8 samples per pixel.
    """
    rows, cols = shape_hw
    ink = np.zeros((rows, cols))
    ox, oy = float(origin_px[0]), float(origin_px[1])
    for x0, y0, x1, y1 in shapes.rects:
        c0, wx = _coverage_1d(ox + x0 * px_per_m, ox + x1 * px_per_m, cols)
        r0, wy = _coverage_1d(oy + y0 * px_per_m, oy + y1 * px_per_m, rows)
        if wx.size and wy.size:
            ink[r0 : r0 + wy.size, c0 : c0 + wx.size] += wy[:, None] * wx[None, :]
    n = 8
    sub = (np.arange(n) + 0.5) / n - 0.5
    sy, sx = (a.ravel() for a in np.meshgrid(sub, sub, indexing="ij"))
    for cx, cy, r in shapes.discs:
        u, v, rp = ox + cx * px_per_m, oy + cy * px_per_m, r * px_per_m
        c0, c1 = max(0, math.floor(u - rp)), min(cols - 1, math.ceil(u + rp))
        r0, r1 = max(0, math.floor(v - rp)), min(rows - 1, math.ceil(v + rp))
        if c1 < c0 or r1 < r0:
            continue
        yy, xx = np.mgrid[r0 : r1 + 1, c0 : c1 + 1]
        dist = np.hypot(xx - u, yy - v)
        cov = (dist <= rp - 0.75).astype(np.float64)
        # only pixels the circle crosses (within half a diagonal of it) need the samples
        edge = np.abs(dist - rp) < 0.75
        ex, ey = xx[edge] - u, yy[edge] - v
        inside = (ex[:, None] + sx[None]) ** 2 + (ey[:, None] + sy[None]) ** 2 <= rp * rp
        cov[edge] = inside.mean(axis=1)
        ink[r0 : r1 + 1, c0 : c1 + 1] += cov
    return np.clip(ink, 0.0, 1.0)


__all__ = [
    "APRILGRID_DICTIONARY",
    "TARGET_TYPES",
    "AprilGridTarget",
    "AsymmetricCirclesTarget",
    "BoardShapes",
    "BoardTexture",
    "CharucoTarget",
    "ChessboardTarget",
    "CirclesTarget",
    "Target",
    "dictionary_name",
    "dictionary_size",
    "load_target",
    "parse_short_form",
    "rasterise",
]
