"""The capture service: what rigcal capture and the desktop program run, on the simulated rig.

One small simulated sweep (4 poses at 640x400) is captured once through ``rigcal capture`` and
shared; the tests copy it before changing anything.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import yaml

from rigcal.app.capture.detections import DETECTION_COUNTER, load_detections
from rigcal.app.capture.session import POSES_FILE, Session
from rigcal.app.cli.run import main
from rigcal.app.demos.turntable import demo_plan
from rigcal.app.services.capture import CaptureObserver, CaptureOptions, dry_run_capture, run_capture
from rigcal.drivers.sim.devices import set_world
from rigcal.drivers.sim.world import RenderOptions, turntable_stereo_world

POSES = 4


@pytest.fixture(scope="module")
def world():
    w = turntable_stereo_world(seed=0, image_size=(640, 400), render_options=RenderOptions(supersample=1))
    set_world(w)
    yield w
    set_world(None)


@pytest.fixture(scope="module")
def captured(world, tmp_path_factory):
    """The sweep captured through the command line; with the number of detections it ran."""
    root = tmp_path_factory.mktemp("capture")
    plan = root / "plan.yaml"
    plan.write_text(yaml.safe_dump(demo_plan(world, POSES), sort_keys=False))
    DETECTION_COUNTER.reset()
    rc = main(["capture", "--plan", str(plan), "--out", str(root / "session"), "--no-progress", "--json"])
    assert rc == 0
    return {"plan": plan, "session": root / "session", "detections_run": DETECTION_COUNTER.count}


def test_a_capture_detects_each_frame_once_and_stores_the_corners(captured):
    # two cameras, one grab per pose (the demo plan has no motion check), no retries on a still board
    assert captured["detections_run"] == 2 * POSES
    session = Session.open(captured["session"])
    for i in range(POSES):
        dets = load_detections(session, i)
        assert set(dets) == {"cam0", "cam1"} and all(len(d) > 20 for d in dets.values())


def test_a_resume_detects_the_poses_already_captured_no_more(captured, tmp_path, capsys):
    """A capture stopped after 2 of 4 poses is resumed: its coverage counts the 2 poses already
    there from their stored corners, and only the 2 new poses' frames are detected."""
    out = tmp_path / "session"
    shutil.copytree(captured["session"], out)
    lines = (out / POSES_FILE).read_text().splitlines(keepends=True)
    (out / POSES_FILE).write_text("".join(lines[:2]))  # as if it stopped after pose 1
    for i in (2, 3):
        (out / "detections" / f"{i:06d}.npz").unlink()
    capsys.readouterr()
    DETECTION_COUNTER.reset()
    assert main(["capture", "--resume", str(out), "--no-progress", "--json"]) == 0
    assert DETECTION_COUNTER.count == 2 * 2  # poses 2 and 3, two cameras; none for poses 0 and 1
    d = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert d["captured"] == 2 and d["skipped"] == 2
    # the final coverage holds all four poses: the earlier two came from the store
    assert all(c["views"] == POSES for c in d["coverage"]["cameras"].values()), d["coverage"]


def test_the_service_tells_its_observer_every_pose_and_writes_the_truth(world, captured, tmp_path):
    class Follow(CaptureObserver):
        def __init__(self):
            self.events = []

        def session_ready(self, session, total):
            self.events.append(("session", total))

        def engine_started(self, engine):
            self.events.append(("engine", engine.state.value))

        def capture_pose(self, index, frameset, detections, reported, gates):
            self.events.append(("pose", index, sorted(detections), round(reported["A"], 6)))

        def progress(self, done, total, message=""):
            self.events.append(("progress", done, total))

    follow = Follow()
    result = run_capture(CaptureOptions(plan=captured["plan"], out=tmp_path / "s", record=False,
                                        truth=world.truth_dict), follow)
    assert result.ok and result.summary.captured == POSES and result.session == tmp_path / "s"
    angles = [s["A"] for s in demo_plan(world, POSES)["poses"]]
    assert follow.events[:2] == [("session", POSES), ("engine", "idle")]
    poses = [e for e in follow.events if e[0] == "pose"]
    assert poses == [("pose", i, ["cam0", "cam1"], round(a, 6)) for i, a in enumerate(angles)]
    assert [e[1:] for e in follow.events if e[0] == "progress"] == [(i, POSES) for i in range(1, POSES + 1)]
    truth = yaml.safe_load((tmp_path / "s" / "truth.yaml").read_text())
    assert truth["rig"]["baseline_m"] == pytest.approx(world.truth_dict()["rig"]["baseline_m"])
    assert not (tmp_path / "s" / "recording.rrd").exists()


def test_a_resume_with_another_plan_is_refused_before_anything_moves(world, captured, tmp_path):
    from rigcal.app.capture.plan import PlanError

    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(demo_plan(world, POSES + 1), sort_keys=False))
    before = (captured["session"] / POSES_FILE).read_text()
    with pytest.raises(PlanError, match=f"the plan {other} differs from the plan stored in"):
        run_capture(CaptureOptions(plan=other, resume=captured["session"]))
    assert (captured["session"] / POSES_FILE).read_text() == before


def test_dry_run_of_the_sweep_checks_the_simulated_turntable(world, captured):
    d = dry_run_capture(CaptureOptions(plan=captured["plan"]))
    assert d.ok and d.captures == POSES and len(d.moves) == POSES
    assert d.limits_checked == "sim:turntable soft limits" and d.limits == {"A": "A [-360, 360] deg"}
    assert Path(captured["plan"]).is_file()
