"""``rigcal calibrate BAG --topics LEFT,RIGHT``: ROS 1 bags, ROS 2 db3 and MCAP files written from a
simulated stereo session calibrate as the session does; frame selection thins a 30 Hz recording.

The session is the simulated stereo head before the turntable (6 poses from -32° to 32°, 480×300,
one ray per pixel) captured through the engine; the bags hold its frames as they were written.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore

from rigcal.app.cli import main
from rigcal.calib.io.calibration_yaml import read_calibration
from rigcal.testing.bags import COMPRESSED, IMAGE, raw, write_messages
from rigcal.testing.bags import compressed as png_message
from rigcal.testing.verdicts import failed_checks

TOPICS = ("/left/image_raw", "/right/image_raw")
T0_NS = 1_734_500_000_000_000_000  # a wall-clock stamp, as a recorder writes
PERIOD_NS = 33_333_333  # 30 Hz
TARGET = "charuco:11x8:0.030:0.022:DICT_5X5_100"
#: what every calibration here fails: one sweep of ±32° leaves the image's outer regions without a
#: corner (projection σ above the verdict's 0.5 px there), so none is TRUSTWORTHY and each exits 1;
#: six views or fewer are also too few for the cross-validation's two halves of four
UNCOVERED = {"coverage", "uncertainty", "rig_uncertainty"}
FEW_VIEWS = UNCOVERED | {"cross_validation"}
#: the parameters of the lens --model auto chooses for each camera of this session
K1_ONLY = ("fx", "fy", "cx", "cy", "k1")


def write_bag(path: Path, kind: str, frames: list[list[np.ndarray]], *, compressed: bool = False,
              skew_ns: int = 200_000) -> Path:
    """A bag of ``kind`` (ros1, db3, mcap) with one topic per camera: frame set k stamped
    T0 + k/30 s, the right frame ``skew_ns`` later, logged 2 ms after the exposure; raw mono8
    Image, or PNG CompressedImage."""
    messages = []
    for k, images in enumerate(frames):
        for c, (topic, img) in enumerate(zip(TOPICS, images)):
            t = T0_NS + k * PERIOD_NS + c * skew_ns
            messages.append((topic, COMPRESSED, t, png_message(img, ".png", "mono8; png compressed ")) if compressed
                            else (topic, IMAGE, t, raw(img, "mono8")))
    return write_messages(path, kind, messages, log_delay_ns=2_000_000)


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> dict:
    """A simulated stereo session (6 turntable poses) and its frames, read back from the PNGs."""
    from rigcal.app.capture.engine import run_plan
    from rigcal.app.capture.plan import load_plan
    from rigcal.app.capture.session import Session
    from rigcal.app.demos.turntable import demo_plan
    from rigcal.drivers.sim.devices import set_world
    from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world
    from rigcal.drivers.specs import open_camera, open_stage

    out = tmp_path_factory.mktemp("bag") / "session"
    world = turntable_stereo_world(seed=3, image_size=(480, 300), render_options=RenderOptions(supersample=1))
    set_world(world)
    try:
        plan = demo_plan(world, 6)
        # 12.8° steps: the whole board in both cameras, and the corners at its edges move 7.7 px or more
        plan["poses"] = [{"A": round(float(a), 6)} for a in np.linspace(-32.0, 32.0, 6)]
        s = Session.create(out, meta={"plan": plan, "target": world.target_spec, "camera": "sim:stereo",
                                      "stage": "sim:turntable", "scenario": "bag-test"})
        run = run_plan(load_plan(plan), open_camera("sim:stereo"), open_stage("sim:turntable"), s,
                       target=world.target)
        assert run.ok, run.to_dict()
    finally:
        set_world(None)
    frames = [[cv2.imread(str(out / "frames" / cam / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED) for cam in ("cam0", "cam1")]
              for k in range(6)]
    return {"path": out, "frames": frames, "world": world}


def calibrate_json(capsys, *argv: str, fails: set[str]) -> dict:
    """``rigcal calibrate … --json``'s summary; it exits 1 with the verdict's checks ``fails`` failed."""
    status = main(["calibrate", *argv, "--json"])
    captured = capsys.readouterr()
    s = json.loads(captured.out.strip().splitlines()[-1])
    assert status == 1 and s["ok"] is False, captured.err
    assert failed_checks(s) == fails, s["verdict"]["line"]
    return s


@pytest.fixture(scope="module")
def session_result(session, tmp_path_factory) -> dict:
    import contextlib
    import io

    out = tmp_path_factory.mktemp("session-cal") / "cal.yaml"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["calibrate", str(session["path"]), "--out", str(out), "--json"]) == 1
    s = json.loads(buf.getvalue().strip().splitlines()[-1])
    assert failed_checks(out) == failed_checks(s) == FEW_VIEWS, s["verdict"]["line"]
    return s


def _params(result: dict) -> dict[str, float]:
    return {f"{cam}.{n}": v for cam, c in result["cameras"].items() for n, v in c["params"].items()}


@pytest.mark.parametrize("kind,compressed", [("ros1", False), ("db3", False), ("mcap", False), ("mcap", True)])
def test_a_bag_of_the_session_calibrates_as_the_session(session, session_result, tmp_path, capsys, kind, compressed):
    """Every frame kept (``--select all``): the same 6 views, the same corners, the same solve, so
    every parameter of both cameras and the baseline within 1e-9 relative of the session's."""
    bag = write_bag(tmp_path / f"rec{'.bag' if kind == 'ros1' else ''}", kind, session["frames"],
                    compressed=compressed)
    out = tmp_path / "cal.yaml"
    s = calibrate_json(capsys, str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "all",
                       "--out", str(out), fails=FEW_VIEWS)
    ref, got = _params(session_result), _params(s)
    # --model auto (the default) chose the pinhole with k1 alone for both cameras on these six views
    assert set(got) == set(ref) == {f"{cam}.{n}" for cam in ("cam0", "cam1") for n in K1_ONLY}
    worst = max(abs(got[k] - ref[k]) / max(abs(ref[k]), 1e-12) for k in ref)
    assert worst <= 1e-9, {k: (got[k], ref[k]) for k in ref}
    print(f"{kind}{' png' if compressed else ''}: largest relative parameter difference bag vs session {worst:.3g}")
    assert abs(s["baseline_m"] - session_result["baseline_m"]) <= 1e-9 * session_result["baseline_m"]
    assert s["views"] == session_result["views"] == 6 and s["points"] == session_result["points"]
    assert abs(s["rms_px"] - session_result["rms_px"]) <= 1e-9 * session_result["rms_px"]
    b = s["bag"]
    assert b["matched"] == 6 and b["unmatched"] == {TOPICS[0]: 0, TOPICS[1]: 0}
    assert b["kept"] == 6 and b["dropped_fraction"] == 0.0 and b["stamp_source"] == "header"
    extra = read_calibration(out).extra["bag"]
    assert extra["topics"] == {"cam0": TOPICS[0], "cam1": TOPICS[1]}
    assert [v["view"] for v in extra["selection"]["views"]] == [str(k) for k in range(6)]
    assert extra["selection"]["views"][3]["messages"] == {TOPICS[0]: 3, TOPICS[1]: 3}
    assert abs(extra["largest_skew_s"] - 200e-6) < 1e-9


