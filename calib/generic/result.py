"""A generic calibration as something to use: the camera model, a rigcal Calibration, ray-table files.

:func:`camera_model` turns the lattice rays of a
:class:`~rigcal.calib.generic.calibrate.GenericCalibration` (camera frame) into a
``generic-central`` or ``generic-noncentral`` model; :func:`to_calibration` wraps it as the
Calibration every exporter reads; :func:`write_generic_model` / :func:`read_generic_model` store
the model as a YAML header plus an ``.npz`` ray table (``calib/io/ray_table.py``).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ..calibration import Calibration, CameraResult, Residuals, ViewResult
from ..errors import FileFormatError
from ..io.ray_table import read_ray_table, write_ray_table
from ..models import GenericCentral, GenericNoncentral
from ..models.base import CameraModel
from .calibrate import GenericCalibration
from .matches import GridMatches, Observations


def camera_model(cal: GenericCalibration) -> CameraModel:
    """The calibrated rays as a generic model in the calibration's camera frame."""
    o, d = cal.rays_in_camera()
    if cal.central:
        return GenericCentral.from_rays(cal.image_size, cal.lattice, None, d)
    return GenericNoncentral.from_rays(cal.image_size, cal.lattice, o, d)


def reprojection_px(model: CameraModel, cal: GenericCalibration, matches: GridMatches) -> np.ndarray:
    """Pixel distances (M,) between each grid point projected by ``model`` and its lattice pixel,
    for every observation of a posed grid (NaN where the point does not project). The search
    starts at the pixel itself (a rig sees a point at several pixels; this is the one meant)."""
    names = [g.name for g in matches.grids]
    obs = Observations.from_matches(matches)
    q = matches.lattice.pixels()
    out = np.full(len(obs), np.nan)
    for k, name in enumerate(names):
        if name not in cal.poses:
            continue
        m = obs.grid == k
        T = cal.T_cam_grid(name)
        p = obs.point[m] @ T[:3, :3].T + T[:3, 3]
        out[m] = np.linalg.norm(model.project_near(p, q[obs.pixel[m]]) - q[obs.pixel[m]], axis=1)
    return out


def to_calibration(cal: GenericCalibration, matches: GridMatches, *, camera: str = "cam0",
                   extra: dict[str, Any] | None = None) -> Calibration:
    """A :class:`~rigcal.calib.calibration.Calibration` of one generic camera; ``extra['generic']``
    carries the metric figures of seed 002 Table 3."""
    model = camera_model(cal)
    err = reprojection_px(model, cal, matches)
    good = np.isfinite(err)
    rms_px = float(np.sqrt(np.mean(err[good] ** 2))) if good.any() else float("nan")
    names = [g.name for g in matches.grids]
    obs = Observations.from_matches(matches)
    views = []
    for k, name in enumerate(names):
        if name not in cal.poses:
            continue
        e = err[(obs.grid == k) & good]
        rms = float(np.sqrt(np.mean(e**2))) if e.size else float("nan")
        views.append(ViewResult(name, cal.T_cam_grid(name), {camera: rms}, {camera: int(e.size)}))
    info = {
        "images": cal.n_images, "rays": cal.n_rays, "points": cal.n_points, "rms_m": cal.rms_m,
        "rms_percent": cal.rms_percent, "scene_size_m": cal.scene_size_m, "reference": cal.reference,
        "unposed": list(cal.unposed), "lattice": cal.lattice.as_dict(),
    }
    if cal.centre is not None:
        info["centre_ref"] = [float(v) for v in cal.centre]
    if extra:
        info.update(extra)
    return Calibration(
        method=cal.method,
        cameras={camera: CameraResult(model, np.eye(4), {}, rms_px)},
        residuals=Residuals(rms_px, len(views), int(good.sum())),
        views=views,
        extra={"generic": info},
    )


def write_generic_model(model: CameraModel, path: str | os.PathLike[str]) -> Path:
    """Write a generic model as ``path`` (YAML header) and its ``.npz`` ray table; returns the table path."""
    if not isinstance(model, (GenericCentral, GenericNoncentral)):
        raise FileFormatError(
            f"{getattr(model, 'name', model)!r} is not a generic model; only generic models are ray tables"
        )
    header, arrays = model.ray_table()
    return write_ray_table(path, header, arrays)


def read_generic_model(path: str | os.PathLike[str]) -> CameraModel:
    """The generic model stored at ``path`` by :func:`write_generic_model`."""
    header, arrays = read_ray_table(path)
    name = header.get("model")
    for cls in (GenericCentral, GenericNoncentral):
        if name == cls.name:
            return cls.from_ray_table(header, arrays)
    raise FileFormatError(f"{path}: header.model is {name!r}; expected generic-central or generic-noncentral")
