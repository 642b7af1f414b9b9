"""``rigcal calibrate SESSION --method generic-noncentral|generic-central|generic-auto`` on the
three-camera rig's session (rendered ChArUco frames of three 640x480 pinholes, three grids at
1.0-1.4 m): every camera of the session is one non-central camera (seed 002 §5, Table 5),
through detection and dense matching, checked against the simulated rig.

Bounds. The renderer's corners carry some 0.03-0.05 px of noise (blur 0.6 px, read noise 2
grey levels); at f = 704 px and 1.0-1.4 m that is 40-100 µm on a grid. Each ray is a line
through three grid points, so its residual has 2 of 6 components free: the bundle's RMS
ray-point distance is about sqrt(1/3) of the per-point error, 25-60 µm; the bound [10, 120] µm
takes the range of both factors. A line through three points 0.2 m apart carries that error to
the optical centres, 1 m behind the grids, some 5 times amplified (0.2-0.5 mm per line); the
centres are the average of several hundred lines, but the three grids' poses move every line
of a grid together, so the error does not average away: the bounds on the centre distances
(1.5 mm) and the grid poses (3 mrad, 2.5 mm at the grid's centre) are 5 times the single-point
error at the centre's lever, and 2-4 times what seed 3 gives (0.14-0.35 mm, 0.4-1.1 mrad,
0.36-0.69 mm).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from rigcal.app.cli import main
from rigcal.app.demos.generic import rig_board_poses, simulated_camera, write_rig_session
from rigcal.calib.generic.clusters import cluster_rays
from rigcal.calib.geometry import rotation_angle
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.drivers.sim.generic_scenes import rig_scene

SEED = 3


@pytest.fixture(scope="module")
def rig_session(tmp_path_factory):
    rig = simulated_camera("multicam")
    scene = rig_scene(rig, 3, np.random.default_rng(SEED))
    out = write_rig_session(tmp_path_factory.mktemp("rig") / "session", rig, scene, SEED)
    return out, rig, rig_board_poses(scene)


def _calibrate(rig_session, tmp_path, capsys, method: str):
    session = rig_session[0]
    out = tmp_path / f"{method}.yaml"
    status = main(["calibrate", str(session), "--method", method, "--json", "--no-progress", "--out", str(out),
                   "--recording", str(tmp_path / f"{method}.rrd")])
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    return status, summary, read_calibration(out)


@pytest.fixture(scope="module")
def noncentral(rig_session, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("nc")
    out = tmp / "nc.yaml"
    status = main(["calibrate", str(rig_session[0]), "--method", "generic-noncentral", "--no-progress",
                   "--out", str(out), "--recording", str(tmp / "nc.rrd")])
    return status, read_calibration(out)


def test_every_camera_of_the_session_is_one_noncentral_camera(rig_session, noncentral):
    status, cal = noncentral
    assert cal.method == "generic-noncentral" and list(cal.cameras) == ["rig"]
    g = cal.extra["generic"]
    assert sorted(g["rig_cameras"]) == ["cam0", "cam1", "cam2"]
    offsets = [g["rig_cameras"][c]["u_offset_px"] for c in ("cam0", "cam1", "cam2")]
    assert offsets[0] == 0 and offsets[1] >= 640 + g["lattice"]["step"] and offsets[2] - offsets[1] == offsets[1]
    assert g["images"] == 3 and g["unposed"] == []
    # rays in all three cameras' parts of the virtual image
    model = cal.cameras["rig"].model
    _, d = model.unproject(model.lattice.pixels())
    u = model.lattice.pixels()[np.all(np.isfinite(d), axis=1), 0]
    assert all(np.sum((u >= o) & (u < o + 640)) > 300 for o in offsets)
    assert 10e-6 < g["rms_m"] < 120e-6
    # the exit status is the verdict's
    assert status == (0 if cal.verdict.passed else 1)
    checks = {c.name: c for c in cal.verdict.checks}
    assert checks["generic_posed_grids"].passed and checks["generic_posed_grids"].value == 0


def test_the_rig_matches_the_simulated_rig(rig_session, noncentral):
    """Seed 002 Table 5's figures against the truth: the optical centres' distances (by clustering
    the rays) and the grids' poses relative to the reference grid."""
    _, rig, T_rig_board = rig_session
    cal = noncentral[1]
    model = cal.cameras["rig"].model
    o, d = model.unproject(model.lattice.pixels())
    ok = np.all(np.isfinite(d), axis=1)
    cl = cluster_rays(o[ok], d[ok], 3, rng=0)
    C = rig.centres()
    true = np.sort(np.linalg.norm(C[:, None] - C[None], axis=2).ravel())
    est = np.sort(np.linalg.norm(cl.centres[:, None] - cl.centres[None], axis=2).ravel())
    assert np.abs(est - true).max() < 1.5e-3
    views = {v.name: v.T_rig_board for v in cal.views}
    ref = cal.extra["generic"]["reference"]
    centre = np.array([0.6, 0.45, 0.0, 1.0])
    for name, T in views.items():
        if name == ref:
            continue
        e = np.linalg.inv(views[ref]) @ T
        t = np.linalg.inv(T_rig_board[int(ref)]) @ T_rig_board[int(name)]
        assert rotation_angle(e[:3, :3].T @ t[:3, :3]) < 3e-3
        assert np.linalg.norm((e - t) @ centre) < 2.5e-3


def test_auto_finds_the_rig_noncentral(rig_session, tmp_path, capsys):
    """generic-auto's central candidate misses the rig's rays: the nested F test is far above its
    threshold, the held-out error of the central model many times the non-central one's."""
    from rigcal.calib.generic.selection import F_THRESHOLD

    _, s_a, auto = _calibrate(rig_session, tmp_path, capsys, "generic-auto")
    sel = auto.extra["generic"]["selection"]
    assert auto.method == "generic-noncentral" and sel["model"] == "non-central" and s_a["rms_px"] < 0.1
    assert sel["F"] > 100 * F_THRESHOLD
    assert sel["cv_central_m"] > 5 * sel["cv_noncentral_m"]
    checks = {c.name: c for c in auto.verdict.checks}
    assert checks["generic_model_selection"].passed
