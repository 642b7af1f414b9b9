"""``rigcal calibrate`` on frames the simulator rendered through circular 200° lenses (the image
circle 0.94 of half the shorter side, dark outside it), mono and stereo, 22 views each, the
boards' corners past 90° off the axis.

The renderer's frames (blur 0.6 px, read noise 2 grey levels) leave the detector about 0.03 px
per coordinate on these 480 x 480 frames (``make bench``, bench_wide's rendered study); the RMS
bound 0.15 px is the issue's demand, and parameters are held to 3 σ of the truth. The verdict's
projection uncertainty is taken inside the lit image circle (``calib/image_circle.py``): outside
it no ray of the scene lands, and the uncertainty there (6.5 px for the mono lens) is no
calibration's to vouch for.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from scipy.optimize import least_squares

from rigcal.calib.detect import Detection
from rigcal.calib.image_circle import frame_circles
from rigcal.calib.models.base import model_class
from rigcal.drivers.sim.wide_lens import RIM_FRACTION
from rigcal.testing.cli import calibrate_keeping_detections, run_json
from rigcal.testing.wide_sessions import WIDE_TARGET, assert_within_sigma, write_wide_images

SIZE = (480, 480)
VIEWS = 22
FOV_DEG = 200.0
#: a three-term Kannala–Brandt lens (k4 = 0; a four-term one's k3 and k4 correlate beyond 0.99
#: on 200° data, which the verdict refuses), calibrated with k4 held at zero
THREE_TERMS = {"k4": 0.0}


def calibrate_with(detections, args: list[str], monkeypatch) -> tuple[int, dict]:
    """``rigcal calibrate ARGS --json`` on detections found before (the frames are read for their
    image circle, not detected again)."""
    import rigcal.app.services.calibrate as service

    monkeypatch.setattr(service, "detect_views", lambda *a, **k: detections)
    return run_json(["calibrate", *args])


@pytest.fixture(scope="module")
def mono(tmp_path_factory):
    """The mono folder, its truth, and ``rigcal calibrate --model fisheye --fix k4`` on it."""
    d = tmp_path_factory.mktemp("circular-mono")
    truth = write_wide_images(d, "kannala-brandt", VIEWS, shape=THREE_TERMS, seed=3, image_size=SIZE)
    out = tmp_path_factory.mktemp("circular-mono-out") / "cal.yaml"
    rc, s, dets = calibrate_keeping_detections([str(d), "--target", WIDE_TARGET, "--model", "fisheye",
                                                "--fix", "k4", "--out", str(out)])
    return d, truth, rc, s, dets, out


@pytest.fixture(scope="module")
def stereo(tmp_path_factory):
    """The stereo folder, its truth, and ``rigcal calibrate --model double-sphere`` on it."""
    d = tmp_path_factory.mktemp("circular-stereo")
    truth = write_wide_images(d, "double-sphere", VIEWS, stereo=True, seed=4, image_size=SIZE)
    out = tmp_path_factory.mktemp("circular-stereo-out") / "cal.yaml"
    rc, s, dets = calibrate_keeping_detections([str(d), "--left", "left*.png", "--right", "right*.png",
                                                "--target", WIDE_TARGET, "--model", "double-sphere",
                                                "--out", str(out)])
    return d, truth, rc, s, dets, out


@pytest.fixture(scope="module")
def stereo_auto(stereo, tmp_path_factory):
    """``rigcal calibrate --model auto`` (the default) on the stereo folder's detections."""
    folder, *_, found, _ = stereo
    out = tmp_path_factory.mktemp("circular-stereo-auto") / "cal.yaml"
    with pytest.MonkeyPatch.context() as mp:
        return calibrate_with(found, [str(folder), "--left", "left*.png", "--right", "right*.png", "--target",
                                      WIDE_TARGET, "--out", str(out)], mp)


def score_table(selection: dict) -> str:
    """The candidates' scores as a table, for the printout of a test."""
    rows = [f"{c['label']:34s} {c['delta'] if c['delta'] is not None else float('nan'):+12.1f} "
            f"{c['rms_px'] if c['rms_px'] is not None else float('nan'):.5f} px  {c.get('start') or ''}: "
            f"{c['rejected'] or 'accepted'}" for c in selection["candidates"]]
    return "\n".join([f"chosen {selection['chosen']}; BIC delta, RMS, start, verdict:", *rows])


def largest_corner_angle_deg(detections, truth) -> float:
    worst = 0.0
    for cam, views in detections.items():
        for d in views.values():
            if d is not None and len(d):
                _, rays = truth.models[cam].unproject(np.asarray(d.q))
                worst = max(worst, float(np.degrees(np.arccos(np.clip(rays[:, 2], -1, 1))).max()))
    return worst


