"""Find a target's points in an image, with sub-pixel refinement and canonical ids.

``detect`` returns an EMPTY :class:`Detection` when nothing is found; callers decide what that
means (``detect_or_raise`` raises :class:`~rigcal.calib.errors.DetectionError`).

Methods per target type:

* ChArUco: ``cv2.aruco.CharucoDetector.detectBoard`` (markers, then corners interpolated and
  refined by OpenCV with ``cornerSubPix``); partial boards count, ids are OpenCV's corner ids.
* chessboard: ``method="auto"`` finds the grid with the classic ``cv2.findChessboardCorners`` (its
  fast check on) and refines every corner with ``cv2.cornerSubPix``, the window scaled to the
  square size in pixels (half-size at most 11, as in OpenCV's samples); where that finds nothing
  or a corner off the grid (the grid check, :func:`_grid_outliers`), the SB finder
  ``cv2.findChessboardCornersSB``, refined alike, and then the classic finder without its fast
  check decide; the :class:`Detection` names the finder kept (``finder``). ``"classic"`` finds
  with ``findChessboardCorners`` only; ``"sb"`` returns the SB finder's own sub-pixel estimate
  unrefined (on synthetic views it is several times less accurate than ``cornerSubPix``: median
  0.27 px against 0.022 px); ``"opencv-sample"`` is exactly OpenCV's
  ``samples/cpp/calibration.cpp`` (fixed 11x11 half-window), to reproduce results published with it.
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

import functools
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
#: the chessboard finders a Detection names: ``classic`` (``cv2.findChessboardCorners``), ``sb``
#: (``cv2.findChessboardCornersSB``)
FINDERS = ("classic", "sb")

#: aprilgrid corners that cornerSubPix moves further than this (pixels) are dropped
MAX_SUBPIX_SHIFT_PX = 2.0


@dataclass(frozen=True)
class Detection:
    """Target points found in one image.

    ``ids`` (N,) int64 board point ids (see ``Target.corners``), ``q`` (N, 2) float64 pixels
    (pixel (0, 0) = centre of the top-left pixel), ``p_board`` (N, 3) float64 metres.
    ``rejected`` (K,) int64: ids of the corners the finder reported but the grid check dropped
    (not where their neighbours put them, :func:`_grid_outliers`), sorted; not in ``ids``.
    ``finder``: which chessboard finder gave the corners (:data:`FINDERS`), "" for other targets
    and for an empty detection.
    """

    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray
    rejected: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    finder: str = ""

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
        found, finder = _detect_chessboard(target, gray, method=method)
        if found is None:
            return Detection.empty()
        bad = np.isnan(found[:, 0])
        if bad.any():
            # ids from the grid as found, then without the points that did not fit
            fill = found.copy()
            fill[bad] = _apply_h(_homography(target.corners()[1][~bad, :2], found[~bad]), target.corners()[1][bad, :2])
            d = _canonical(target, gray, fill)
            return _sorted(Detection(d.ids[~bad], d.q[~bad], d.p_board[~bad], np.sort(d.ids[bad]), finder))
        d = _canonical(target, gray, found)
        return _sorted(Detection(d.ids, d.q, d.p_board, d.rejected, finder if len(d) else ""))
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
    return Detection(d.ids[order], d.q[order], d.p_board[order], d.rejected, d.finder)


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


def _detect_chessboard(target: ChessboardTarget, gray: np.ndarray, *, method: str) -> tuple[np.ndarray | None, str]:
    """Grid points (M, 2) in OpenCV's order, or None, and the finder that gave them (:data:`FINDERS`);
    a point that does not fit its neighbours (see :func:`_grid_outliers`) is NaN.

    ``auto`` tries the classic finder first (with its fast check, which turns down a view without
    a board in a millisecond), refines its corners and keeps them when the grid check finds no
    corner off the grid; otherwise the SB finder (refined alike) decides, and when it too finds
    nothing or a corner off the grid, the classic finder without the fast check is tried; of what
    was found, the grid with the fewest corners off it is kept (the SB finder's on a tie).
    """
    import cv2

    pattern = target.inner
    classic_flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    if method == "opencv-sample":
        # exactly OpenCV's samples/cpp/calibration.cpp: its 11x11 half-window reaches past the
        # neighbouring corners on small squares, which is why its RMS is about 0.4 px on the
        # OpenCV stereo images where "auto" reaches 0.25; kept to reproduce published results
        ok, found = cv2.findChessboardCorners(gray, pattern, flags=classic_flags | cv2.CALIB_CB_FAST_CHECK)
        if not ok:
            return None, ""
        criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
        q = cv2.cornerSubPix(gray, found, (11, 11), (-1, -1), criteria)
        return np.asarray(q, np.float64).reshape(-1, 2), "classic"

    def classic(flags: int) -> np.ndarray | None:
        ok, found = cv2.findChessboardCorners(gray, pattern, flags=flags)
        return _refine_corners(gray, np.asarray(found, dtype=np.float64).reshape(-1, 2), pattern) if ok else None

    results: list[tuple[np.ndarray, str, np.ndarray]] = []  # (points, finder, outlier mask)

    def keep(q: np.ndarray | None, finder: str) -> bool:
        """Add a finder's grid; True when no corner of it is off the grid."""
        if q is None:
            return False
        results.append((q, finder, _grid_outliers(q, pattern)))
        return not results[-1][2].any()

    if method == "classic":
        keep(classic(classic_flags), "classic")
    elif method == "sb":
        # the SB finder's own sub-pixel estimate, sharpened by its ACCURACY mode, unrefined
        sb_flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_ACCURACY
        ok, found = cv2.findChessboardCornersSB(gray, pattern, flags=sb_flags)
        keep(np.asarray(found, dtype=np.float64).reshape(-1, 2) if ok else None, "sb")
    else:
        first = classic(classic_flags | cv2.CALIB_CB_FAST_CHECK)
        if not keep(first, "classic"):
            # SB's ACCURACY mode only sharpens its own estimate, which cornerSubPix replaces; its
            # EXHAUSTIVE mode costs 3x and found fewer of the OpenCV stereo images (25 of 26)
            ok, found = cv2.findChessboardCornersSB(gray, pattern, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            sb = _refine_corners(gray, np.asarray(found, dtype=np.float64).reshape(-1, 2), pattern) if ok else None
            # the classic finder also takes boards that the SB finder misses (strong blur, low
            # contrast) where its fast check turned them down
            if not keep(sb, "sb") and first is None:
                keep(classic(classic_flags), "classic")
            results.sort(key=lambda r: r[1] != "sb")  # the SB finder's grid first: it wins a tie
    if not results:
        return None, ""
    q, finder, mask = min(results, key=lambda r: int(r[2].sum()))
    q = q.copy()
    q[mask] = np.nan
    return q, finder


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
    further than GRID_OUTLIER_STEP local steps from both predictions. The homographies of all
    points are fitted at once (:func:`_block_homographies`); the quadratic is fitted only for the
    points the homography does not predict.
    """
    cols, rows = pattern
    g = q.reshape(rows, cols, 2)
    bh, bw = min(rows, 5), min(cols, 5)
    if bh * bw - 1 < 6 or min(bh, bw) < 2:
        return np.zeros(rows * cols, dtype=bool)
    r, c = np.mgrid[0:rows, 0:cols]
    r, c = r.ravel(), c.ravel()
    r0 = np.clip(r - 2, 0, rows - bh)  # the block's first row and column, inside the grid
    c0 = np.clip(c - 2, 0, cols - bw)
    jj, ii = np.mgrid[0:bh, 0:bw]
    jj, ii = r0[:, None] + jj.ravel(), c0[:, None] + ii.ravel()  # (M, bh * bw) grid indices
    others = ~((jj == r[:, None]) & (ii == c[:, None]))
    k = bh * bw - 1
    jj, ii = jj[others].reshape(-1, k), ii[others].reshape(-1, k)
    src = np.stack([ii, jj], axis=-1).astype(np.float64)  # (M, K, 2)
    dst = g[jj, ii]  # (M, K, 2)
    h = _block_homographies(src, dst)
    at = np.stack([np.stack([c, r], -1), np.stack([c + 1, r], -1), np.stack([c, r + 1], -1)], 1).astype(np.float64)
    x = at @ h[:, :, :2].transpose(0, 2, 1) + h[:, None, :, 2]
    pred = x[..., :2] / x[..., 2:3]  # (M, 3, 2): the point and its two neighbours, predicted
    steps = np.linalg.norm(pred[:, 1:] - pred[:, :1], axis=-1).min(axis=1)
    miss = np.linalg.norm(q - pred[:, 0], axis=1) > GRID_OUTLIER_STEP * steps
    miss &= np.all(np.isfinite(h.reshape(len(h), -1)), axis=1)  # no homography: no verdict
    out = np.zeros(rows * cols, dtype=bool)
    for m in np.flatnonzero(miss):
        out[m] = _quadratic_miss(src[m] - [c[m], r[m]], dst[m], q[m])
    return out


def _block_homographies(src: np.ndarray, dst: np.ndarray, iterations: int = 2) -> np.ndarray:
    """Homographies (M, 3, 3), h33 = 1, each mapping grid points src[m] (K, 2) to pixels dst[m]
    (K, 2), all M at once: as ``cv2.findHomography(src, dst, 0)`` fits them, the normalised DLT
    (Hartley and Zisserman, alg. 4.2) refined by Gauss-Newton on the pixel distances (OpenCV
    refines by Levenberg-Marquardt to the same least-squares optimum: their predictions agree to
    1e-4 px on the OpenCV stereo images). A block whose fit is degenerate gives NaN."""

    def normaliser(p: np.ndarray) -> np.ndarray:
        mean = p.mean(axis=1)
        scale = np.sqrt(2.0) / np.maximum(np.linalg.norm(p - mean[:, None], axis=-1).mean(axis=1), 1e-12)
        t = np.zeros((len(p), 3, 3))
        t[:, 0, 0] = t[:, 1, 1] = scale
        t[:, :2, 2] = -scale[:, None] * mean
        t[:, 2, 2] = 1.0
        return t

    ts, td = normaliser(src), normaliser(dst)
    a = src * ts[:, None, 0, 0, None] + ts[:, None, :2, 2]  # the normalisers only scale and shift
    b = dst * td[:, None, 0, 0, None] + td[:, None, :2, 2]
    m, k = src.shape[:2]
    x, y, u, v = a[..., 0], a[..., 1], b[..., 0], b[..., 1]
    one, zero = np.ones((m, k)), np.zeros((m, k))
    rows_u = np.stack([x, y, one, zero, zero, zero, -u * x, -u * y, -u], -1)
    rows_v = np.stack([zero, zero, zero, x, y, one, -v * x, -v * y, -v], -1)
    design = np.concatenate([rows_u, rows_v], axis=1)  # (M, 2K, 9)
    _, vecs = np.linalg.eigh(design.transpose(0, 2, 1) @ design)
    hn = vecs[:, :, 0].reshape(m, 3, 3)
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.linalg.inv(td) @ hn @ ts
        h = h / h[:, 2:3, 2:3]
        for _ in range(iterations):
            w = h[:, None, 2, 0] * src[..., 0] + h[:, None, 2, 1] * src[..., 1] + 1.0  # (M, K)
            pu = (h[:, None, 0, 0] * src[..., 0] + h[:, None, 0, 1] * src[..., 1] + h[:, None, 0, 2]) / w
            pv = (h[:, None, 1, 0] * src[..., 0] + h[:, None, 1, 1] * src[..., 1] + h[:, None, 1, 2]) / w
            sx, sy = src[..., 0] / w, src[..., 1] / w
            ju = np.stack([sx, sy, 1.0 / w, zero, zero, zero, -pu * sx, -pu * sy], -1)
            jv = np.stack([zero, zero, zero, sx, sy, 1.0 / w, -pv * sx, -pv * sy], -1)
            jac = np.concatenate([ju, jv], axis=1)  # (M, 2K, 8)
            res = np.concatenate([pu - dst[..., 0], pv - dst[..., 1]], axis=1)  # (M, 2K)
            jt = jac.transpose(0, 2, 1)
            step = np.linalg.solve(jt @ jac + 1e-12 * np.eye(8), jt @ res[..., None])[..., 0]
            h = h - np.concatenate([step, np.zeros((m, 1))], axis=1).reshape(m, 3, 3)
    h[~np.all(np.isfinite(h.reshape(m, -1)), axis=1)] = np.nan
    return h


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


@functools.lru_cache(maxsize=64)
def _target_symmetries(target: Target) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """:func:`_grid_symmetries` of the target's points, found once per target (read-only arrays)."""
    found = tuple(_grid_symmetries(target.corners()[1][:, :2]))
    for a, perm in found:
        a.flags.writeable = perm.flags.writeable = False
    return found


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

    def g(r: np.ndarray, c: np.ndarray) -> np.ndarray:  # the few pixels read, not the whole image, as float
        return gray[r, c].astype(np.float64)

    return (
        g(v0, u0) * (1 - fu) * (1 - fv) + g(v0, u0 + 1) * fu * (1 - fv)
        + g(v0 + 1, u0) * (1 - fu) * fv + g(v0 + 1, u0 + 1) * fu * fv
    )


def _canonical(target: Target, gray: np.ndarray, q_naive: np.ndarray) -> Detection:
    """Ids for grid points q_naive (M, 2) in OpenCV's order (see the module text)."""
    ids_all, p3 = target.corners()
    p = p3[:, :2]
    centre = 0.5 * (p.min(axis=0) + p.max(axis=0))
    candidates = []
    for a, perm in _target_symmetries(target):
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
