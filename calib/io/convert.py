"""What a foreign format can hold, exact re-expressions, and refits when asked to approximate.

A format holds a camera exactly when one of its models computes the same projection: a
pinhole whose absent terms are all zero is the same camera as one with fewer terms, so an
OpenCV 5-term camera with k3 = 0 goes into Kalibr's 4-term radtan exactly. Anything else is a
lossy conversion: refused (:class:`LossyConversionError`) unless ``approximate=True``, which
refits the format's closest model over the image (:mod:`.refit`) and reports the largest
projection difference in pixels. Every conversion states its loss as a ``conversion_loss``
check (:func:`conversion_loss_check`): 0 px when lossless, the refit's largest difference when
lossy, against the tolerance the user gave (``--approximate PX``) or :data:`STORED_LOSS_LIMIT_PX`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from ..calibration import Calibration
from ..errors import InputError
from ..geometry import invert_T
from ..models.base import CameraModel
from ..models.kannala_brandt import KannalaBrandt
from ..models.pinhole import PinholeOpenCV
from ..verdict import VerdictCheck
from .refit import RaySource, RefitError, RefitResult, linear_guess, refit

#: A refit this close (largest difference, pixels) is taken without trying richer models.
GOOD_REFIT_PX = 0.01
#: Rays further than this from the optical axis (degrees) make a refit choose a fisheye model.
WIDE_ANGLE_DEG = 75.0
#: The largest projection difference (px) a stored model may have from the solved one.
STORED_LOSS_LIMIT_PX = 0.01
#: What ``rigcal export --approximate`` allows when no tolerance is given (px): the corner
#: detector's noise, below which a refit changes no measurement.
APPROXIMATE_TOLERANCE_PX = 0.1


#: The formats that hold each wide-angle camera model exactly (rigcal's own files hold every model),
#: named when a format that cannot hold one refuses it.
HOLDING_FORMATS: dict[str, tuple[str, ...]] = {
    "omnidir": ("kalibr (omni-radtan, without skew)", "opencv-omnidir", "vins (MEI, without skew)"),
    "double-sphere": ("kalibr (ds-none)", "basalt (ds)"),
    "eucm": ("kalibr (eucm-none)", "basalt (eucm)"),
    "kannala-brandt": ("opencv (fisheye)", "ros (equidistant)", "kalibr (equidistant)", "basalt (kb4)",
                       "colmap", "orbslam3", "vins"),
}


class LossyConversionError(InputError):
    """The target format cannot hold the camera exactly and no approximation was asked for."""


@dataclass(frozen=True)
class Kind:
    """One camera model of a format: its name there and the rigcal model equal to it.

    ``terms`` are a pinhole's distortion terms (OpenCV order); ``fisheye`` marks the
    Kannala–Brandt/equidistant model.
    """

    name: str
    terms: tuple[str, ...] = ()
    fisheye: bool = False

    def describe(self) -> str:
        if self.fisheye:
            return f"{self.name} (kannala-brandt k1..k4)"
        return f"{self.name} (pinhole {' '.join(self.terms) or 'without distortion'})"


@dataclass(frozen=True)
class Held:
    """A camera as a format will store it: the model, the format's kind, and the refit if any."""

    camera: str
    model: CameraModel
    kind: Kind
    refit: RefitResult | None = None


@dataclass
class ExportReport:
    """What an export wrote and how it converted each camera."""

    format: str
    written: list[str] = field(default_factory=list)
    held: list[Held] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def summary(self) -> dict[str, object]:
        return {
            "format": self.format,
            "written": list(self.written),
            "cameras": {
                h.camera: {
                    "model": h.model.name,
                    "kind": h.kind.name,
                    "exact": h.refit is None,
                    # lossless: the format's model is the same projection (difference 0 px by its equations)
                    "conversion": "lossless" if h.refit is None else "lossy",
                    **(
                        {"max_px": h.refit.max_px, "rms_px": h.refit.rms_px, "pixels": h.refit.pixels}
                        if h.refit
                        else {"max_px": 0.0}
                    ),
                }
                for h in self.held
            },
            "notes": list(self.notes),
        }

    def loss_checks(self, limit_px: float) -> list[VerdictCheck]:
        """One ``conversion_loss`` check per camera written (lossless: 0 px) against ``limit_px``."""
        return [conversion_loss_check(h.camera, 0.0 if h.refit is None else h.refit.max_px, limit_px,
                                      f"{self.format} {h.kind.name}", h.refit is not None) for h in self.held]


