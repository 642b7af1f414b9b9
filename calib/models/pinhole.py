"""Pinhole camera with OpenCV's lens distortion, numerically identical to ``cv2.projectPoints``.

The model is the one of the OpenCV calib3d documentation ("Camera Calibration and 3D
Reconstruction", detailed description): with normalised coordinates x' = X/Z, y' = Y/Z and
r² = x'² + y'²,

    x'' = x' (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
          + 2 p1 x'y' + p2 (r² + 2x'²) + s1 r² + s2 r⁴                       (D1)
    y'' = y' (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
          + p1 (r² + 2y'²) + 2 p2 x'y' + s3 r² + s4 r⁴                       (D2)
    u = fx x'' + cx,   v = fy y'' + cy                                       (D3)

which for k1..k3 alone is the polynomial radial model of seed 000 §10.4 (κ1..κ3). The tilted
sensor terms (τx, τy) are not part of this model.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..errors import ModelInputError
from .base import CameraModel, as_points, register_model

#: Every distortion term, in the order of OpenCV's distCoeffs vector.
OPENCV_TERMS: tuple[str, ...] = ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6", "s1", "s2", "s3", "s4")
_INDEX = {n: i for i, n in enumerate(OPENCV_TERMS)}
_LINEAR = ("fx", "fy", "cx", "cy")
#: Terms that only exist together (OpenCV switches them on and off as one group).
_GROUPS: tuple[tuple[str, ...], ...] = (("p1", "p2"), ("k4", "k5", "k6"), ("s1", "s2", "s3", "s4"))

#: Newton on the normalised plane: iterations, and the residual accepted as converged.
_NEWTON_ITERATIONS = 40
UNPROJECT_TOLERANCE = 1e-12


def check_distortion_terms(terms: Iterable[str]) -> tuple[str, ...]:
    """Validate a set of distortion terms and return it as a tuple in OpenCV order.

    Allowed: the radial terms as a prefix of (k1, k2, k3), optionally with the tangential pair
    (p1, p2), the rational triple (k4, k5, k6) and the thin-prism quadruple (s1, s2, s3, s4):
    every set that OpenCV's calibration flags can express. The terms must already be listed in
    OpenCV order (k1 k2 p1 p2 k3 k4 k5 k6 s1 s2 s3 s4) so that the parameter vector is unambiguous.
    """
    terms = tuple(str(t) for t in terms)
    unknown = [t for t in terms if t not in _INDEX]
    if unknown:
        raise ModelInputError(
            f"pinhole-opencv distortion: unknown term(s) {unknown}; known terms are {' '.join(OPENCV_TERMS)}"
        )
    if len(set(terms)) != len(terms):
        raise ModelInputError(f"pinhole-opencv distortion: terms repeated in {list(terms)}")
    ordered = tuple(sorted(terms, key=_INDEX.__getitem__))
    if ordered != terms:
        raise ModelInputError(
            f"pinhole-opencv distortion terms must be in OpenCV order: got {list(terms)}, "
            f"write {list(ordered)}"
        )
    present = set(terms)
    radial = [k for k in ("k1", "k2", "k3") if k in present]
    if radial != ["k1", "k2", "k3"][: len(radial)]:
        raise ModelInputError(
            f"pinhole-opencv distortion: radial terms must be a prefix of k1 k2 k3, got {radial}; "
            "add the lower terms (OpenCV fixes a term at zero, it never skips one)"
        )
    for group in _GROUPS:
        n = sum(g in present for g in group)
        if 0 < n < len(group):
            raise ModelInputError(
                f"pinhole-opencv distortion: {' '.join(group)} exist only together, got "
                f"{[g for g in group if g in present]}"
            )
    return terms


def _coefficients(terms: Sequence[str], values: np.ndarray) -> np.ndarray:
    """The full OpenCV coefficient vector (12,) with the absent terms at zero."""
    c = np.zeros(len(OPENCV_TERMS))
    for t, v in zip(terms, values):
        c[_INDEX[t]] = v
    return c


def distort(xn: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Eqs. (D1, D2): normalised (N, 2) -> distorted normalised (N, 2), coefficients c (12,).

    The operations follow OpenCV's own order (cvProjectPoints2Internal) so that the results
    agree to the last few bits; a group of terms whose coefficients are all zero (tangential,
    rational, thin prism) is skipped, which leaves the result unchanged (it would add 0 or
    divide by 1).
    """
    x, y = xn[:, 0], xn[:, 1]
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    cdist = 1 + k1 * r2 + k2 * r4 + k3 * r6
    if k4 or k5 or k6:
        icdist2 = 1.0 / (1 + k4 * r2 + k5 * r4 + k6 * r6)
        xd = x * cdist * icdist2
        yd = y * cdist * icdist2
    else:
        xd = x * cdist
        yd = y * cdist
    if p1 or p2:
        a1 = 2 * x * y
        a2 = r2 + 2 * x * x
        a3 = r2 + 2 * y * y
        xd = xd + p1 * a1 + p2 * a2
        yd = yd + p1 * a3 + p2 * a1
    if s1 or s2 or s3 or s4:
        xd = xd + s1 * r2 + s2 * r4
        yd = yd + s3 * r2 + s4 * r4
    out = np.empty((x.shape[0], 2))
    out[:, 0], out[:, 1] = xd, yd
    return out


