"""Sensitivity study of stereo self-calibration (seed 001 §VI-A, Fig. 1, Tables I–II).

The simulated rig of the paper's tables (512 x 512 images, α ≈ 1530 px, baseline 0.2 m, 1 m
from the scene) moves before one of two set-ups (:data:`SETUPS`):

- ``object``: the paper's calibration object, three mutually orthogonal ChArUco faces of 8 x 8
  squares of 30 mm, 147 corners (the paper's 150 features) used only as 2-D tracks (the paper's
  "calibrated data" case);
- ``natural``: three textured faces of 0.24 m with 100 random features each, as natural interest
  points tracked over the sequence; Tables I and II come from such natural data.

The study (Fig. 1), on the object: per cell — noise 0.1 or 0.5 px per coordinate, 2 to 8
motions, general or planar (distinct planes) motions — TRIALS seeded trials run the paper's chain
(``SelfCalOptions.for_chain("paper")``: the consecutive motions, eq. 20 as written, the linear K
of eq. 22, no bundle) once and solve K for the P3, P4 and P5 cameras from the same infinite
homographies. The errors are |dα|, |dkα|, |du0|, |dv0| relative to α in % (the paper's eq. 27
and tables).

Against Tables I and II, at 0.5 px with 5 general and 6 planar motions, on both set-ups
(COMPARE_TRIALS trials, P4): the median errors of one column per named stage (:data:`STAGES`),
each adding one stage to the one before — the paper's chain exactly; + reweighting (of eq. 20);
+ affine bundle; + projective bundle; + all pairs (the motions between every pair of positions:
in the planar case their compositions are general motions, so the planar motions stop being
used as planar); full (+ the rig's bundle) — beside the paper's figures; and, since each of the
paper's figures is one real run, the share of our trials at or below it for the paper's chain,
and at or below half of it for the full chain. The planar case's paper column is the
planar-only case of Corollary 1.2 (6 planar motions in distinct planes, used as planar). Seen:
"+ projective bundle" equals "+ affine bundle" to three figures, since the affine bundle reaches
the same maximum-likelihood optimum from either start.

Run: ``python -m bench.bench_selfcal [--trials N] [--out DIR]``: prints the tables, and writes
``selfcal_study.md`` and ``selfcal_study.png`` (the distributions of Fig. 1, drawn with OpenCV)
to DIR. ``make bench`` runs :func:`run`, which writes them to ``bench/out``.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import cv2
import numpy as np

from rigcal.calib.errors import RigcalError
from rigcal.calib.selfcal.paper_tables import PAPER_TABLES
from rigcal.calib.selfcal.pipeline import SelfCalOptions, StereoView, linear_intrinsics, self_calibrate
from rigcal.drivers.sim import scenes as sc

NOISE_PX = (0.1, 0.5)
MOTIONS = tuple(range(2, 9))
KINDS = ("general", "planar")
MODELS = ("p3", "p4", "p5")
PARAMS = ("alpha", "k_alpha", "u0", "v0")
TRIALS = 50
COMPARE_TRIALS = 60
SIZE = (512, 512)
#: Worker processes (the machine's two cores).
WORKERS = 2

#: Seed 001 Tables I (5 general motions) and II (6 planar motions): relative errors in %,
#: left camera (α, kα, u0, v0) then right camera.
PAPER = {kind: {side: t[side] for side in ("left", "right")} for kind, t in PAPER_TABLES.items()}

#: The comparison's columns: each adds one named stage (``calib/selfcal/pipeline.py`` ADDITIONS)
#: to the column before; the last is the full chain, rigcal's default.
STAGES: tuple[tuple[str, dict[str, bool]], ...] = (
    ("paper chain", {}),
    ("+ reweighting", {"reweight": True}),
    ("+ affine bundle", {"reweight": True, "affine_bundle": True}),
    ("+ projective bundle", {"reweight": True, "affine_bundle": True, "projective_bundle": True}),
    ("+ all pairs", {"reweight": True, "affine_bundle": True, "projective_bundle": True, "all_pairs": True}),
    ("full", {"reweight": True, "affine_bundle": True, "projective_bundle": True, "all_pairs": True,
              "bundle": True}),
)

SETUPS: dict[str, Callable[[int], sc.Scene]] = {
    "object": lambda seed: sc.orthogonal_charuco_scene(squares=8),
    "natural": lambda seed: sc.textured_planes_scene(np.random.default_rng(seed + 7919), 0.24, 100),
}


def _rel(K: np.ndarray, K_true: np.ndarray) -> np.ndarray:
    d = np.array([K[0, 0] - K_true[0, 0], K[1, 1] - K_true[1, 1], K[0, 2] - K_true[0, 2], K[1, 2] - K_true[1, 2]])
    return np.abs(d) / K_true[0, 0] * 100.0


def simulate(kind: str, n_motions: int, noise_px: float, seed: int,
             setup: str = "object") -> tuple[list[StereoView], sc.StereoRig]:
    """The stereo views of one trial (seeded) of the set-up."""
    rng = np.random.default_rng(seed)
    scene = SETUPS[setup](seed)
    rig = sc.paper_rig()
    seq = sc.rig_motions(scene, rig, n_motions, kind, rng, distance_m=1.0)
    obs = sc.observe_points(scene, rig, seq.T_world_rig, noise_px, rng)
    return [StereoView(v.ids, v.q["cam0"], v.q["cam1"]) for v in obs], rig


def trial(kind: str, n_motions: int, noise_px: float, seed: int) -> dict[str, np.ndarray] | None:
    """Linear K of the left camera per model: {model: (α, kα, u0, v0)} estimates; None if refused."""
    views, _ = simulate(kind, n_motions, noise_px, seed)
    try:
        r = self_calibrate(views, SIZE, SIZE, SelfCalOptions.for_chain("paper", camera_model="p4", robust=False))
        out = {}
        for m in MODELS:
            K, _ = linear_intrinsics(r, m)
            out[m] = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]])
        return out
    except RigcalError:
        return None


def _study_trial(args: tuple[float, str, int, int]) -> dict[str, np.ndarray] | None:
    noise, kind, n, t = args
    return trial(kind, n, noise, seed=10_000 * n + 100 * KINDS.index(kind) + t + int(noise * 1e6))


def study(trials: int = TRIALS) -> tuple[list[dict], dict]:
    """Rows (median and 90th percentile per parameter, failures) and the raw estimates per cell."""
    K_true = sc.paper_rig().cameras["cam0"][0].K()
    rows, raw = [], {}
    cells = [(noise, kind, n) for noise in NOISE_PX for kind in KINDS for n in MOTIONS]
    with ProcessPoolExecutor(WORKERS) as ex:
        results = list(ex.map(_study_trial, [(*c, t) for c in cells for t in range(trials)], chunksize=4))
    for k, (noise, kind, n) in enumerate(cells):
        cell = results[k * trials:(k + 1) * trials]
        failed = sum(r is None for r in cell)
        for m in MODELS:
            e = np.array([r[m] for r in cell if r is not None]).reshape(-1, 4)
            raw[(noise, kind, n, m)] = e
            err = np.array([_rel(np.array([[x[0], 0, x[2]], [0, x[1], x[3]], [0, 0, 1]]), K_true) for x in e])
            row = {"noise_px": noise, "motions": kind, "n": n, "model": m, "trials": trials, "refused": failed}
            for j, p in enumerate(PARAMS):
                row[f"{p} med %"] = float(np.median(err[:, j])) if err.size else float("nan")
                row[f"{p} p90 %"] = float(np.percentile(err[:, j], 90)) if err.size else float("nan")
            rows.append(row)
    return rows, raw


def _compare_trial(args: tuple[str, str, int, int]) -> np.ndarray | None:
    """Errors (len(STAGES), 2, 4): one row per column of :data:`STAGES`; left, right; α kα u0 v0.
    The "+ all pairs" column is the full chain before its rig bundle (the same run)."""
    setup, kind, n, t = args
    views, rig = simulate(kind, n, 0.5, seed=900_000 + 1000 * n + t, setup=setup)
    truth = [rig.cameras[c][0].K() for c in ("cam0", "cam1")]
    out = []
    try:
        for name, stages in STAGES:
            if name == "+ all pairs":
                continue
            r = self_calibrate(views, SIZE, SIZE, SelfCalOptions.for_chain("paper", camera_model="p4", **stages))
            if name == "full":
                out.append((r.linear.K_left, r.linear.K_right))
            out.append((r.K_left, r.K_right))
    except RigcalError:
        return None
    return np.array([[_rel(K, Kt) for K, Kt in zip(Ks, truth, strict=True)] for Ks in out])


def bundle_comparison(trials: int = COMPARE_TRIALS) -> list[dict]:
    """Per set-up, case, camera and parameter: the paper's figure, our median per column of
    :data:`STAGES`, and the shares of trials at or below the paper (paper chain) and at or below
    half of it (full chain), at 0.5 px, P4."""
    rows = []
    cases = [(setup, kind, n) for setup in SETUPS for kind, n in (("general", 5), ("planar", 6))]
    with ProcessPoolExecutor(WORKERS) as ex:
        results = list(ex.map(_compare_trial, [(*c, t) for c in cases for t in range(trials)], chunksize=2))
    for k, (setup, kind, n) in enumerate(cases):
        e = np.array([r for r in results[k * trials:(k + 1) * trials] if r is not None])
        for s, side in enumerate(("left", "right")):
            paper = np.array(PAPER[kind][side])
            for j, p in enumerate(PARAMS):
                row = {"set-up": setup, "case": f"{n} {kind}", "camera": side, "param": p,
                       "table": PAPER_TABLES[kind]["table"], "paper %": float(paper[j])}
                for c, (name, _) in enumerate(STAGES):
                    row[f"{name} %"] = float(np.median(e[:, c, s, j]))
                row["paper chain <= paper"] = float(np.mean(e[:, 0, s, j] <= paper[j]))
                row["full <= paper/2"] = float(np.mean(e[:, -1, s, j] <= paper[j] / 2))
                row["trials"] = int(e.shape[0])
                rows.append(row)
    return rows


def plot(raw: dict, path: Path) -> None:
    """Fig. 1 of the paper: α against kα, and u0 against v0, for each noise level (all models and
    numbers of motions), one colour per camera model; the truth crossed in black."""
    K_true = sc.paper_rig().cameras["cam0"][0].K()
    colours = {"p3": (40, 40, 220), "p4": (40, 160, 40), "p5": (220, 100, 30)}
    W, H, pad = 420, 420, 50
    canvas = np.full((2 * H, 2 * W, 3), 255, np.uint8)
    spans = [(K_true[0, 0], K_true[1, 1], 60.0), (K_true[0, 2], K_true[1, 2], 60.0)]
    for row, noise in enumerate(NOISE_PX):
        for col, (cx, cy, half) in enumerate(spans):
            half = half * (0.3 if noise < 0.3 else 1.0)
            x0, y0 = col * W, row * H
            cv2.rectangle(canvas, (x0 + pad, y0 + pad), (x0 + W - 10, y0 + H - pad), (0, 0, 0), 1)

            def to_px(x: float, y: float, x0=x0, y0=y0, cx=cx, cy=cy, half=half) -> tuple[int, int]:
                u = x0 + pad + (x - (cx - half)) / (2 * half) * (W - pad - 10)
                v = y0 + H - pad - (y - (cy - half)) / (2 * half) * (H - 2 * pad)
                return int(round(u)), int(round(v))

            for (nz, _kind, _n, m), e in raw.items():
                if nz != noise or e.size == 0:
                    continue
                a, b = (e[:, 0], e[:, 1]) if col == 0 else (e[:, 2], e[:, 3])
                for x, y in zip(a, b, strict=True):
                    if abs(x - cx) < half and abs(y - cy) < half:
                        cv2.circle(canvas, to_px(x, y), 1, colours[m], -1)
            u, v = to_px(cx, cy)
            cv2.drawMarker(canvas, (u, v), (0, 0, 0), cv2.MARKER_CROSS, 16, 2)
            title = ("alpha / k alpha" if col == 0 else "u0 / v0") + f"  noise {noise} px  (+-{half:.0f} px)"
            cv2.putText(canvas, title, (x0 + pad, y0 + 30), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for k, (m, c) in enumerate(colours.items()):  # the legend, in the bottom margin
        cv2.putText(canvas, m.upper(), (pad + 60 * k, 2 * H - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, c, 2, cv2.LINE_AA)
    cv2.imwrite(str(path), canvas)


def markdown(rows: list[dict]) -> str:
    from .common import markdown_table

    return markdown_table(rows)


def run(trials: int = TRIALS, out: Path | None = Path("bench/out"),
        compare_trials: int = COMPARE_TRIALS) -> dict[str, list[dict]]:
    """``make bench`` tables: the study (one row per cell and model) and the comparison with the
    paper's tables; both written with the plot to ``out`` (None: nothing written)."""
    rows, raw = study(trials)
    tables = {"Sensitivity study (the paper's chain, object)": rows,
              "Against seed 001 Tables I-II, one column per named stage (0.5 px, P4, both set-ups)":
                  bundle_comparison(compare_trials)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "selfcal_study.md").write_text(
            "".join(f"## {title}\n\n{markdown(table)}\n\n" for title, table in tables.items()))
        plot(raw, out / "selfcal_study.png")
    return tables


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=TRIALS)
    ap.add_argument("--compare-trials", type=int, default=COMPARE_TRIALS)
    ap.add_argument("--out", type=Path, default=Path("bench/out"))
    a = ap.parse_args(argv)
    for title, table in run(a.trials, a.out, a.compare_trials).items():
        print(f"## {title}\n\n{markdown(table)}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
