"""On the simulated rig (sim:stereo on sim:turntable): a plan that covers only the image centre is
reported as under-covered with the regions named, and capturing the suggested poses lowers the
calibrated σ of the intrinsics (rigcal's own calibration), against as many centre poses."""

from __future__ import annotations

import pytest

from rigcal.app.capture.engine import run_plan
from rigcal.app.capture.plan import load_plan
from rigcal.app.capture.session import Session
from rigcal.app.methods.board import calibrate_detections, model_options
from rigcal.calib.rig_from_boards import CalibrationOptions
from rigcal.drivers.sim.devices import set_world
from rigcal.drivers.sim.world import turntable_stereo_world
from rigcal.drivers.specs import open_camera, open_stage


@pytest.fixture
def world():
    w = turntable_stereo_world(seed=1)
    set_world(w)
    yield w
    set_world(None)


def _capture(tmp_path, world, name, poses):
    plan = load_plan({"schema_version": 1, "target": world.target_spec, "camera": "sim:stereo",
                      "stage": {"device": "sim:turntable", "axes": {"A": {"unit": "deg", "min": -360, "max": 360}}},
                      "gates": {"motion_check": False}, "poses": poses})
    session = Session.create(tmp_path / name, meta={"plan": plan.raw, "target": world.target_spec})
    dets = {}

    class Keep:
        def capture_pose(self, i, fs, d, pos, gates):
            dets[f"{name}{i}"] = d

    summary = run_plan(plan, open_camera("sim:stereo?supersample=1"), open_stage("sim:turntable"), session,
                       target=world.target, recorder=Keep())
    assert summary.state == "done" and summary.rejected == []
    return summary, dets


def _sigma(world, *parts):
    # cam0 alone: the σ of its intrinsics is the point, and a mono solve keeps the test short
    dets = {"cam0": {v: d["cam0"] for part in parts for v, d in part.items()}}
    name, opts = model_options("pinhole")
    cal = calibrate_detections(dets, {"cam0": (1280, 800)}, CalibrationOptions(model=name, model_options=opts),
                               world.target)
    return cal


def test_centre_only_turntable_plan_and_its_suggestions(tmp_path, world):
    summary, centre = _capture(tmp_path, world, "c", [{"sweep": {"A": [-8, 8, 8]}}])
    cov = summary.coverage
    missing = " | ".join(cov["missing"])
    for cam in ("cam0", "cam1"):
        for region in ("left 20 %", "right 20 %", "top 20 %", "bottom 20 %"):
            assert f"no corners in the {region} of {cam}" in missing
        assert f"no tilt beyond +20° about y in {cam}" in missing
        assert f"no tilt beyond -20° about y in {cam}" in missing
    # a turntable turns the board: it cannot bring it nearer or to the image's edges
    unreachable = " | ".join(cov["unreachable"])
    assert "corners in the top 20 % (cam0, cam1)" in unreachable and "distances beyond" in unreachable
    angles = sorted(s["position"]["A"] for s in cov["suggestions"])
    assert len(angles) == 2 and angles[0] < -20 and angles[1] > 20

    _, guided = _capture(tmp_path, world, "g", [{"A": a} for a in angles])
    _, more = _capture(tmp_path, world, "m", [{"A": -6.0}, {"A": 6.0}])
    cal_more = _sigma(world, centre, more)
    cal_guided = _sigma(world, centre, guided)
    s_more, s_guided = cal_more.cameras["cam0"].sigma, cal_guided.cameras["cam0"].sigma
    for n in ("fx", "fy", "cy"):
        assert s_guided[n] < 0.4 * s_more[n], (n, s_guided[n], s_more[n])
    assert s_guided["cx"] < 1.2 * s_more["cx"]
    # the smaller σ is honest: the guided estimate of fx is within 3 σ of the truth
    true_fx = world.cameras["cam0"][0].param("fx")
    assert abs(cal_guided.cameras["cam0"].model.param("fx") - true_fx) < 3 * s_guided["fx"]
    print({n: (round(s_more[n], 4), round(s_guided[n], 4)) for n in ("fx", "fy", "cx", "cy", "k1", "k2")})
