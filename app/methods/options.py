"""The options of each calibration method, as dataclasses, and their command-line arguments.

Every method of ``rigcal calibrate --method`` takes one of these option types; the command line
fills it from its arguments (``*_from_args``), the desktop program from its widgets, a script or
a demo by constructing it. Nothing here imports a solver (nor numpy): building the parser
stays instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from rigcal.calib.errors import InputError

if TYPE_CHECKING:  # the command line hands its parser and namespace in; nothing here parses
    import argparse

#: short model names of the command line -> (registered model, structural options)
MODEL_ALIASES: dict[str, tuple[str, dict[str, Any]]] = {
    "pinhole": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2", "k3"]}),
    "pinhole4": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2"]}),
    "rational": ("pinhole-opencv", {"distortion": ["k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6"]}),
    "fisheye": ("kannala-brandt", {}),
}


def _csv(text: str | None) -> tuple[str, ...]:
    return tuple(s.strip() for s in (text or "").split(",") if s.strip())


# ---- board methods: bundle, stereo, handeye ---------------------------------------------------
@dataclass(frozen=True)
class BoardOptions:
    """The camera model and solver flags of the board methods (bundle, stereo, handeye).

    ``model``: ``auto`` (the default: the smallest model the data support, chosen by
    ``calib/model_selection.py``), a short name of :data:`MODEL_ALIASES` or a registered model
    name; ``distortion`` the pinhole-opencv terms (None: the model's; with ``auto``, pinhole-opencv
    with these terms); ``fix`` parameters held at their start value;
    ``fix_aspect_ratio`` holds fx/fy = 1; ``outliers`` ``reject`` or ``keep``.
    """

    model: str = "auto"
    distortion: tuple[str, ...] | None = None
    fix: tuple[str, ...] = ()
    fix_aspect_ratio: bool = False
    outliers: str = "reject"


def add_board_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("camera model and solver (--method bundle, stereo, handeye)")
    g.add_argument("--model", default="auto",
                   help="auto (the default): the smallest model the corners support — pinhole-opencv with no "
                   "distortion, k1, k1 k2, k1 k2 k3, k1 k2 p1 p2 or k1 k2 p1 p2 k3, and, when the pinhole fit "
                   "says the lens is wide (corners past 60° off the axis, or an RMS above 1 px), kannala-brandt "
                   "k1..k4 subsets, omnidir, double-sphere and eucm — each "
                   "fitted and scored by BIC on the same corners, a candidate rejected when a term is not "
                   "supported (σ above its value, or correlated beyond 0.99); the choice and the rejected "
                   "candidates with their scores are printed and stored. Or a model: pinhole "
                   "(k1 k2 p1 p2 k3), pinhole4, rational, fisheye, or a model name (pinhole-opencv, "
                   "kannala-brandt, omnidir, double-sphere, eucm)")
    g.add_argument("--distortion", help="comma-separated distortion terms of pinhole-opencv, e.g. k1,k2,p1,p2")
    g.add_argument("--fix", default="", help="comma-separated parameters held at their start value")
    g.add_argument("--fix-aspect-ratio", action="store_true", help="hold fx/fy = 1 (OpenCV's CALIB_FIX_ASPECT_RATIO)")
    g.add_argument("--outliers", choices=["reject", "keep"], default="reject",
                   help="reject corners far off the fit (default), or keep all (plain least squares, as OpenCV)")


def board_options_from_args(a: argparse.Namespace) -> BoardOptions:
    return BoardOptions(model=a.model, distortion=_csv(a.distortion) if a.distortion else None, fix=_csv(a.fix),
                        fix_aspect_ratio=bool(a.fix_aspect_ratio), outliers=a.outliers)


# ---- point methods: tsai, affine, nonlinear ----------------------------------------------------
#: where ``--method nonlinear`` starts: Tsai's result, or the initial conditions of the text (§10.4)
NONLINEAR_STARTS = ("tsai", "initial-conditions")


@dataclass(frozen=True)
class PointOptions:
    """The point methods' options: ``fix_center`` holds the image centre at the sensor's nominal one;
    ``start`` where the nonlinear method starts (``tsai``, or ``initial-conditions``: the text's
    ω = φ = κ = 0, x_p = y_p = 0, κ1..κ3 = 0 with ``focal_length``, the lens' focal length in the
    sensor unit, pixels without a sensor file, as f)."""

    fix_center: bool = False
    start: str = "tsai"
    focal_length: float | None = None

    def __post_init__(self) -> None:
        if self.start not in NONLINEAR_STARTS:
            raise InputError(f"--start {self.start}: use one of {', '.join(NONLINEAR_STARTS)}")
        if self.focal_length is not None and not self.focal_length > 0:
            raise InputError(f"--focal-length must be positive (sensor unit), got {self.focal_length}")


def add_point_method_arguments(p: argparse.ArgumentParser) -> None:
    """The options of the point-correspondence methods (Jain, Kasturi & Schunck, Machine Vision 1995, §10.2–10.4)."""
    g = p.add_argument_group("point correspondences (Tsai, affine, nonlinear methods)")
    g.add_argument("--points", metavar="FILE",
                   help="point file: Willson 'xw yw zw Xf Yf', OpenCV calib1.dat, Zhang Model.txt (+ dataN.txt), "
                   "or CSV x,y,z,u,v[,view]")
    g.add_argument("--points-format", choices=["willson", "calib1", "zhang", "csv"],
                   help="format of --points (default: from the file name)")
    g.add_argument("--points-unit", choices=["m", "mm", "cm", "in"],
                   help="length unit of the world points (default: the format's: willson mm, calib1 cm, "
                   "zhang in, csv m)")
    g.add_argument("--sensor", metavar="SENSOR.yaml",
                   help="sensor constants: dx, dy, ncx, nfx, image_size [, cx, cy] (default: pixel units)")
    g.add_argument("--sensor-dx", type=float, help="sensor element spacing in x (sensor unit), overrides SENSOR.yaml")
    g.add_argument("--sensor-dy", type=float, help="sensor element spacing in y (sensor unit)")
    g.add_argument("--ncx", type=float, help="sensor elements in x")
    g.add_argument("--nfx", type=float, help="pixels in a frame line")
    g.add_argument("--image-size", metavar="WxH", help="image size, e.g. 640x480 (when the files do not state it)")
    g.add_argument("--fix-center", action="store_true",
                   help="hold the image centre at the sensor's nominal one (cx, cy of SENSOR.yaml or the middle)")
    g.add_argument("--start", choices=list(NONLINEAR_STARTS), default="tsai",
                   help="--method nonlinear: start from Tsai's result (default) or from the initial conditions "
                   "of §10.4 (all angles, the principal-point correction and κ1..κ3 zero; needs --focal-length)")
    g.add_argument("--focal-length", type=float, metavar="F",
                   help="the lens' focal length in the sensor unit (pixels without --sensor), the f of "
                   "--start initial-conditions")


def point_options_from_args(a: argparse.Namespace) -> PointOptions:
    return PointOptions(fix_center=bool(a.fix_center), start=a.start, focal_length=a.focal_length)


# ---- generic methods --------------------------------------------------------------------------
@dataclass(frozen=True)
class GenericOptions:
    """``lattice_step``: pixel spacing of the calibrated rays (None: 1/40 of the width, at least 4 px)."""

    lattice_step: float | None = None


def add_generic_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("generic calibration (--method generic-central, generic-noncentral, generic-auto)")
    g.add_argument("--lattice-step", type=float,
                   help="pixel lattice step of the calibrated rays (default: 1/40 of the width)")


def generic_options_from_args(a: argparse.Namespace) -> GenericOptions:
    return GenericOptions(lattice_step=a.lattice_step)


# ---- self-calibration -------------------------------------------------------------------------
FEATURES = ("corners", "orb", "sift", "klt")
CAMERA_MODELS = ("p3", "p4", "p5")


#: The chains of ``--chain`` (``calib/selfcal/pipeline.py`` CHAINS): ``paper`` is seed 001's
#: method exactly, ``full`` adds every named stage.
SELFCAL_CHAINS = ("paper", "full")
#: The named stages added to the paper's chain, as the fields of :class:`SelfcalMethodOptions`.
SELFCAL_STAGES = ("reweight", "affine_bundle", "projective_bundle", "all_pairs", "bundle")


@dataclass(frozen=True)
class SelfcalMethodOptions:
    """``--method selfcal``: intrinsics ``camera_model`` (p3, p4, p5), the matches (``features``:
    corner ids of a several-face scene, or orb, sift, klt), the scale (``known_length`` (id_a, id_b,
    metres) or ``known_baseline_m``), and the chain: ``chain`` ``paper`` (Horaud, Csurka &
    Demirdjian 2000 exactly: consecutive motions, eq. 20 as written, the linear K of eq. 22, no
    bundle) or ``full`` (the default: every stage below), and each stage on (True) or off (False)
    over the chain's choice (None): ``reweight``, ``affine_bundle``, ``projective_bundle``,
    ``all_pairs``, ``bundle`` (the rig's bundle adjustment)."""

    camera_model: str = "p4"
    features: str = "corners"
    known_length: tuple[int, int, float] | None = None
    known_baseline_m: float | None = None
    chain: str = "full"
    reweight: bool | None = None
    affine_bundle: bool | None = None
    projective_bundle: bool | None = None
    all_pairs: bool | None = None
    bundle: bool | None = None

    def __post_init__(self) -> None:
        if self.camera_model not in CAMERA_MODELS:
            raise InputError(f"camera model {self.camera_model!r}: use one of {', '.join(CAMERA_MODELS)}")
        if self.features not in FEATURES:
            raise InputError(f"features {self.features!r}: use one of {', '.join(FEATURES)}")
        if self.chain not in SELFCAL_CHAINS:
            raise InputError(f"--chain {self.chain!r}: use one of {', '.join(SELFCAL_CHAINS)}")

    def stage_overrides(self) -> dict[str, bool]:
        """The stages set on or off over the chain's choice."""
        return {k: bool(getattr(self, k)) for k in SELFCAL_STAGES if getattr(self, k) is not None}


def add_selfcal_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``--method selfcal`` (an argument group of ``rigcal calibrate``)."""
    import argparse

    g = p.add_argument_group("self-calibration (--method selfcal)")
    g.add_argument("--camera-model", choices=list(CAMERA_MODELS), default="p4",
                   help="intrinsics of both cameras: p3 (α, u0, v0), p4 (α, kα, u0, v0; the default), "
                   "p5 (with skew)")
    g.add_argument("--known-length", metavar="ID_A,ID_B,METRES",
                   help="the distance between two tracked points (corner ids) that fixes the scale")
    g.add_argument("--known-baseline", type=float, metavar="METRES",
                   help="the distance between the camera centres: fixes the scale of selfcal; with a board, "
                   "the summary warns when the result differs from it by more than 2%% (a wrong square size "
                   "scales every length; default: a simulated session's truth.yaml)")
    g.add_argument("--features", choices=list(FEATURES), default="corners",
                   help="matches from the target's corner ids (default) or from natural features "
                   "(klt: corners tracked by Lucas-Kanade; needs positions close enough to track between)")
    g.add_argument("--chain", choices=list(SELFCAL_CHAINS), default="full",
                   help="paper: Horaud, Csurka & Demirdjian 2000 exactly (the consecutive motions, eq. 20 as "
                   "written, the linear K of eq. 22, no bundle); full (the default): the paper's chain with "
                   "every stage below. The stages that ran are recorded and printed")
    g.add_argument("--reweight", action=argparse.BooleanOptionalAction, default=None,
                   help="eq. 20 solved again with each motion weighted by its residual (full: on)")
    g.add_argument("--affine-bundle", action=argparse.BooleanOptionalAction, default=None,
                   help="the maximum-likelihood plane at infinity, affine motions and points after eq. 20 "
                   "(full: on)")
    g.add_argument("--projective-bundle", action=argparse.BooleanOptionalAction, default=None,
                   help="every projective motion and point refined jointly before eq. 20 (full: on)")
    g.add_argument("--all-pairs", action=argparse.BooleanOptionalAction, default=None,
                   help="the motions between every pair of positions in eqs. 20 and 22, not only the consecutive "
                   "ones (compositions of planar motions are general motions; full: on)")
    g.add_argument("--bundle", action=argparse.BooleanOptionalAction, default=None,
                   help="the rig's bundle adjustment over every position (full: on); --no-bundle: no bundle at "
                   "all (neither this nor the affine or projective bundle)")


def parse_known_length(text: str | None) -> tuple[int, int, float] | None:
    """``"12,47,0.2"`` -> (12, 47, 0.2); InputError naming the option otherwise."""
    import math

    if text is None:
        return None
    parts = [s.strip() for s in str(text).split(",")]
    try:
        if len(parts) != 3:
            raise ValueError
        a, b, length = int(parts[0]), int(parts[1]), float(parts[2])
    except (ValueError, IndexError):
        raise InputError(
            f"--known-length {text!r}: write ID_A,ID_B,METRES, e.g. 0,5,0.2 (two corner ids and their distance)"
        ) from None
    if not (math.isfinite(length) and length > 0):
        raise InputError(f"--known-length {text!r}: the distance must be a positive number of metres")
    return a, b, length


def selfcal_options_from_args(a: argparse.Namespace) -> SelfcalMethodOptions:
    """The options of ``--method selfcal``; ``--no-bundle`` turns off every bundle (InputError when
    another option turns one on)."""
    stages = {k: getattr(a, k) for k in SELFCAL_STAGES}
    if stages["bundle"] is False:
        on = [f"--{k.replace('_', '-')}" for k in ("affine_bundle", "projective_bundle") if stages[k]]
        if on:
            raise InputError(f"--no-bundle means no bundle at all, and {' and '.join(on)} asks for one: "
                             "give --no-bundle alone, or drop it")
        stages.update(affine_bundle=False, projective_bundle=False)
    return SelfcalMethodOptions(camera_model=a.camera_model, features=a.features,
                                known_length=parse_known_length(a.known_length), known_baseline_m=a.known_baseline,
                                chain=a.chain, **stages)


def options_dict(options: Any) -> dict[str, Any]:
    """A method's options as plain data (tuples as lists), for the file's provenance record."""
    from dataclasses import asdict

    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(options).items()}

