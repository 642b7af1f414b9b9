"""Projection uncertainty over the image from the parameter covariance of a calibration.

The bundle adjustment's Gauss–Newton covariance ``Σ = s² (JᵀJ)⁻¹`` (``calib/lsq.py``; its
intrinsics and rig block is kept in ``Calibration.extra["covariance"]``) is pushed through the
projection to first order: for a pixel q, the scene point ``p`` on its ray gives
``Σ_q = J Σ Jᵀ`` with ``J = ∂ project(p) / ∂ parameters`` (2 × P). Two figures:

- ``mode="camera"``: the intrinsics alone, after removing what a small rotation of the camera
  explains (the linearised rotation fit of ``calib/compare.py`` over the same region), which is
  the part of the error that any use of the camera sees, and what the difference of two
  independent calibrations (:func:`rigcal.calib.compare.projection_difference`) shows:
  ``E |diff|² = trace(Σ_q,A + Σ_q,B)``. For a central model it does not depend on the distance.
- ``mode="rig"``: a point fixed in the rig frame at ``distance_m`` along the pixel's ray,
  projected into the camera with its intrinsics and its camera-to-rig transform both uncertain
  (no compensation): how well the rig maps rig-frame points into this camera.

The σ reported per pixel is the worst direction's (square root of the largest eigenvalue of
``Σ_q``), as mrcal reports it; ``rms_px`` gives ``sqrt(trace Σ_q)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .calibration import Calibration
from .compare import PixelGrid, focus_mask, rotation_jacobian, scene_points
from .errors import InputError
from .geometry import rvec_tvec_from_T, transform_points_jacobians
from .models.base import CameraModel

RIG_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")


@dataclass
class ParameterCovariance:
    """The covariance block of one camera: ``names`` its free intrinsics (then ``rig/rx`` …
    ``rig/tz`` of its ``T_cam_rig`` when the rig transform was estimated), ``matrix`` (P, P) in
    the parameters' units (pixels, unitless, radians, metres); ``ties`` maps a tied parameter to
    (source, ratio), as fixed aspect ratios are solved."""

    names: list[str]
    matrix: np.ndarray
    ties: dict[str, tuple[str, float]]

    @property
    def intrinsic_names(self) -> list[str]:
        return [n for n in self.names if not n.startswith("rig/")]


def camera_covariance(cal: Calibration, camera: str) -> ParameterCovariance:
    """The covariance block of ``camera`` from ``cal.extra["covariance"]`` (names ``cam/param``).

    Raises InputError when the calibration carries no covariance (made by a method that
    does not estimate one, or written before the covariance was stored): calibrate again.
    """
    cov = cal.extra.get("covariance") if isinstance(cal.extra, dict) else None
    if not cov or "names" not in cov or "matrix" not in cov:
        raise InputError(
            f"the calibration (method {cal.method}) carries no parameter covariance "
            "(extra.covariance); calibrate again with the bundle method to get one"
        )
    if camera not in cal.cameras:
        raise InputError(f"no camera {camera!r} in the calibration; it has {', '.join(cal.cameras)}")
    ties: dict[str, tuple[str, float]] = {}
    if cal.solve.get("fix_aspect_ratio"):
        ties["fy"] = ("fx", 1.0 / float(cal.solve.get("aspect_ratio", 1.0)))
    return covariance_block(cov, camera, ties)


def covariance_block(cov: dict[str, Any], camera: str, ties: dict[str, tuple[str, float]] | None = None,
                     where: str = "extra.covariance") -> ParameterCovariance:
    """The block of ``camera`` of a stored covariance ``{"names": ["cam/param", …], "matrix": (P, P)}``."""
    names = [str(n) for n in cov["names"]]
    M = np.asarray(cov["matrix"], dtype=float)
    if M.shape != (len(names), len(names)):
        raise InputError(f"{where}: matrix {M.shape} does not match its {len(names)} names")
    prefix = f"{camera}/"
    idx = [i for i, n in enumerate(names) if n.startswith(prefix)]
    return ParameterCovariance([names[i][len(prefix):] for i in idx], M[np.ix_(idx, idx)], dict(ties or {}))


@dataclass
class ProjectionUncertainty:
    """1σ projection uncertainty over a pixel grid: ``sigma_px`` (H', W') worst direction,
    ``rms_px`` (H', W') ``sqrt(trace Σ_q)``, ``cov_px`` (H', W', 2, 2); ``region`` the nodes the
    rotation was fitted over (mode ``camera``); ``mode``; ``distance_m`` (None = infinity)."""

    grid: PixelGrid
    sigma_px: np.ndarray
    rms_px: np.ndarray
    cov_px: np.ndarray
    region: np.ndarray
    mode: str
    distance_m: float | None

    def stats(self, mask: np.ndarray | None = None) -> dict[str, float]:
        m = self.region if mask is None else np.asarray(mask, dtype=bool)
        s = self.sigma_px[m & np.isfinite(self.sigma_px)]
        if not s.size:
            return {"median_px": float("nan"), "max_px": float("nan")}
        return {"median_px": float(np.median(s)), "max_px": float(s.max()), "min_px": float(s.min())}


def intrinsics_jacobian(model: CameraModel, p_cam: np.ndarray, cov: ParameterCovariance) -> np.ndarray:
    """d q / d (free intrinsics in ``cov`` order) (N, 2, F), tied parameters folded into their source."""
    _, Jp, Jk = model.project_jacobians(p_cam)
    names = list(model.param_names)
    free = cov.intrinsic_names
    for n in free:
        if n not in names:
            raise InputError(f"the covariance names {n!r}, which model {model.name} does not have")
    J = np.stack([Jk[:, :, names.index(n)] for n in free], axis=2)
    for tied, (src, ratio) in cov.ties.items():
        if tied in names and src in free and tied not in free:
            J[:, :, free.index(src)] += ratio * Jk[:, :, names.index(tied)]
    return J


def projection_uncertainty(
    model: CameraModel,
    cov: ParameterCovariance,
    *,
    mode: str = "camera",
    distance_m: float | None = 1.0,
    T_rig_cam: np.ndarray | None = None,
    grid_step_px: float = 16.0,
    region: np.ndarray | None = None,
    rays_from: CameraModel | None = None,
) -> ProjectionUncertainty:
    """Projection uncertainty of ``model`` over its image (see the module text for the modes).

    ``distance_m``: where along each pixel's ray the scene point is (metres; None = infinity,
    mode ``camera`` only); ``T_rig_cam`` (4, 4) the camera's pose in the rig (mode ``rig``, needed
    when the covariance has ``rig/…`` terms); ``region`` (H', W') bool over
    ``PixelGrid.over(model.image_size, grid_step_px)``: where the compensating rotation is fitted
    (default mrcal's focus circle, radius min(W, H)/6); ``rays_from``: the model whose
    back-projection gives each pixel's scene point (default ``model``): another calibration of
    the same camera, for a model whose own rays are poorly known where the data end (a rich
    model refitted beside a lean one, :func:`rigcal.calib.assess.uncertainty_reference`), so that
    its σ is taken at the rays the calibration in use assigns to the pixels.
    """
    if mode not in ("camera", "rig"):
        raise InputError(f"mode must be 'camera' or 'rig'; got {mode!r}")
    if mode == "rig" and distance_m is None:
        raise InputError("mode 'rig' needs a finite distance_m: the rig transform's translation acts there")
    if distance_m is not None and not (np.isfinite(distance_m) and distance_m > 0):
        raise InputError(f"distance_m must be a positive number of metres or None; got {distance_m}")
    grid = PixelGrid.over(model.image_size, grid_step_px)
    region = focus_mask(grid, model.image_size) if region is None else np.asarray(region, dtype=bool)
    if region.shape != grid.shape:
        raise InputError(f"region has shape {region.shape}; the grid is {grid.shape}")
    q = grid.points()
    p = scene_points(model if rays_from is None else rays_from, q, 1.0 if distance_m is None else distance_m)
    ok = np.all(np.isfinite(p), axis=1)
    n_intr = len(cov.intrinsic_names)
    J = np.full((q.shape[0], 2, len(cov.names) if mode == "rig" else n_intr), np.nan)
    J[ok, :, :n_intr] = intrinsics_jacobian(model, p[ok], cov)
    if mode == "camera":
        Jw = np.full((q.shape[0], 2, 3), np.nan)
        Jw[ok] = rotation_jacobian(model, p[ok])
        fit = region.ravel() & ok
        if fit.sum() < 3:
            raise InputError("fewer than 3 grid nodes in the region; widen it or use a finer grid")
        A = np.einsum("nki,nkj->ij", Jw[fit], Jw[fit])
        B = np.einsum("nki,nkj->ij", Jw[fit], J[fit])
        # the best rotation for a parameter change δθ is ω = −A⁻¹ B δθ; what it leaves remains
        J = J - Jw @ np.linalg.solve(A, B)
        S = cov.matrix[:n_intr, :n_intr]
    else:
        rig_idx = [i for i, n in enumerate(cov.names) if n.startswith("rig/")]
        if rig_idx:
            if T_rig_cam is None:
                raise InputError("mode 'rig' with rig terms in the covariance needs the camera's T_rig_cam")
            T = np.asarray(T_rig_cam, dtype=float)
            rv, tv = rvec_tvec_from_T(np.linalg.inv(T))
            p_rig = p[ok] @ T[:3, :3].T + T[:3, 3]
            _, Jr, _ = transform_points_jacobians(rv, tv, p_rig)
            _, Jp, _ = model.project_jacobians(p[ok])
            Jpose = np.concatenate([Jp @ Jr, Jp], axis=2)  # (N, 2, 6) for rx ry rz tx ty tz
            order = [RIG_NAMES.index(cov.names[i][4:]) for i in rig_idx]
            J[np.ix_(ok, [0, 1], rig_idx)] = Jpose[:, :, order]
        S = cov.matrix
    C = np.einsum("nai,ij,nbj->nab", J, S, J)
    ev = np.linalg.eigvalsh(np.where(np.isfinite(C), C, 0.0))
    worst = np.sqrt(np.maximum(ev[:, -1], 0.0))
    rms = np.sqrt(np.maximum(np.trace(C, axis1=1, axis2=2), 0.0))
    worst[~ok] = np.nan
    rms[~ok] = np.nan
    return ProjectionUncertainty(
        grid=grid, sigma_px=worst.reshape(grid.shape), rms_px=rms.reshape(grid.shape),
        cov_px=C.reshape(*grid.shape, 2, 2), region=region, mode=mode, distance_m=distance_m,
    )


def calibration_uncertainty(
    cal: Calibration, camera: str, **kwargs: Any
) -> ProjectionUncertainty:
    """:func:`projection_uncertainty` of one camera of a calibration (its covariance block and pose)."""
    cr = cal.cameras[camera] if camera in cal.cameras else None
    if cr is None:
        raise InputError(f"no camera {camera!r} in the calibration; it has {', '.join(cal.cameras)}")
    return projection_uncertainty(cr.model, camera_covariance(cal, camera), T_rig_cam=cr.T_rig_cam, **kwargs)