def representation_error_px(name: str, estimate: dict[str, float], terms: list[str], lens,
                            angle_deg: float) -> float:
    """The largest pixel distance (over rays out to ``angle_deg``) between ``lens`` and the best
    ``name`` model with ``terms`` free (its other shape terms held at zero), fitted to the exact
    projection from the calibration's ``estimate`` of it: how closely that model can represent
    the lens, with no noise."""
    cls = model_class(name)
    a, phi = np.meshgrid(np.radians(np.linspace(1.0, angle_deg, 50)), np.linspace(0, 2 * np.pi, 36, endpoint=False))
    rays = np.stack([np.sin(a) * np.cos(phi), np.sin(a) * np.sin(phi), np.cos(a)], axis=-1).reshape(-1, 3)
    q = lens.project(rays)
    core = {"fx", "fy", "cx", "cy", "xi", "alpha", "beta"}
    free = [n for n in cls.example().param_names if n in core or n in terms]
    values = {n: (float(estimate[n]) if n in free else 0.0) for n in cls.example().param_names}
    m0 = cls.from_values(lens.image_size, values)
    names = list(m0.param_names)
    idx = [names.index(n) for n in free]

    def residual(x):
        p = m0.params.copy()
        p[idx] = x
        return (m0.with_params(p).project(rays) - q).ravel()

    fit = least_squares(residual, m0.params[idx], x_scale="jac")
    return float(np.linalg.norm(fit.fun.reshape(-1, 2), axis=1).max())


def test_a_circular_fisheye_calibrates_and_is_trustworthy_inside_its_image_circle(mono):
    _, truth, rc, s, (dets, _), _ = mono
    assert rc == 0, s["verdict"]["line"]
    assert s["ok"] is True and s["verdict"]["status"] == "pass"
    assert s["views"] >= 20
    assert largest_corner_angle_deg(dets, truth) > 90.0
    cam = s["cameras"]["cam0"]
    assert cam["model"] == "kannala-brandt"
    assert cam["rms_px"] <= 0.15
    assert_within_sigma(cam["params"], cam["sigma"], truth.models["cam0"], 3.0, fixed=("k4",))
    (u,) = [c for c in s["verdict"]["checks"] if c["name"] == "uncertainty"]
    assert u["pass"] is True and u["value"] <= 0.5


def test_the_image_circle_is_the_lit_disc_of_the_frames(mono):
    folder, truth, *_ = mono
    lens = truth.models["cam0"]
    (circle,) = frame_circles({"cam0": {p.stem: p for p in folder.glob("view*.png")}}).values()
    # the rim is where the lens puts the rays at 100°: 0.94 × 240 px from the principal point;
    # the field stop's edge is blurred (0.6 px) and the fit is to the lit pixels' edge
    assert circle.radius_px == pytest.approx(RIM_FRACTION * 240.0, abs=1.0)
    assert circle.cx == pytest.approx(lens.param("cx"), abs=0.3)
    assert circle.cy == pytest.approx(lens.param("cy"), abs=0.3)


def test_the_calibration_records_the_image_circle(mono):
    *_, out = mono
    circle = yaml.safe_load(out.read_text())["extra"]["image_circle"]["cam0"]
    assert circle["radius_px"] == pytest.approx(RIM_FRACTION * 240.0, abs=1.0)


def test_auto_picks_a_model_that_represents_the_mono_lens(mono, tmp_path, monkeypatch):
    folder, truth, _, _, found, _ = mono
    dets = found[0]
    rc, s = calibrate_with(found, [str(folder), "--target", WIDE_TARGET, "--out", str(tmp_path / "c.yaml")],
                           monkeypatch)
    assert rc == 0, s["verdict"]["line"]
    sel = s["model_selection"]
    noise = sel["noise_px"]["cam0"]
    err = representation_error_px(sel["model"], s["cameras"]["cam0"]["params"], sel["terms"], truth.models["cam0"],
                                  largest_corner_angle_deg(dets, truth))
    # the chosen model holds the lens, at every ray out to the largest corner angle, closer than
    # the detector's noise per coordinate (a double sphere by EUCM: 0.030 px, which it does not)
    assert err < noise, f"{sel['chosen']} represents the lens to {err:.3g} px (noise {noise:.3g} px)"
    assert s["cameras"]["cam0"]["rms_px"] <= 0.15
    # the lens's own class reaches one minimum from both its starts: the wide start and the model
    # converted from the best other class's fit (omnidir's: 0.035 px, double sphere 0.060, EUCM 0.057)
    kb = next(c for c in sel["candidates"] if c["label"] == "kannala-brandt k1 k2 k3 k4")
    assert set(kb["starts"]) == {"wide start", "converted from omnidir"}, kb["starts"]
    assert kb["starts"]["converted from omnidir"] == pytest.approx(kb["starts"]["wide start"], rel=1e-6)
    assert kb["start"] == "wide start"  # the same minimum: the start an explicit fit solves from


