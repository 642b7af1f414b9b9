"""Generic calibration (seed 002) on the simulated cameras: our Tables 3 and 4 beside the
report's, model selection over 10 seeds, and time and peak memory against grids and rays.

``python -m bench.bench_generic [table3|table4|selection|scaling]`` prints one table each;
``run()`` (``make bench``) returns all rows, each naming its table.
"""

from __future__ import annotations

import sys
import time
import tracemalloc
from typing import Any

import numpy as np

from rigcal.app.demos.generic import SETUPS, simulate
from rigcal.calib.generic.calibrate import calibrate_auto, calibrate_central, calibrate_noncentral, relax_to_noncentral
from rigcal.calib.generic.matches import Lattice
from rigcal.calib.generic.validation import turntable_circles
from rigcal.drivers.sim.generic_scenes import covering_targets, exact_matches, grids_around, turntable_scene

from .common import markdown_table

#: seed 002 Table 3: camera -> {model: (images, rays, points, RMS %)}
REPORT_T3 = {
    "pinhole": {"C": (3, 217, 651, 0.04)},
    "fisheye": {"C": (23, 508, 2314, 0.12), "NC": (23, 342, 1712, 0.10)},
    "spherical": {"C": (24, 380, 1441, 2.94), "NC": (24, 447, 1726, 0.37)},
    "hyperbolic": {"C": (24, 293, 1020, 0.40), "NC": (24, 190, 821, 0.34)},
    "multicam": {"NC": (3, 1156, 3468, 0.69)},
}
#: seed 002 Table 4: camera -> (grids, central %, non-central %)
REPORT_T4 = {"fisheye": (14, 0.64, 0.49), "spherical": (19, 2.40, 1.60), "hyperbolic": (12, 0.81, 1.17)}


def _calibrations(kind: str, m: Any) -> dict[str, Any]:
    if kind == "multicam":
        return {"NC": calibrate_noncentral(m)}
    c = calibrate_central(m)
    return {"C": c, "NC": relax_to_noncentral(m, c)}


def table3(seed: int = 0) -> list[dict[str, Any]]:
    rows = []
    for kind in ("pinhole", "fisheye", "hyperbolic", "spherical", "multicam"):
        exact = _calibrations(kind, simulate(kind, seed, noise_px=0.0)[2])
        t0 = time.perf_counter()
        noisy = _calibrations(kind, simulate(kind, seed, noise_px=0.1)[2])
        seconds = time.perf_counter() - t0
        for model, cal in noisy.items():
            rep = REPORT_T3[kind].get(model)
            rows.append({
                "table": "3", "camera": kind, "model": model, "images": cal.n_images, "rays": cal.n_rays,
                "points": cal.n_points, "rms_percent_0.1px": cal.rms_percent,
                "rms_percent_noise_free": exact[model].rms_percent,
                "report_images": rep[0] if rep else "", "report_rays": rep[1] if rep else "",
                "report_points": rep[2] if rep else "", "report_rms_percent": rep[3] if rep else "",
                "seconds_both_models": seconds,
            })
    return rows


#: turntable setups: kind -> (positions, step deg, start deg, pixel the axis stands on, distance m)
TURNTABLES = {
    "fisheye": (14, 8.0, -52.0, None, 0.4),
    "spherical": (19, 6.0, -54.0, (239.5, 120.0), 0.35),
    "hyperbolic": (12, 8.0, -44.0, (239.5, 100.0), 0.35),
}


def table4(seed: int = 0) -> list[dict[str, Any]]:
    rows = []
    P = np.array([(x, y, 0.0) for x in np.linspace(0, 0.3, 5) for y in np.linspace(0, 0.225, 4)])
    for kind, (n, step, start, look, dist) in TURNTABLES.items():
        cam, _, m = simulate(kind, seed, noise_px=0.1)
        fine = Lattice.covering(cam.image_size, m.lattice.step)
        cals = _calibrations(kind, m)
        sc, angles = turntable_scene(cam, n, step, start_deg=start, distance_m=dist,
                                     look_px=None if look is None else np.array(look))
        tm = exact_matches(cam, fine, sc, noise_px=0.1, rng=np.random.default_rng(77 + seed), min_pixels=0)
        row: dict[str, Any] = {"table": "4", "camera": kind, "grids": n}
        for model, cal in cals.items():
            try:
                row[f"{model}_circle_rms_percent"] = turntable_circles(cal, tm.grids, angles, P, rng=seed).rms_percent
            except Exception as e:  # noqa: BLE001 - a grid outside the calibrated area: say which
                row[f"{model}_circle_rms_percent"] = f"failed: {e}"
        rep = REPORT_T4[kind]
        row.update(report_grids=rep[0], report_C=rep[1], report_NC=rep[2])
        rows.append(row)
    return rows