def test_a_30hz_slow_sweep_is_thinned_by_target_motion_within_one_sigma(session, tmp_path, capsys):
    """A recording that dwells 8 frames (0.27 s at 30 Hz) at each of 6 poses, each frame with its
    own sensor noise: the motion rule keeps one view per pose (87.5 % dropped, ≥ 80 % required) and
    every parameter of both cameras stays within 1σ (the selection's own σ) of the calibration
    from all 48 frame sets."""
    rng = np.random.default_rng(11)
    frames = []
    for images in session["frames"]:
        for _ in range(8):
            frames.append([np.clip(img.astype(float) + rng.normal(0.0, 1.0, img.shape), 0, 255).round()
                           .astype(np.uint8) for img in images])
    bag = write_bag(tmp_path / "sweep.bag", "ros1", frames)
    every = calibrate_json(capsys, str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "all",
                           "--out", str(tmp_path / "all.yaml"), fails=UNCOVERED)
    out = tmp_path / "sel.yaml"
    sel = calibrate_json(capsys, str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--out", str(out),
                         fails=FEW_VIEWS)
    assert every["bag"]["kept"] == 48 and every["views"] == 48
    assert sel["bag"]["select"] == "motion"
    assert sel["bag"]["kept"] == 6 and sel["views"] == 6
    assert sel["bag"]["dropped"] == {"too_soon": 0, "no_target": 0, "still": 42}
    assert sel["bag"]["dropped_fraction"] == pytest.approx(0.875) and sel["bag"]["dropped_fraction"] >= 0.8
    ratios = {}
    for cam in ("cam0", "cam1"):
        c_sel, c_all = sel["cameras"][cam], every["cameras"][cam]
        for name, value in c_sel["params"].items():
            ratios[f"{cam}.{name}"] = abs(value - c_all["params"][name]) / c_sel["sigma"][name]
    # --model auto chose the same lens (k1 alone) from 6 and from 48 views, so the parameters compare
    assert all(set(r["cameras"][cam]["params"]) == set(K1_ONLY) for r in (sel, every) for cam in ("cam0", "cam1"))
    assert len(ratios) == 10 and max(ratios.values()) <= 1.0, ratios
    record = read_calibration(out).extra["bag"]["selection"]
    views = record["views"]
    assert [v["view"] for v in views] == [str(8 * k) for k in range(6)]  # the first frame of every dwell
    assert views[0]["reason"] == "first view" and all(v["reason"].startswith("target moved") for v in views[1:])
    moved = [float(v["reason"].split()[2]) for v in views[1:]]
    assert min(moved) >= 7.0 and record["min_motion_px"] == pytest.approx(0.01 * np.hypot(480, 300))
    assert views[1]["stamp_s"] - views[0]["stamp_s"] == pytest.approx(8 / 30, abs=1e-6)
    print("selection vs all frames, |Δ|/σ per parameter:", {k: round(v, 3) for k, v in ratios.items()})


