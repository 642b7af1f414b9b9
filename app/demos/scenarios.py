"""Demo scenarios: a simulated session of a named kind, and the calibration and validation that
belong to it. ``rigcal demo --list`` names them; each solver adds its own here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class DemoRequest:
    """What the user asked of ``rigcal demo``: where, how many poses, which model, which seed."""

    out: Path
    poses: int | None = None
    model: str = "pinhole"
    seed: int = 0
    progress: bool = True


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    run: Callable[[DemoRequest], dict[str, Any]]


def _turntable_stereo(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.turntable import run_turntable_demo

    return run_turntable_demo(req)


def _turntable_only(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.turntable import run_turntable_demo

    return run_turntable_demo(req, scenario="turntable-only", tilt=False)


def _turntable_step_error(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.turntable import run_turntable_demo

    return run_turntable_demo(req, step_error_deg=0.1, scenario="turntable-step-error")


def _selfcal_general(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.selfcal import run_selfcal_demo

    return run_selfcal_demo(req, "general")


def _selfcal_planar(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.selfcal import run_selfcal_demo

    return run_selfcal_demo(req, "planar")


def _wide_fisheye(req: DemoRequest) -> dict[str, Any]:
    from rigcal.app.demos.wide import run_wide_demo

    return run_wide_demo(req)


def _generic(kind: str, from_images: bool = False) -> Callable[[DemoRequest], dict[str, Any]]:
    def run(req: DemoRequest) -> dict[str, Any]:
        from rigcal.app.demos.generic import run_generic_demo

        return run_generic_demo(req, kind, from_images=from_images)

    return run


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in [
        Scenario("turntable-stereo", "stereo head before a ChArUco board on a turntable that stands on a tilt "
                 "cradle: capture a sweep and tilted poses to the image corners, calibrate the rig, validate the "
                 "turntable axis and the whole image against the truth", _turntable_stereo),
        Scenario("turntable-only", "as turntable-stereo, on the turntable alone: its sweep leaves the image's "
                 "outer 20 % without corners, and the verdict says NOT TRUSTWORTHY and what to capture",
                 _turntable_only),
        Scenario("turntable-step-error", "as turntable-stereo, with a stage that turns 0.1 deg too far at "
                 "every step: the validation measures the error", _turntable_step_error),
        Scenario("selfcal-general", "stereo head moved by 5 general motions before three orthogonal ChArUco "
                 "faces: self-calibrate from the corner tracks alone, compare with the truth", _selfcal_general),
        Scenario("selfcal-planar", "as selfcal-general, with 6 planar motions in distinct planes", _selfcal_planar),
        Scenario("wide-fisheye", "a 220 degree full-frame fisheye before a chessboard, its corners past 90 degrees, "
                 "one frame of another camera among the frames: started without homographies, that frame named "
                 "and left out, the lens against the truth", _wide_fisheye),
        Scenario("generic-pinhole", "generic calibration of a pinhole camera from 3 grids (Ramalingam, Sturm & "
                 "Lodha 2005): the model chosen (central) and the RMS in % of scene size", _generic("pinhole")),
        Scenario("generic-fisheye", "generic calibration of a 200 degree fisheye from 23 overlapping grids: "
                 "central chosen, rays against the truth", _generic("fisheye")),
        Scenario("generic-hyperbolic", "generic calibration of a central hyperbolic catadioptric camera from "
                 "24 grids", _generic("hyperbolic")),
        Scenario("generic-spherical", "generic calibration of a spherical-mirror camera from 24 grids: central, "
                 "then relaxed to non-central, which the model selection chooses", _generic("spherical")),
        Scenario("generic-multicam", "three pinhole cameras calibrated as one non-central camera from 3 grids; "
                 "optical centres by clustering the rays; the folder is also the rig's rendered session",
                 _generic("multicam")),
        Scenario("generic-fisheye-images", "as generic-fisheye, from rendered ChArUco images through detection "
                 "and dense matching; every grid left out named", _generic("fisheye", from_images=True)),
        Scenario("generic-spherical-images", "as generic-spherical, from rendered ChArUco images through "
                 "detection and dense matching; every grid left out named", _generic("spherical", from_images=True)),
    ]
}
