"""Find a target's points in an image, with sub-pixel refinement and canonical ids.

``detect`` returns an EMPTY :class:`Detection` when nothing is found; callers decide what that
means (``detect_or_raise`` raises :class:`~rigcal.calib.errors.DetectionError`).

Methods per target type:

* ChArUco: ``cv2.aruco.CharucoDetector.detectBoard`` (markers, then corners interpolated and
  refined by OpenCV with ``cornerSubPix``); partial boards count, ids are OpenCV's corner ids.
* chessboard: ``method="auto"`` finds the grid with ``cv2.findChessboardCornersSB`` (falling back to
  ``cv2.findChessboardCorners`` when it finds nothing) and refines every corner with
  ``cv2.cornerSubPix``, the window scaled to the square size in pixels (half-size at most 11, as in
  OpenCV's samples); ``"classic"`` finds with ``findChessboardCorners`` only; ``"sb"`` returns the
  SB finder's own sub-pixel estimate unrefined (on synthetic views it is several times less
  accurate than ``cornerSubPix``: median 0.27 px against 0.022 px); ``"opencv-sample"`` is
  exactly OpenCV's ``samples/cpp/calibration.cpp`` (fixed 11x11 half-window), to reproduce
  results published with it.
* circle grids: ``cv2.findCirclesGrid`` (blob centroids) with a blob detector sized to the image.
* aprilgrid: ``cv2.aruco.ArucoDetector`` with the 36h11 family and Kalibr's two-bit tag border,
  then ``cornerSubPix`` on the tag corners (where the corner squares make X-junctions).

Canonical ids for chessboards and circle grids. OpenCV reports the grid in an order that depends on
the view (the start corner may be any corner the pattern's symmetry allows, and a square grid may
come transposed). The order is replaced by the board's own ids as follows:

1. every symmetry of the board's point grid (turns and mirrors that map the grid onto itself) is a
   candidate assignment; mirrored ones (a board seen from the back, which a camera in front of an
   opaque board cannot see) are dropped by the sign of the homography's Jacobian;
2. chessboards: the printed colouring (top-left square black) decides between candidates that it
   tells apart, i.e. between the two 180-degree turns when squares across + down is odd;
3. what is left is truly ambiguous in the image (symmetric colouring, circle grids); the candidate
   whose board +x axis points most nearly along image +u (board upright in the image) is kept.

So one physical corner always gets the same id whenever the board's print can tell it apart.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import DetectionError, InputError
from .targets import (
    APRILGRID_BORDER_BITS,
    APRILGRID_DICTIONARY,
    AprilGridTarget,
    CharucoTarget,
    ChessboardTarget,
    CirclesTarget,
    Target,
)

METHODS = ("auto", "sb", "classic", "opencv-sample")

#: aprilgrid corners that cornerSubPix moves further than this (pixels) are dropped
MAX_SUBPIX_SHIFT_PX = 2.0


@dataclass(frozen=True)
class Detection:
    """Target points found in one image.

    ``ids`` (N,) int64 board point ids (see ``Target.corners``), ``q`` (N, 2) float64 pixels
    (pixel (0, 0) = centre of the top-left pixel), ``p_board`` (N, 3) float64 metres.
    ``rejected`` (K,) int64: ids of the corners the finder reported but the grid check dropped
    (not where their neighbours put them, :func:`_grid_outliers`), sorted; not in ``ids``.
    """

    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray
    rejected: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def __len__(self) -> int:
        return int(self.ids.shape[0])

    @staticmethod
    def empty() -> Detection:
        """The detection of nothing."""
        return Detection(np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros((0, 3)))


def detect(target: Target, image: np.ndarray, *, method: str = "auto") -> Detection:
    """Find ``target`` in ``image`` ((H, W) or (H, W, 3) BGR, uint8 or uint16).

    Returns the points found, sorted by id, or an empty detection. ``method`` chooses the
    chessboard detector (``"auto"``, ``"sb"``, ``"classic"``, ``"opencv-sample"``, see the module
    docstring); other targets take ``"auto"``.
    """
    if method not in METHODS:
        raise InputError(f"detection method {method!r} is unknown; use one of {', '.join(METHODS)}")
    if method != "auto" and not isinstance(target, ChessboardTarget):
        raise InputError(f"detection method {method!r} applies to chessboards only; use 'auto' for {target.type}")
    gray = as_gray(image)
    if isinstance(target, CharucoTarget):
        return _sorted(_detect_charuco(target, gray))
    if isinstance(target, ChessboardTarget):
        found = _detect_chessboard(target, gray, method=method)
        if found is None:
            return Detection.empty()
        bad = np.isnan(found[:, 0])
        if bad.any():
            # ids from the grid as found, then without the points that did not fit
            fill = found.copy()
            fill[bad] = _apply_h(_homography(target.corners()[1][~bad, :2], found[~bad]), target.corners()[1][bad, :2])
            d = _canonical(target, gray, fill)
            return _sorted(Detection(d.ids[~bad], d.q[~bad], d.p_board[~bad], np.sort(d.ids[bad])))
        return _sorted(_canonical(target, gray, found))
    if isinstance(target, CirclesTarget):
        found = _detect_circles(target, gray)
        return Detection.empty() if found is None else _sorted(_canonical(target, gray, found))
    if isinstance(target, AprilGridTarget):
        return _sorted(_detect_aprilgrid(target, gray))
    raise InputError(f"no detector for target type {type(target).__name__}")


def detect_or_raise(target: Target, image: np.ndarray, what: str, *, method: str = "auto") -> Detection:
    """As :func:`detect`, but raise :class:`DetectionError` naming ``what`` (e.g. the file) when
    nothing is found."""
    d = detect(target, image, method=method)
    if len(d) == 0:
        hint = ""
        if isinstance(target, ChessboardTarget):
            hint = (
                f"; looked for {target.inner[0]}x{target.inner[1]} inner corners "
                f"({target.squares[0]}x{target.squares[1]} squares) - squares are counted: "
                "a 9x6 inner-corner board is chessboard:10x7"
            )
        elif isinstance(target, CirclesTarget):
            hint = f"; looked for all {target.points[0]}x{target.points[1]} circles (the whole grid must be visible)"
        raise DetectionError(f"{what}: no {target.describe()} found{hint}")
    return d


def as_gray(image: np.ndarray) -> np.ndarray:
    """The 8-bit grey image (H, W) uint8 of a grey or BGR uint8 / uint16 image."""
    import cv2

    a = np.asarray(image)
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    if a.dtype != np.uint8:
        raise InputError(f"image must be uint8 or uint16, got {a.dtype}; convert it before detection")
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY if a.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if a.ndim != 2 or min(a.shape) < 8:
        raise InputError(f"image must be (H, W) grey or (H, W, 3) BGR of at least 8x8, got shape {a.shape}")
    return np.ascontiguousarray(a)


# ---------------------------------------------------------------------------------------------


def _sorted(d: Detection) -> Detection:
    order = np.argsort(d.ids, kind="stable")
    return Detection(d.ids[order], d.q[order], d.p_board[order], d.rejected)


def _make(target: Target, ids: np.ndarray, q: np.ndarray) -> Detection:
    all_ids, p = target.corners()
    ids = np.asarray(ids, dtype=np.int64).ravel()
    return Detection(ids, np.asarray(q, dtype=np.float64).reshape(-1, 2), p[np.searchsorted(all_ids, ids)])


# OpenCV detector objects are built once per target and thread: capture threads may detect at once
_LOCAL = threading.local()


def _detectors() -> dict[Any, Any]:
    if not hasattr(_LOCAL, "detectors"):
        _LOCAL.detectors = {}
    return _LOCAL.detectors


def _charuco_detector(target: CharucoTarget) -> Any:
    import cv2

    cache = _detectors()
    if target not in cache:
        params = cv2.aruco.DetectorParameters()
        charuco = cv2.aruco.CharucoParameters()
        charuco.tryRefineMarkers = True
        cache[target] = cv2.aruco.CharucoDetector(target.board(), charuco, params)
    return cache[target]


def _detect_charuco(target: CharucoTarget, gray: np.ndarray) -> Detection:
    corners, ids, _, _ = _charuco_detector(target).detectBoard(gray)
    if ids is None or corners is None or len(ids) == 0:
        return Detection.empty()
    return _make(target, np.asarray(ids).ravel(), np.asarray(corners, dtype=np.float64).reshape(-1, 2))


def _detect_chessboard(target: ChessboardTarget, gray: np.ndarray, *, method: str) -> np.ndarray | None:
    """Grid points (M, 2) in OpenCV's order, or None; a point that does not fit its neighbours
    (see :func:`_grid_outliers`) is NaN."""
    import cv2

    pattern = target.inner
    results = []
    if method in ("auto", "sb"):
        # SB's ACCURACY mode only sharpens its own estimate, which "auto" replaces by cornerSubPix;
        # its EXHAUSTIVE mode costs 3x and found fewer of the OpenCV stereo images (25 of 26)
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | (cv2.CALIB_CB_ACCURACY if method == "sb" else 0)
        ok, found = cv2.findChessboardCornersSB(gray, pattern, flags=flags)
        if ok:
            q = np.asarray(found, dtype=np.float64).reshape(-1, 2)
            results.append(q if method == "sb" else _refine_corners(gray, q, pattern))
    # the classic finder also takes boards that the SB finder misses (strong blur, low contrast),
    # and stands in when the SB finder put a corner off the grid (it does, rarely, at the border)
    if method == "classic" or (method == "auto" and (not results or _grid_outliers(results[0], pattern).any())):
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, found = cv2.findChessboardCorners(gray, pattern, flags=flags)
        if ok:
            results.append(_refine_corners(gray, np.asarray(found, dtype=np.float64).reshape(-1, 2), pattern))
    if method == "opencv-sample":
        # exactly OpenCV's samples/cpp/calibration.cpp: its 11x11 half-window reaches past the
        # neighbouring corners on small squares, which is why its RMS is about 0.4 px on the
        # OpenCV stereo images where "auto" reaches 0.25; kept to reproduce published results
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_FAST_CHECK | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, found = cv2.findChessboardCorners(gray, pattern, flags=flags)
        if not ok:
            return None
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
        return np.asarray(cv2.cornerSubPix(gray, found, (11, 11), (-1, -1), criteria), np.float64).reshape(-1, 2)
    if not results:
        return None
    masks = [_grid_outliers(q, pattern) for q in results]
    best = int(np.argmin([m.sum() for m in masks]))
    q = results[best].copy()
    q[masks[best]] = np.nan
    return q


def _refine_corners(gray: np.ndarray, q: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """``cornerSubPix`` of grid points q (M, 2), the window under half the smallest square (px)."""
    import cv2

    step = _grid_step(q, pattern)
    half = int(max(2, min(11, math.floor(0.45 * step))))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    refined = cv2.cornerSubPix(gray, q.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
    return np.asarray(refined, dtype=np.float64).reshape(-1, 2)


#: a grid point further than this fraction of the local grid step from where its neighbours put
#: it is taken for a wrong corner (the OpenCV stereo images, k1 = -0.27, reach 0.15 at the border;
#: a corner the SB finder put on a square's edge was 0.26)
GRID_OUTLIER_STEP = 0.2


def _grid_outliers(q: np.ndarray, pattern: tuple[int, int]) -> np.ndarray:
    """Mask (M,) of grid points that their neighbours do not predict.

    Each point of the row-major (cols, rows) grid is predicted from the other points of the 5 x 5
    grid block around it twice: by their homography (exact for a pinhole view, whatever the
    perspective) and by their least-squares quadratic map of the grid indices (which follows the
    curvature of a fisheye: on rendered views of a 200° Kannala–Brandt lens, boards 55-80° off axis
    fit the homography to 0.30 of a step, the quadratic to 0.09). A point is an outlier when it is
    further than GRID_OUTLIER_STEP local steps from both predictions.
    """
    import cv2

    cols, rows = pattern
    g = q.reshape(rows, cols, 2)
    out = np.zeros((rows, cols), dtype=bool)
    for r in range(rows):
        for c in range(cols):
            r0, r1 = max(0, min(r - 2, rows - 5)), min(rows, max(r + 3, 5))
            c0, c1 = max(0, min(c - 2, cols - 5)), min(cols, max(c + 3, 5))
            jj, ii = np.mgrid[r0:r1, c0:c1]
            others = ~((jj == r) & (ii == c))
            if others.sum() < 6 or min(r1 - r0, c1 - c0) < 2:
                continue
            src = np.column_stack([ii[others], jj[others]]).astype(np.float64)
            dst = g[jj[others], ii[others]]
            h, _ = cv2.findHomography(src, dst, 0)
            if h is None:
                continue
            pred = _apply_h(h, np.array([[c, r]], dtype=np.float64))[0]
            steps = np.linalg.norm(_apply_h(h, np.array([[c + 1.0, r], [c, r + 1.0]])) - pred, axis=1)
            if np.linalg.norm(g[r, c] - pred) <= GRID_OUTLIER_STEP * steps.min():
                continue
            out[r, c] = _quadratic_miss(src - [c, r], dst, g[r, c])
    return out.ravel()


def _quadratic_miss(x: np.ndarray, dst: np.ndarray, point: np.ndarray) -> bool:
    """True when ``point`` (2,) is further than GRID_OUTLIER_STEP local steps from the quadratic
    map u(x) = a + B x + quadratic terms fitted to grid offsets ``x`` (K, 2) -> pixels ``dst`` (K, 2)
    and evaluated at offset 0; the local steps are the columns of B."""
    a = np.column_stack([np.ones(len(x)), x[:, 0], x[:, 1], x[:, 0] ** 2, x[:, 0] * x[:, 1], x[:, 1] ** 2])
    if len(x) < 9 or np.linalg.matrix_rank(a) < 6:
        return True  # too few neighbours for a quadratic: the homography's verdict stands
    coef, *_ = np.linalg.lstsq(a, dst, rcond=None)
    step = float(np.linalg.norm(coef[1:3], axis=1).min())
    return bool(np.linalg.norm(point - coef[0]) > GRID_OUTLIER_STEP * step)


def _grid_step(q: np.ndarray, pattern: tuple[int, int]) -> float:
    """Smallest distance (px) between neighbouring grid points of a row-major (cols, rows) grid."""
    cols, rows = pattern
    g = q.reshape(rows, cols, 2)
    d = [np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel(), np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel()]
    return float(np.min(np.concatenate(d)))


def _blob_detector(min_area: float, max_area: float) -> Any:
    import cv2

    params = cv2.SimpleBlobDetector_Params()
    params.minArea = float(min_area)
    params.maxArea = float(max_area)
    params.minDistBetweenBlobs = 2.0
    return cv2.SimpleBlobDetector_create(params)


def _detect_circles(target: CirclesTarget, gray: np.ndarray) -> np.ndarray | None:
    import cv2

    cols, rows = target.points
    n = cols * rows
    flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID
    # a disc of diameter < spacing covers < pi/4 of its cell; cells tile at most the image
    broad = _blob_detector(8.0, gray.size / n)
    ok, q = cv2.findCirclesGrid(gray, (cols, rows), flags=flags, blobDetector=broad)
    if not ok:
        # small dark blobs that are not discs of the grid (print, text, dirt) can break the grid
        # search: keep only blobs of at least half the area of the n-th largest one
        sizes = sorted((k.size for k in broad.detect(gray)), reverse=True)
        if len(sizes) <= n:
            return None
        min_area = 0.5 * math.pi * (0.5 * sizes[n - 1]) ** 2
        narrow = _blob_detector(min_area, gray.size / n)
        ok, q = cv2.findCirclesGrid(gray, (cols, rows), flags=flags, blobDetector=narrow)
        if not ok:
            return None
    return np.asarray(q, dtype=np.float64).reshape(-1, 2)


def _aruco_detector() -> Any:
    import cv2

    key = "aprilgrid"
    cache = _detectors()
    if key not in cache:
        params = cv2.aruco.DetectorParameters()
        params.markerBorderBits = APRILGRID_BORDER_BITS
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_NONE
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, APRILGRID_DICTIONARY))
        cache[key] = cv2.aruco.ArucoDetector(dictionary, params)
    return cache[key]


def _detect_aprilgrid(target: AprilGridTarget, gray: np.ndarray) -> Detection:
    import cv2

    quads, tag_ids, _ = _aruco_detector().detectMarkers(gray)
    if tag_ids is None or len(tag_ids) == 0:
        return Detection.empty()
    tag_ids = np.asarray(tag_ids).ravel()
    quads = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    n_tags = target.tagCols * target.tagRows
    unique, counts = np.unique(tag_ids, return_counts=True)
    # an id seen twice means a stray tag in view: neither copy can be trusted
    keep = (tag_ids < n_tags) & np.isin(tag_ids, unique[counts == 1])
    tag_ids, quads = tag_ids[keep], quads[keep]
    if tag_ids.size == 0:
        return Detection.empty()
    # OpenCV's corner 0 is the top-left of its marker image; Kalibr prints the marker turned by
    # 180 degrees, so OpenCV's corner k is the board's corner (k + 2) mod 4 of (TL, TR, BR, BL)
    quads = np.roll(quads, 2, axis=1)
    ids = target.tag_corner_ids(tag_ids).ravel()
    q = _predict_tag_corners(target, tag_ids, quads).reshape(-1, 2)
    side = np.linalg.norm(np.diff(quads, axis=1, append=quads[:, :1]), axis=-1).min()
    # the window must stay inside the corner square and the tag's two-bit border
    room = side * min(target.tagSpacing, 2.0 / 10.0)
    half = int(max(2, min(11, math.floor(0.8 * room))))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    h, w = gray.shape
    inside = (q[:, 0] >= half + 1) & (q[:, 0] <= w - half - 2) & (q[:, 1] >= half + 1) & (q[:, 1] <= h - half - 2)
    ids, q = ids[inside], q[inside]
    if ids.size == 0:
        return Detection.empty()
    refined = cv2.cornerSubPix(gray, q.astype(np.float32).reshape(-1, 1, 2), (half, half), (-1, -1), criteria)
    refined = np.asarray(refined, dtype=np.float64).reshape(-1, 2)
    # a corner that the refinement dragged far from the tag's quad locked onto something else
    # (as Kalibr, which drops points moved by more than its maxSubpixDisplacement)
    stayed = np.linalg.norm(refined - q, axis=1) <= MAX_SUBPIX_SHIFT_PX
    return _make(target, ids[stayed], refined[stayed])


def _predict_tag_corners(target: AprilGridTarget, tag_ids: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Start points (K, 4, 2) for the corner refinement of the tags found.

    OpenCV's quad corners of these tags lie pixels off (the corner squares touch the tag border and
    bend its contour), but symmetrically, so a quad's mean is a good tag centre. Each tag's corners
    are predicted by the homography through the centres of its nearest found tags (local, so that
    lens distortion matters little); with fewer than 4 tags the quads are used as they are.
    """
    import cv2

    centres_q = quads.mean(axis=1)
    half = 0.5 * target.tagSize
    centres_b = target.tag_origin(tag_ids) + half
    if len(tag_ids) < 4:
        return quads
    out = quads.copy()
    offsets = np.array([[-half, -half], [half, -half], [half, half], [-half, half]])
    order = np.argsort(np.linalg.norm(centres_b[:, None] - centres_b[None], axis=-1), axis=1)
    for k in range(len(tag_ids)):
        near = order[k, : min(9, len(tag_ids))]
        pb = centres_b[near]
        # four or more centres not on one line fix a homography
        if np.linalg.matrix_rank(pb - pb.mean(axis=0), tol=1e-3 * target.pitch) < 2:
            continue
        h, _ = cv2.findHomography(pb, centres_q[near], 0)
        if h is not None:
            out[k] = _apply_h(h, centres_b[k] + offsets)
    return out