def test_a_time_step_keeps_one_frame_set_per_interval(session, tmp_path, capsys):
    """``--select time:0.2`` at 30 Hz keeps frame sets 0, 6, 12, …: 10 of 60, decided on the stamps."""
    frames = [images for images in session["frames"] for _ in range(10)]
    bag = write_bag(tmp_path / "sweep.bag", "ros1", frames)
    out = tmp_path / "cal.yaml"
    s = calibrate_json(capsys, str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "time:0.2",
                       "--out", str(out), fails=UNCOVERED)
    views = read_calibration(out).extra["bag"]["selection"]["views"]
    assert [int(v["view"]) for v in views] == list(range(0, 60, 6))
    assert s["bag"]["kept"] == 10 and s["bag"]["dropped"]["too_soon"] == 50 and s["views"] == 10
    assert {v["reason"] for v in views} == {"time step"}


def test_right_frames_beyond_the_skew_are_dropped_and_counted(session, tmp_path, capsys):
    """Right frames 12 ms after the left ones (more than the 10 ms default): nothing matches and the
    command says to raise --max-skew; with --max-skew 0.015 all 6 pairs match again."""
    bag = write_bag(tmp_path / "late.bag", "ros1", session["frames"], skew_ns=12_000_000)
    status = main(["calibrate", str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "all",
                   "--out", str(tmp_path / "c.yaml")])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--max-skew" in err[0]
    s = calibrate_json(capsys, str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "all",
                       "--max-skew", "0.015", "--out", str(tmp_path / "c.yaml"), fails=FEW_VIEWS)
    assert s["bag"]["matched"] == 6 and s["views"] == 6