def conversion_loss_check(camera: str, max_px: float, limit_px: float, into: str, lossy: bool = True) -> VerdictCheck:
    """The ``conversion_loss`` check of one camera: ``max_px`` the largest projection difference over
    the image (px) between the model written ``into`` (a format's kind, or the stored model) and
    the solved one, against ``limit_px``."""
    passed = bool(max_px <= limit_px)
    if not lossy:
        detail = f"{into} holds the solved model exactly (0 px)"
    else:
        detail = f"{into} differs from the solved model by up to {max_px:.4g} px over the image"
    action = "" if passed else (
        f"export to a format that holds the solved model, calibrate with a model {into} holds, or accept "
        f"the loss with --approximate {_ceil_2_digits(max_px):g}")
    return VerdictCheck("conversion_loss", float(max_px), float(limit_px), "px", passed, detail, action, camera)


def pinhole_with_terms(model: CameraModel, terms: Sequence[str]) -> PinholeOpenCV | None:
    """``model`` as a pinhole with exactly ``terms``, or None if a term outside them is non-zero."""
    if not isinstance(model, PinholeOpenCV):
        return None
    values = model.params_dict()
    if any(values[t] != 0.0 for t in model.distortion_names if t not in terms):
        return None
    named = {n: values.get(n, 0.0) for n in ("fx", "fy", "cx", "cy", *terms)}
    return PinholeOpenCV.from_values(model.image_size, named, distortion=tuple(terms))


def exact(model: CameraModel, kinds: Sequence[Kind]) -> tuple[CameraModel, Kind] | None:
    """The kind that holds ``model`` exactly (its own terms first, else the first of ``kinds``),
    with the model re-expressed in it."""
    own = getattr(model, "distortion_names", None)
    for kind in sorted(kinds, key=lambda k: k.fisheye or k.terms != own):
        if kind.fisheye:
            if isinstance(model, KannalaBrandt):
                return model, kind
            continue
        m = pinhole_with_terms(model, kind.terms)
        if m is not None:
            return m, kind
    return None


def hold(
    camera: str, model: CameraModel, kinds: Sequence[Kind], fmt: str, approximate: bool, source: RaySource | None = None
) -> Held:
    """How format ``fmt`` (with models ``kinds``, richest last) stores ``model``.

    Exact when a kind holds it; otherwise, with ``approximate``, a refit: the pinhole kinds
    from the simplest, then the fisheye kind (only the fisheye kind when the camera sees
    wider than WIDE_ANGLE_DEG), stopping at the first within GOOD_REFIT_PX, else the closest;
    otherwise LossyConversionError.
    """
    found = exact(model, kinds)
    if found is not None:
        return Held(camera, found[0], found[1])
    what = ", ".join(k.describe() for k in kinds)
    if not approximate:
        holders = HOLDING_FORMATS.get(getattr(model, "name", ""), ())
        elsewhere = f"; formats that hold it: rigcal, json, {', '.join(holders)}" if holders else ""
        raise LossyConversionError(
            f"{camera}: {fmt} cannot hold this {_describe(model)} exactly (it has {what}); "
            "pass --approximate to refit the closest one over the image and see the largest difference in px"
            + elsewhere
        )
    src = source or model
    fisheye = [k for k in kinds if k.fisheye]
    if fisheye and (all(k.fisheye for k in kinds) or _widest_deg(src) > WIDE_ANGLE_DEG):
        candidates = fisheye
    else:
        candidates = [k for k in kinds if not k.fisheye and k.terms] + fisheye
    # The simplest model within GOOD_REFIT_PX wins: fewer terms extrapolate better and every
    # reader of the format knows them; otherwise the closest one.
    # A kind that cannot hold the camera at all (it loses rays) is passed over for the next one.
    best: Held | None = None
    failure: RefitError | None = None
    for kind in candidates:
        try:
            result = refit(src, _start(src, kind))
        except RefitError as e:
            failure = e
            continue
        held = Held(camera, result.model, kind, result)
        if best is None or result.max_px < best.refit.max_px:
            best = held
        if result.max_px <= GOOD_REFIT_PX:
            break
    if best is None:
        raise failure if failure is not None else LossyConversionError(f"{camera}: {fmt} has no model to refit")
    return best