# ---------------------------------------------------------------------------------------------
# canonical ids for grids without codes (see the module text)
# ---------------------------------------------------------------------------------------------

_D4 = [
    np.array(m, dtype=np.float64)
    for m in (
        [[1, 0], [0, 1]], [[-1, 0], [0, -1]], [[0, -1], [1, 0]], [[0, 1], [-1, 0]],
        [[-1, 0], [0, 1]], [[1, 0], [0, -1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]],
    )
]


def _grid_symmetries(p: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Symmetries of the point set p (M, 2): (A 2x2, permutation perm) with A(p - c) + c = p[perm]."""
    c = 0.5 * (p.min(axis=0) + p.max(axis=0))
    scale = float(np.ptp(p, axis=0).max()) or 1.0
    out = []
    for a in _D4:
        moved = (p - c) @ a.T + c
        d = np.linalg.norm(moved[:, None, :] - p[None, :, :], axis=-1)
        perm = np.argmin(d, axis=1)
        if np.all(d[np.arange(len(p)), perm] < 1e-9 * scale) and len(np.unique(perm)) == len(p):
            out.append((a, perm))
    return out


def _homography(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Least-squares homography (3x3) mapping board points p (N, 2) to pixels q (N, 2)."""
    import cv2

    h, _ = cv2.findHomography(p.astype(np.float64), q.astype(np.float64), 0)
    if h is None:
        raise DetectionError("detected grid points are degenerate (no homography)")
    return h


def _apply_h(h: np.ndarray, p: np.ndarray) -> np.ndarray:
    x = np.column_stack([p, np.ones(len(p))]) @ h.T
    return x[:, :2] / x[:, 2:3]


def _jacobian(h: np.ndarray, x: np.ndarray) -> np.ndarray:
    """d(u, v)/d(x, y) (2x2) of homography h at board point x (2,)."""
    w = h[2, 0] * x[0] + h[2, 1] * x[1] + h[2, 2]
    u = _apply_h(h, x[None])[0]
    return (h[:2, :2] - np.outer(u, h[2, :2])) / w


def _sample(gray: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Bilinear grey levels at pixels q (N, 2), clamped to the image."""
    h, w = gray.shape
    u = np.clip(q[:, 0], 0, w - 1.000001)
    v = np.clip(q[:, 1], 0, h - 1.000001)
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    g = gray.astype(np.float64)
    return (
        g[v0, u0] * (1 - fu) * (1 - fv) + g[v0, u0 + 1] * fu * (1 - fv)
        + g[v0 + 1, u0] * (1 - fu) * fv + g[v0 + 1, u0 + 1] * fu * fv
    )


def _canonical(target: Target, gray: np.ndarray, q_naive: np.ndarray) -> Detection:
    """Ids for grid points q_naive (M, 2) in OpenCV's order (see the module text)."""
    ids_all, p3 = target.corners()
    p = p3[:, :2]
    centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
    candidates = []
    for a, perm in _grid_symmetries(p):
        h = _homography(p[perm], q_naive)
        jac = _jacobian(h, centre)
        if np.linalg.det(jac) <= 0:
            continue  # mirrored: the board would be seen from its back
        candidates.append((a, perm, h, jac))
    if not candidates:
        return Detection.empty()
    if isinstance(target, ChessboardTarget) and len(candidates) > 1:
        candidates = _by_colour(target, gray, candidates)

    def tilt(c: tuple[Any, ...]) -> float:
        x_axis = c[3][:, 0]
        return abs(math.atan2(x_axis[1], x_axis[0]))

    a, perm, _, _ = min(candidates, key=tilt)
    return Detection(ids_all[perm].copy(), q_naive.copy(), p3[perm].copy())


def _by_colour(target: ChessboardTarget, gray: np.ndarray, candidates: list) -> list:
    """Keep the candidates whose homography puts black squares on dark image areas."""
    nx, ny = target.squares
    j, i = np.mgrid[0:ny, 0:nx]
    centres = np.column_stack([(i.ravel() + 0.5) * target.square, (j.ravel() + 0.5) * target.square])
    black = target.square_is_black(i.ravel(), j.ravel())
    sign = np.where(black, 1.0, -1.0)
    scores = []
    for _, _, h, _ in candidates:
        g = _sample(gray, _apply_h(h, centres))
        scores.append(float(np.sum(sign * (g.mean() - g))))
    best = max(scores)
    # colour-preserving candidates score alike; a colour-swapping one scores about -best
    return [c for c, s in zip(candidates, scores) if s >= 0.5 * best]


__all__ = ["METHODS", "Detection", "as_gray", "detect", "detect_or_raise"]