def selection(seeds: int = 10) -> list[dict[str, Any]]:
    """The model chosen by generic-auto on ``seeds`` simulations of each camera (test-sized scenes,
    the spherical mirror with the report's 24 grids)."""
    configs = {
        "pinhole": (5, {}, 20.0), "fisheye": (14, {"size_rad": (1.5, 1.9)}, 16.0),
        "hyperbolic": (12, {"size_rad": (1.2, 1.6)}, 16.0),
        # the report's 24 grids: with 12 a scene may chain only half its grids and hide the mirror's
        # non-centrality in the noise (one seed in ten at 0.1 px)
        "spherical": (24, {"size_rad": (1.5, 2.2), "distance_m": (0.3, 0.6)}, 16.0), "multicam": (3, {}, 12.0),
    }
    from rigcal.app.demos.generic import simulated_camera
    from rigcal.drivers.sim.generic_scenes import rig_scene

    rows = []
    for kind, (n, opts, step) in configs.items():
        chosen, axial, F, G = [], [], [], []
        t0 = time.perf_counter()
        for seed in range(seeds):
            cam = simulated_camera(kind)
            rng = np.random.default_rng(seed)
            scene = rig_scene(cam, n, rng) if kind == "multicam" else grids_around(
                cam, covering_targets(cam, n, rng), rng, **opts)
            m = exact_matches(cam, Lattice.covering(cam.image_size, step), scene, noise_px=0.1,
                              rng=np.random.default_rng(500 + seed), min_pixels=10)
            a = calibrate_auto(m, rng=seed)
            chosen.append(a.choice.model)
            axial.append(a.choice.axial)
            F.append(a.choice.F)
            G.append(a.choice.rank_gap)
        expected = SETUPS[kind][3]
        Ff = np.array(F, dtype=float)
        G = np.array(G, dtype=float)
        rows.append({
            "table": "selection", "camera": kind, "seeds": seeds, "expected": expected,
            "correct": sum(c == expected for c in chosen), "axial": sum(axial),
            "F_min": float(np.nanmin(Ff)), "F_max": float(np.nanmax(Ff)),
            "rank_gap_min": float(np.nanmin(G)), "rank_gap_max": float(np.nanmax(G)),
            "seconds_per_seed": (time.perf_counter() - t0) / seeds,
        })
    return rows


def scaling(seed: int = 0) -> list[dict[str, Any]]:
    """Central calibration of the 200° fisheye: time and peak traced memory against grids and rays."""
    rows = []
    for n, step in ((5, 12.0), (10, 12.0), (15, 12.0), (23, 16.0), (23, 12.0), (23, 8.0)):
        cam, _, m = simulate("fisheye", seed, grids=n, noise_px=0.1)
        if step != m.lattice.step:  # the same scene on another lattice
            rng = np.random.default_rng(seed)
            scene = grids_around(cam, covering_targets(cam, n, rng, initial=5), rng, **SETUPS["fisheye"][1])
            m = exact_matches(cam, Lattice.covering(cam.image_size, step), scene, noise_px=0.1,
                              rng=np.random.default_rng(10_000 + seed), min_pixels=10)
        t0 = time.perf_counter()
        cal = calibrate_central(m)
        seconds = time.perf_counter() - t0
        tracemalloc.start()
        calibrate_central(m)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        rows.append({"table": "scaling", "camera": "fisheye", "grids": n, "lattice_px": step,
                     "rays": cal.n_rays, "points": cal.n_points, "seconds": seconds, "peak_MB": peak / 2**20,
                     "rms_percent": cal.rms_percent})
    return rows


def solvers(seed: int = 0) -> list[dict[str, Any]]:
    """The generic bundle with the rays eliminated by a Schur complement against the whole sparse
    system factored (the previous solver), side by side on the fisheye and spherical demos'
    central calibrations (23-24 grids): time ratio and how far apart the optima are."""
    import rigcal.calib.generic.bundle as gb
    import rigcal.calib.generic.calibrate as gc

    rows = []
    real = gb.bundle_adjust_generic
    for kind in ("fisheye", "spherical"):
        m = simulate(kind, seed, noise_px=0.1)[2]
        out: dict[str, Any] = {}
        best = {"schur": float("inf"), "sparse": float("inf")}
        for _ in range(2):
            for solver in best:
                gc.bundle_adjust_generic = lambda *a, _s=solver, **k: real(*a, solver=_s, **k)
                try:
                    t0 = time.perf_counter()
                    out[solver] = calibrate_central(m)
                    best[solver] = min(best[solver], time.perf_counter() - t0)
                finally:
                    gc.bundle_adjust_generic = real
        a, b = out["schur"], out["sparse"]
        ok = np.all(np.isfinite(a.directions) & np.isfinite(b.directions), axis=1)
        rows.append({"table": "solvers", "camera": kind, "grids": a.n_images, "rays": a.n_rays,
                     "schur_s": best["schur"], "sparse_s": best["sparse"],
                     "time_ratio": best["schur"] / best["sparse"],
                     "rms_rel_diff": abs(a.rms_m - b.rms_m) / b.rms_m,
                     "max_ray_diff": float(np.max(np.abs(a.directions[ok] - b.directions[ok])))})
    return rows


PARTS = {"table3": table3, "table4": table4, "selection": selection, "scaling": scaling, "solvers": solvers}


def run() -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    for f in PARTS.values():
        rows += f()
    return rows


if __name__ == "__main__":
    for name in sys.argv[1:] or list(PARTS):
        print(f"\n### {name}\n")
        print(markdown_table(PARTS[name]()), flush=True)