def distort_jacobians(xn: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eqs. (D1, D2) with derivatives: distorted (N, 2), d/d xn (N, 2, 2), d/d c (N, 2, 12)."""
    x, y = xn[:, 0], xn[:, 1]
    k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = c
    r2 = x * x + y * y
    r4 = r2 * r2
    r6 = r4 * r2
    num = 1 + k1 * r2 + k2 * r4 + k3 * r6
    den = 1 + k4 * r2 + k5 * r4 + k6 * r6
    iden = 1.0 / den
    radial = num * iden
    # d radial / d r²: quotient rule on num/den
    dradial = ((k1 + 2 * k2 * r2 + 3 * k3 * r4) - radial * (k4 + 2 * k5 * r2 + 3 * k6 * r4)) * iden
    dsx = s1 + 2 * s2 * r2  # d (s1 r² + s2 r⁴) / d r²
    dsy = s3 + 2 * s4 * r2
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x) + s1 * r2 + s2 * r4
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y + s3 * r2 + s4 * r4

    n = x.shape[0]
    J = np.empty((n, 2, 2))
    J[:, 0, 0] = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x + 2 * x * dsx
    J[:, 0, 1] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y + 2 * y * dsx
    J[:, 1, 0] = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y + 2 * x * dsy
    J[:, 1, 1] = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x + 2 * y * dsy

    Jc = np.zeros((n, 2, 12))
    xi, yi = x * iden, y * iden
    Jc[:, 0, 0], Jc[:, 1, 0] = xi * r2, yi * r2  # k1
    Jc[:, 0, 1], Jc[:, 1, 1] = xi * r4, yi * r4  # k2
    Jc[:, 0, 2], Jc[:, 1, 2] = 2 * x * y, r2 + 2 * y * y  # p1
    Jc[:, 0, 3], Jc[:, 1, 3] = r2 + 2 * x * x, 2 * x * y  # p2
    Jc[:, 0, 4], Jc[:, 1, 4] = xi * r6, yi * r6  # k3
    xr, yr = -x * radial * iden, -y * radial * iden  # d(x num/den)/d den
    Jc[:, 0, 5], Jc[:, 1, 5] = xr * r2, yr * r2  # k4
    Jc[:, 0, 6], Jc[:, 1, 6] = xr * r4, yr * r4  # k5
    Jc[:, 0, 7], Jc[:, 1, 7] = xr * r6, yr * r6  # k6
    Jc[:, 0, 8] = r2  # s1
    Jc[:, 0, 9] = r4  # s2
    Jc[:, 1, 10] = r2  # s3
    Jc[:, 1, 11] = r4  # s4
    return np.stack([xd, yd], axis=1), J, Jc


def undistort(xd: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Invert eqs. (D1, D2) by Newton's method: distorted normalised (N, 2) -> (N, 2), ok (N,).

    Newton starts at the distorted coordinates and uses the analytic 2x2 Jacobian, halving a
    step that does not reduce the residual. A point is ``ok`` when the residual reaches
    :data:`UNPROJECT_TOLERANCE` and the Jacobian at the solution has a positive determinant,
    i.e. the distortion is locally invertible and keeps its orientation there (inside the fold
    of a strong barrel distortion). Elsewhere the returned coordinates are NaN.
    """
    x = xd.copy()
    with np.errstate(all="ignore"):
        f, J, _ = distort_jacobians(x, c)
        res = f - xd
        err = np.hypot(res[:, 0], res[:, 1])
        # a few ulps of the coordinates: below it, rounding decides and Newton only wanders
        floor = 4e-16 * (1 + np.hypot(xd[:, 0], xd[:, 1]))
        idx = np.flatnonzero(~(err <= floor))
        for _ in range(_NEWTON_ITERATIONS):
            if idx.size == 0:
                break
            Ji, ri, xi, ei = J[idx], res[idx], x[idx], err[idx]
            det = Ji[:, 0, 0] * Ji[:, 1, 1] - Ji[:, 0, 1] * Ji[:, 1, 0]
            step = np.stack(
                [
                    -(Ji[:, 1, 1] * ri[:, 0] - Ji[:, 0, 1] * ri[:, 1]) / det,
                    -(-Ji[:, 1, 0] * ri[:, 0] + Ji[:, 0, 0] * ri[:, 1]) / det,
                ],
                axis=1,
            )
            alpha = np.ones(idx.size)
            for _halving in range(8):
                trial = xi + alpha[:, None] * step
                r_t = distort(trial, c) - xd[idx]
                err_t = np.hypot(r_t[:, 0], r_t[:, 1])
                worse = ~(err_t < ei)
                if not np.any(worse):
                    break
                alpha[worse] *= 0.5
            better = err_t < ei
            if not np.any(better):
                break
            moved = idx[better]
            x[moved] = trial[better]
            f_m, J_m, _ = distort_jacobians(x[moved], c)
            J[moved] = J_m
            res[moved] = f_m - xd[moved]
            err[moved] = np.hypot(res[moved, 0], res[moved, 1])
            idx = moved[~(err[moved] <= floor[moved])]
        det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
        ok = (err <= UNPROJECT_TOLERANCE) & (det > 0)
    x[~ok] = np.nan
    return x, ok


@register_model
class PinholeOpenCV(CameraModel):
    """Pinhole camera with OpenCV distortion: parameters ``fx fy cx cy`` (pixels) then the terms.

    ``distortion`` names the terms present (see :func:`check_distortion_terms`); absent terms
    are zero. Points with z <= 0 are behind the camera and project to NaN (OpenCV would
    project them through the centre); :meth:`unproject` returns NaN directions where the
    distortion cannot be inverted (see :func:`undistort`).
    """

    name = "pinhole-opencv"

    def __init__(
        self,
        image_size: tuple[int, int],
        params: np.ndarray,
        distortion: Sequence[str] = ("k1", "k2", "p1", "p2", "k3"),
    ) -> None:
        self._distortion = check_distortion_terms(distortion)
        super().__init__(image_size, params)
        if not (self._params[0] > 0 and self._params[1] > 0):
            raise ModelInputError(
                f"pinhole-opencv focal lengths must be positive pixels, got fx={self._params[0]}, "
                f"fy={self._params[1]}"
            )
        self._c = _coefficients(self._distortion, self._params[4:])
        self._dist_index = np.array([_INDEX[t] for t in self._distortion], dtype=int)

    # --- parameters -------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        return _LINEAR + self._distortion

    @property
    def distortion_names(self) -> tuple[str, ...]:
        return self._distortion

    def _replace(self, params: np.ndarray) -> PinholeOpenCV:
        return PinholeOpenCV(self.image_size, params, self._distortion)

    def options(self) -> dict[str, Any]:
        return {"distortion": list(self._distortion)}

    @classmethod
    def from_values(
        cls,
        image_size: tuple[int, int],
        values: dict[str, float],
        distortion: Sequence[str] | None = None,
        **options: Any,
    ) -> PinholeOpenCV:
        """Build from named values; ``distortion`` defaults to the terms among the keys (OpenCV order)."""
        if options:
            raise ModelInputError(f"pinhole-opencv has no option(s) {sorted(options)}; it takes 'distortion'")
        unknown = sorted(set(values) - set(_LINEAR) - set(OPENCV_TERMS))
        if unknown:
            raise ModelInputError(
                f"pinhole-opencv: unknown value(s) {unknown}; expected fx fy cx cy and "
                f"distortion terms among {' '.join(OPENCV_TERMS)}"
            )
        if distortion is None:
            distortion = tuple(t for t in OPENCV_TERMS if t in values)
        terms = check_distortion_terms(distortion)
        missing = [n for n in _LINEAR + terms if n not in values]
        if missing:
            raise ModelInputError(f"pinhole-opencv: value(s) {missing} missing (terms {list(terms)})")
        extra = sorted(set(values) - set(_LINEAR) - set(terms))
        if extra:
            raise ModelInputError(
                f"pinhole-opencv: value(s) {extra} given but not among the distortion terms {list(terms)}"
            )
        return cls(image_size, np.array([float(values[n]) for n in _LINEAR + terms]), terms)

    @classmethod
    def from_opencv(
        cls, image_size: tuple[int, int], K: np.ndarray, dist_coeffs: np.ndarray | None
    ) -> PinholeOpenCV:
        """From a camera matrix (3, 3) and OpenCV distCoeffs of length 0, 4, 5, 8, 12 or 14.

        The length decides the terms (4: k1 k2 p1 p2, 5: + k3, 8: + k4 k5 k6, 12: + s1..s4);
        a 14-vector must have zero tilt (τx, τy), which this model does not carry.
        """
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)):
            raise ModelInputError(f"camera matrix K must be a finite 3x3 array, got shape {K.shape}")
        if K[0, 1] != 0 or K[1, 0] != 0 or not np.array_equal(K[2], [0.0, 0.0, 1.0]):
            raise ModelInputError(
                f"camera matrix K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew), got {K.tolist()}"
            )
        d = np.zeros(0) if dist_coeffs is None else np.asarray(dist_coeffs, dtype=float).reshape(-1)
        if d.shape[0] not in (0, 4, 5, 8, 12, 14):
            raise ModelInputError(
                f"OpenCV distortion coefficients have length 4, 5, 8, 12 or 14, got {d.shape[0]}"
            )
        if d.shape[0] == 14:
            if np.any(d[12:] != 0):
                raise ModelInputError(
                    f"tilted-sensor terms tauX, tauY = {d[12:].tolist()} are not supported; "
                    "calibrate without CALIB_TILTED_MODEL"
                )
            d = d[:12]
        n = d.shape[0]
        terms = {0: (), 4: OPENCV_TERMS[:4], 5: OPENCV_TERMS[:5], 8: OPENCV_TERMS[:8], 12: OPENCV_TERMS}[n]
        params = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], d])
        return cls(image_size, params, terms)

    @classmethod
    def example(cls) -> PinholeOpenCV:
        """A 640x480 camera with moderate barrel distortion, invertible over the whole image."""
        return cls(
            (640, 480),
            np.array([521.3, 519.8, 322.4, 238.1, -0.271, 0.094, 0.0011, -0.0007, -0.013]),
        )

    def K(self) -> np.ndarray:
        fx, fy, cx, cy = self._params[:4]
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        """OpenCV distCoeffs, the shortest of lengths 4, 5, 8, 12 holding every present term."""
        if not self._distortion:
            return np.zeros(4)
        last = max(_INDEX[t] for t in self._distortion)
        n = next(m for m in (4, 5, 8, 12) if m > last)
        return self._c[:n].copy()

    # --- geometry ---------------------------------------------------------------------
    def _normalise(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x' = X/Z, y' = Y/Z (N, 2) and 1/Z (N,), NaN where z <= 0."""
        z = p[:, 2]
        front = z > 0
        if front.all():
            iz = 1.0 / z
        else:
            with np.errstate(divide="ignore", invalid="ignore"):
                iz = np.where(front, 1.0 / np.where(front, z, 1.0), np.nan)
        return p[:, :2] * iz[:, None], iz

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Eqs. (D1–D3): points (N, 3), metres -> pixels (N, 2); NaN where z <= 0."""
        p = as_points(p_cam, 3, "p_cam")
        xn, _ = self._normalise(p)
        xd = distort(xn, self._c)
        fx, fy, cx, cy = self._params[:4]
        return np.stack([xd[:, 0] * fx + cx, xd[:, 1] * fy + cy], axis=1)

    def project_jacobians(
        self, p_cam: np.ndarray, columns: Sequence[int] | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixels (N, 2), dq/dp_cam (N, 2, 3), dq/dparams (N, 2, P); NaN rows where z <= 0.

        ``columns``: indices into :attr:`param_names` of the parameter columns wanted, in that
        order (default all P); the third array is then (N, 2, len(columns)). With x' = X/Z,
        y' = Y/Z, r² = x'² + y'², ρ = (1 + k1 r² + k2 r⁴ + k3 r⁶) / (1 + k4 r² + k5 r⁴ + k6 r⁶)
        and ρ' = dρ/dr², the derivatives of eqs. (D1, D2) written out term by term are

            ∂x''/∂x' = ρ + 2x'² ρ' + 2 p1 y' + 6 p2 x' + 2x' (s1 + 2 s2 r²)
            ∂x''/∂y' = 2x'y' ρ' + 2 p1 x' + 2 p2 y' + 2y' (s1 + 2 s2 r²)
            ∂y''/∂x' = 2x'y' ρ' + 2 p1 x' + 2 p2 y' + 2x' (s3 + 2 s4 r²)
            ∂y''/∂y' = ρ + 2y'² ρ' + 6 p1 y' + 2 p2 x' + 2y' (s3 + 2 s4 r²)

        chained with ∂(x', y')/∂(X, Y, Z) = [[1, 0, −x'], [0, 1, −y']] / Z and scaled by fx, fy
        (eq. D3); the parameter columns are ∂u/∂fx = x'', ∂v/∂fy = y'', ∂u/∂cx = ∂v/∂cy = 1 and
        fx, fy times ∂(x'', y'')/∂(term), e.g. ∂x''/∂k1 = x' r² / den, ∂x''/∂k4 = −x' ρ r² / den.
        Groups of terms absent from the model or at zero are left out of the sums, and only the
        asked-for columns are formed: no (N, 2, 12) intermediate.
        """
        p = as_points(p_cam, 3, "p_cam")
        names = self.param_names
        cols = range(len(names)) if columns is None else [int(j) for j in columns]
        front = p[:, 2] > 0
        xn, iz = self._normalise(p)
        x, y = xn[:, 0], xn[:, 1]
        fx, fy, cx, cy = self._params[:4]
        k1, k2, p1, p2, k3, k4, k5, k6, s1, s2, s3, s4 = self._c
        # a group whose coefficients are all zero adds nothing to the values or ∂/∂(x', y')
        tangential, rational = bool(p1 or p2), bool(k4 or k5 or k6)
        prism = bool(s1 or s2 or s3 or s4)
        xx, yy, xy = x * x, y * y, x * y
        r2 = xx + yy
        r4 = r2 * r2
        r6 = r4 * r2
        # eqs. (D1, D2) in the operations of distort(), so that q equals project() bit for bit
        cdist = 1 + k1 * r2 + k2 * r4 + k3 * r6
        icdist2 = 1.0 / (1 + k4 * r2 + k5 * r4 + k6 * r6) if rational else 1.0
        xd = x * cdist * icdist2
        yd = y * cdist * icdist2
        if tangential:
            a1 = 2 * xy
            xd = xd + p1 * a1 + p2 * (r2 + 2 * xx)
            yd = yd + p1 * (r2 + 2 * yy) + p2 * a1
        if prism:
            xd = xd + s1 * r2 + s2 * r4
            yd = yd + s3 * r2 + s4 * r4
        q = np.empty((p.shape[0], 2))
        q[:, 0] = xd * fx + cx
        q[:, 1] = yd * fy + cy

        radial = cdist * icdist2
        dnum = k1 + 2 * k2 * r2 + 3 * k3 * r4
        dradial = (dnum - radial * (k4 + 2 * k5 * r2 + 3 * k6 * r4)) * icdist2 if rational else dnum
        # ∂(x'', y'')/∂(x', y') row by row, built in place in one (4, N) scratch array
        jac = np.empty((4, p.shape[0]))
        j00, j01, j10, j11 = jac
        tmp = np.empty(p.shape[0])
        np.multiply(xy, dradial, out=j01)
        j01 *= 2.0
        np.multiply(xx, dradial, out=j00)
        j00 *= 2.0
        j00 += radial
        np.multiply(yy, dradial, out=j11)
        j11 *= 2.0
        j11 += radial
        if tangential:
            np.multiply(x, 2.0 * p1, out=tmp)
            tmp += (2.0 * p2) * y
            j01 += tmp  # 2 p1 x' + 2 p2 y'
            j00 += (2.0 * p1) * y
            j00 += (6.0 * p2) * x
            j11 += (6.0 * p1) * y
            j11 += (2.0 * p2) * x
        j10[:] = j01
        if prism:
            dsx = s1 + 2 * s2 * r2
            dsy = s3 + 2 * s4 * r2
            j00 += 2 * x * dsx
            j01 += 2 * y * dsx
            j10 += 2 * x * dsy
            j11 += 2 * y * dsy
        # scaled by fx/Z, fy/Z: the first two columns of dq/dp; the third is −(x' a0 + y' a1)
        np.multiply(iz, fx, out=tmp)
        j00 *= tmp
        j01 *= tmp
        np.multiply(iz, fy, out=tmp)
        j10 *= tmp
        j11 *= tmp
        dq_dp = np.empty((p.shape[0], 2, 3))
        dq_dp[:, 0, 0], dq_dp[:, 0, 1], dq_dp[:, 1, 0], dq_dp[:, 1, 1] = j00, j01, j10, j11
        np.multiply(j00, x, out=tmp)
        j01 *= y
        tmp += j01
        np.negative(tmp, out=dq_dp[:, 0, 2])
        np.multiply(j10, x, out=tmp)
        j11 *= y
        tmp += j11
        np.negative(tmp, out=dq_dp[:, 1, 2])

        dq_dk = np.zeros((p.shape[0], 2, len(cols)))
        fxi = fx * x * icdist2 if rational else fx * x  # ∂u/∂k1 = fx x' r² / den, …
        fyi = fy * y * icdist2 if rational else fy * y
        fxr = fyr = None  # ∂u/∂k4 = −fx x' ρ r² / den, …, formed when asked for
        for j, c in enumerate(cols):
            n = names[c]
            if n == "fx":
                dq_dk[:, 0, j] = xd
            elif n == "fy":
                dq_dk[:, 1, j] = yd
            elif n == "cx":
                dq_dk[:, 0, j] = 1.0
            elif n == "cy":
                dq_dk[:, 1, j] = 1.0
            elif n in ("k1", "k2", "k3"):
                rp = r2 if n == "k1" else r4 if n == "k2" else r6
                np.multiply(fxi, rp, out=dq_dk[:, 0, j])
                np.multiply(fyi, rp, out=dq_dk[:, 1, j])
            elif n in ("k4", "k5", "k6"):
                rp = r2 if n == "k4" else r4 if n == "k5" else r6
                if fxr is None:
                    fxr, fyr = -fxi * radial, -fyi * radial
                np.multiply(fxr, rp, out=dq_dk[:, 0, j])
                np.multiply(fyr, rp, out=dq_dk[:, 1, j])
            elif n == "p1":
                np.multiply(xy, 2 * fx, out=dq_dk[:, 0, j])
                np.multiply(r2 + 2 * yy, fy, out=dq_dk[:, 1, j])
            elif n == "p2":
                np.multiply(r2 + 2 * xx, fx, out=dq_dk[:, 0, j])
                np.multiply(xy, 2 * fy, out=dq_dk[:, 1, j])
            elif n in ("s1", "s2"):
                np.multiply(r2 if n == "s1" else r4, fx, out=dq_dk[:, 0, j])
            else:  # s3, s4
                np.multiply(r2 if n == "s3" else r4, fy, out=dq_dk[:, 1, j])
        if not front.all():
            dq_dk[~front] = np.nan
        return q, dq_dp, dq_dk

    def unproject(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) -> zero origins (N, 3), unit directions (N, 3) with z > 0.

        The distortion is inverted by :func:`undistort` to a residual of 1e-12 in the
        normalised plane; directions are NaN where it cannot be inverted.
        """
        q = as_points(q, 2, "q")
        fx, fy, cx, cy = self._params[:4]
        xd = np.stack([(q[:, 0] - cx) / fx, (q[:, 1] - cy) / fy], axis=1)
        xn, _ = undistort(xd, self._c)
        d = np.concatenate([xn, np.ones((q.shape[0], 1))], axis=1)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.zeros((q.shape[0], 3)), d