def test_a_circular_wide_stereo_head_calibrates_from_rendered_frames(stereo):
    _, truth, rc, s, (dets, _), out = stereo
    assert rc == 0, s["verdict"]["line"]
    assert s["ok"] is True
    circles = yaml.safe_load(out.read_text())["extra"]["image_circle"]
    for cam in ("cam0", "cam1"):
        assert circles[cam]["radius_px"] == pytest.approx(RIM_FRACTION * 240.0, abs=1.0)
    assert s["views"] >= 20
    assert largest_corner_angle_deg(dets, truth) > 90.0
    for cam in ("cam0", "cam1"):
        c = s["cameras"][cam]
        assert c["model"] == "double-sphere"
        assert c["rms_px"] <= 0.15
        assert_within_sigma(c["params"], c["sigma"], truth.models[cam], 3.0)
    assert s["baseline_m"] == pytest.approx(np.linalg.norm(truth.T_rig_cam["cam1"][:3, 3]), abs=1e-3)


def test_auto_picks_a_model_that_represents_the_stereo_lenses(stereo, stereo_auto):
    _, truth, _, _, found, _ = stereo
    dets = found[0]
    rc, s = stereo_auto
    assert rc == 0, s["verdict"]["line"]
    sel = s["model_selection"]
    angle = largest_corner_angle_deg(dets, truth)
    for cam in ("cam0", "cam1"):
        err = representation_error_px(sel["model"], s["cameras"][cam]["params"], sel["terms"], truth.models[cam],
                                      angle)
        assert err < sel["noise_px"][cam], f"{sel['chosen']} represents {cam}'s lens to {err:.3g} px"
        assert s["cameras"][cam]["rms_px"] <= 0.15


def test_a_view_that_outlier_rejection_leaves_with_3_corners_is_skipped_and_named(mono, tmp_path, monkeypatch):
    """One view cut to 12 corners, 9 of them moved 0.3 px (10 × the detector's noise, too little for
    the wide start to refuse the view): the rejection leaves it 3 corners, too few to fix its pose,
    and the run leaves it out, names it and calibrates the rest."""
    folder, truth, _, _, (dets, sizes), _ = mono
    spoiled = {"cam0": dict(dets["cam0"])}
    d = spoiled["cam0"]["5"]
    keep = np.linspace(0, len(d.ids) - 1, 12).round().astype(int)
    q = np.asarray(d.q)[keep].copy()
    turn = np.random.default_rng(0).uniform(0, 2 * np.pi, 9)
    q[:9] += 0.3 * np.column_stack([np.cos(turn), np.sin(turn)])
    spoiled["cam0"]["5"] = Detection(d.ids[keep], q, d.p_board[keep])
    rc, s = calibrate_with((spoiled, sizes), [str(folder), "--target", WIDE_TARGET, "--model", "fisheye",
                                                "--fix", "k4", "--out", str(tmp_path / "c.yaml")], monkeypatch)
    assert rc == 0, s.get("verdict", s)
    assert s["skipped_views"] == [{"camera": "cam0", "view": "5", "reason":
                                   "3 of its 12 corners left after outlier rejection, fewer than 4"}]
    assert s["views"] == len([v for v in dets["cam0"].values() if len(v)]) - 1
    assert s["cameras"]["cam0"]["rms_px"] <= 0.15
    assert_within_sigma(s["cameras"]["cam0"]["params"], s["cameras"]["cam0"]["sigma"], truth.models["cam0"], 3.0,
                        fixed=("k4",))


def test_auto_fits_the_double_sphere_at_the_optimum_of_an_explicit_double_sphere_fit(stereo, stereo_auto):
    """Converted from the Kannala–Brandt fit, the double sphere of this head lands in a second
    minimum (ξ 0.25, α 0.71: 0.0393 px RMS against 0.0382 px); the wide start the explicit
    ``--model double-sphere`` solves from finds the lens. Auto starts each wide class from both and
    keeps the lower cost: its double-sphere candidate is the explicit fit's optimum, and with it
    the lens's own model has the lowest BIC."""
    _, _, rc_explicit, explicit, _, _ = stereo
    rc, s = stereo_auto
    sel = s["model_selection"]
    print(score_table(sel))
    assert rc == 0 and rc_explicit == 0, s["verdict"]["line"]
    by = {c["label"]: c for c in sel["candidates"]}
    ds = by["double-sphere"]
    # the same corners (the explicit fit's inliers are the reference's) at the same sum of squares
    assert ds["points"] == explicit["points"]
    assert ds["rms_px"] ** 2 * ds["points"] == pytest.approx(explicit["rms_px"] ** 2 * explicit["points"], rel=1e-6)
    assert ds["start"] == "wide start"
    assert ds["starts"]["converted from kannala-brandt"] > 1.01 * ds["starts"]["wide start"], ds["starts"]
    # the choice: the lowest BIC among the refitted candidates no check refused
    accepted = [c for c in sel["candidates"] if c["rejected"] is None and not c["predicted"]]
    assert sel["chosen"] == min(accepted, key=lambda c: c["score"])["label"] == "double-sphere"
    assert all(c["delta"] > 0 for c in accepted if c["label"] != "double-sphere")
    for cam in ("cam0", "cam1"):
        assert s["cameras"][cam]["params"] == pytest.approx(explicit["cameras"][cam]["params"], rel=1e-5)