def _ceil_2_digits(x: float) -> float:
    """``x`` rounded up to two significant digits (a tolerance that admits ``x``)."""
    if not np.isfinite(x) or x <= 0:
        return float(x)
    step = 10.0 ** (np.floor(np.log10(x)) - 1)
    return float(f"{np.ceil(x / step - 1e-9) * step:.2g}")


def _describe(model: CameraModel) -> str:
    if isinstance(model, PinholeOpenCV):
        nz = [t for t in model.distortion_names if model.param(t) != 0.0]
        return f"{model.name} camera with distortion terms {' '.join(nz)}"
    return f"{model.name} camera"


def _widest_deg(source: RaySource) -> float:
    w, h = source.image_size
    q = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1], [(w - 1) / 2, 0], [0, (h - 1) / 2]], float)
    _, d = source.unproject(q)
    d = d[np.all(np.isfinite(d), axis=1)]
    return float(np.degrees(np.arccos(np.clip(d[:, 2], -1, 1)).max())) if d.size else 180.0


def _start(source: RaySource, kind: Kind) -> CameraModel:
    """The target's starting point: the source's own values where it has them, else its linear part."""
    linear = ("fx", "fy", "cx", "cy")
    src = source.params_dict() if isinstance(source, CameraModel) else {}
    lin = [src[n] for n in linear] if all(n in src for n in linear) else list(linear_guess(source))
    if kind.fisheye:
        same = isinstance(source, KannalaBrandt)
        k = [src[n] if same else 0.0 for n in ("k1", "k2", "k3", "k4")]
        return KannalaBrandt(source.image_size, np.array(lin + k))
    same = isinstance(source, PinholeOpenCV)
    values = dict(zip(linear, lin)) | {t: src.get(t, 0.0) if same else 0.0 for t in kind.terms}
    return PinholeOpenCV.from_values(source.image_size, values, distortion=kind.terms)


def select_cameras(cal: Calibration, names: Sequence[str] | None, fmt: str, most: int | None = None) -> list[str]:
    """The cameras to export, in the calibration's order; InputError for unknown or too many."""
    if names:
        unknown = [n for n in names if n not in cal.cameras]
        if unknown:
            raise InputError(f"--camera {unknown[0]}: no such camera; the calibration has {', '.join(cal.cameras)}")
        chosen = list(dict.fromkeys(names))
    else:
        chosen = list(cal.cameras)
    if most is not None and len(chosen) > most:
        raise InputError(
            f"{fmt} holds at most {most} cameras, the calibration has {len(chosen)} ({', '.join(chosen)}); "
            "choose with --camera NAME"
        )
    return chosen


def relative_to_first(cal: Calibration, names: Sequence[str]) -> dict[str, np.ndarray]:
    """``T_first_cam`` (4, 4) for each camera: foreign formats put the first camera at the reference.

    Exact (the matrices are copied) when the first camera is the rig frame, as ``cam0`` is.
    """
    T0 = cal.cameras[names[0]].T_rig_cam
    if np.array_equal(T0, np.eye(4)):
        return {n: cal.cameras[n].T_rig_cam.copy() for n in names}
    inv0 = invert_T(T0)
    return {n: inv0 @ cal.cameras[n].T_rig_cam for n in names}