def test_dropped_frames_leave_their_partners_unmatched(session, tmp_path, capsys):
    """The recorder lost left frame 2 and right frame 5: 4 pairs match, one frame left over per topic."""
    path = tmp_path / "lossy.bag"
    ts = get_typestore(Stores.ROS1_NOETIC)
    Image, Header, Time = (ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header",
                                                 "builtin_interfaces/msg/Time"))
    with Writer1(path) as w:
        conns = [w.add_connection(t, "sensor_msgs/msg/Image", typestore=ts) for t in TOPICS]
        for k, images in enumerate(session["frames"]):
            for c, img in enumerate(images):
                if (c, k) in ((0, 2), (1, 5)):
                    continue
                t = T0_NS + k * PERIOD_NS
                msg = Image(header=Header(seq=k, stamp=Time(sec=t // 10**9, nanosec=t % 10**9), frame_id=""),
                            height=300, width=480, encoding="mono8", is_bigendian=0, step=480, data=img.reshape(-1))
                w.write(conns[c], t, ts.serialize_ros1(msg, "sensor_msgs/msg/Image"))
    s = calibrate_json(capsys, str(path), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "all",
                       "--out", str(tmp_path / "c.yaml"), fails=FEW_VIEWS)
    assert s["bag"]["messages"] == {TOPICS[0]: 5, TOPICS[1]: 5}
    assert s["bag"]["matched"] == 4 and s["bag"]["unmatched"] == {TOPICS[0]: 1, TOPICS[1]: 1}
    assert s["views"] == 4


def test_a_topic_not_in_the_bag_is_refused_with_the_image_topics_it_has(session, tmp_path, capsys):
    bag = write_bag(tmp_path / "rec.bag", "ros1", session["frames"][:3])
    out = tmp_path / "c.yaml"
    status = main(["calibrate", str(bag), "--topics", "/left/image_raw,/right/image_rect", "--target", TARGET,
                   "--out", str(out)])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert "'/right/image_rect'" in err[0] and "/left/image_raw (3 Image)" in err[0] and "/right/image_raw" in err[0]
    assert not out.exists()
    # without --topics a bag of two image topics is refused the same way
    assert main(["calibrate", str(bag), "--target", TARGET, "--out", str(out)]) == 2
    assert "choose them" in capsys.readouterr().err


def test_bag_options_need_a_bag(session, tmp_path, capsys):
    status = main(["calibrate", str(session["path"]), "--topics", "/a,/b", "--out", str(tmp_path / "c.yaml")])
    assert status == 2
    assert "--topics go with a ROS bag" in capsys.readouterr().err
    bag = write_bag(tmp_path / "rec.bag", "ros1", session["frames"][:3])
    assert main(["calibrate", str(bag), "--topics", ",".join(TOPICS), "--target", TARGET, "--select", "motion:-1",
                 "--out", str(tmp_path / "c.yaml")]) == 2
    assert "is not a rule" in capsys.readouterr().err


def test_a_damaged_bag_is_refused_by_name(tmp_path, capsys):
    bad = tmp_path / "broken.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    status = main(["calibrate", str(bad), "--target", TARGET, "--out", str(tmp_path / "c.yaml")])
    assert status == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.bag" in err[0] and "cannot be read" in err[0]



def test_capture_plays_a_bag_as_its_camera(session, tmp_path, capsys):
    """``rigcal capture --camera replay:BAG?topics=…``: each pose grabs the bag's next matched pair,
    written to the session as the frames it holds."""
    bag = write_bag(tmp_path / "rec.bag", "ros1", session["frames"])
    plan = tmp_path / "plan.yaml"
    plan.write_text(f"schema_version: 1\ntarget: {TARGET}\ncamera: sim:stereo\n"
                    "stage: {device: 'sim:turntable', axes: {A: {unit: deg, min: -360, max: 360}}}\n"
                    "settle_s: 0.0\nshots: 1\ngates: {motion_check: false}\nposes: [{A: 0}, {A: 10}, {A: 20}]\n")
    out = tmp_path / "cap"
    status = main(["capture", "--plan", str(plan), "--out", str(out), "--camera",
                   f"replay:{bag}?topics={','.join(TOPICS)}", "--no-progress", "--json"])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert json.loads(captured.out.strip().splitlines()[-1])["captured"] == 3
    for k in range(3):
        for c, cam in enumerate(("cam0", "cam1")):
            img = cv2.imread(str(out / "frames" / cam / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
            assert np.array_equal(img, session["frames"][k][c])
