"""The session store: layout, atomic frames, append-only records, torn tails after a crash."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from rigcal.app.capture.session import PoseRecord, Session, SessionError


def _record(s: Session, i: int, rng: np.random.Generator) -> tuple[PoseRecord, dict]:
    imgs = {c: rng.integers(0, 256, (12, 16), dtype=np.uint8) for c in ("cam0", "cam1")}
    frames = {c: s.write_frame(c, i, im) for c, im in imgs.items()}
    rec = PoseRecord(i, {"A": 10.0 * i}, {"A": 10.0 * i + 0.01}, frames, 1e-4 * i, {"ok": True}, 1000.0 + i)
    return rec, imgs


def test_create_write_and_reopen_round_trip(tmp_path):
    rng = np.random.default_rng(1)
    s = Session.create(tmp_path / "s", meta={"target": "chessboard:9x6:0.03", "cameras": ["cam0", "cam1"]})
    assert (tmp_path / "s" / "frames").is_dir() and s.results_dir == tmp_path / "s" / "results"
    images = {}
    for i in range(3):
        rec, imgs = _record(s, i, rng)
        s.append_record(rec)
        images[i] = imgs
    s2 = Session.open(tmp_path / "s")
    assert s2.meta["schema_version"] == 1 and s2.meta["software"].startswith("rigcal ")
    assert s2.camera_names == ["cam0", "cam1"] and s2.target_spec == "chessboard:9x6:0.03"
    recs = s2.records()
    assert [r.index for r in recs] == [0, 1, 2]
    assert recs[2].commanded == {"A": 20.0} and recs[2].reported == {"A": 20.01} and recs[2].skew_s == 2e-4
    assert recs[1].frames["cam1"] == tmp_path / "s" / "frames" / "cam1" / "000001.png"
    for i, imgs in images.items():
        for c, im in imgs.items():
            assert np.array_equal(cv2.imread(str(recs[i].frames[c]), cv2.IMREAD_UNCHANGED), im)
    # frame paths inside poses.jsonl are relative to the session, so a session can be moved
    line = json.loads((tmp_path / "s" / "poses.jsonl").read_text().splitlines()[0])
    assert line["frames"] == {"cam0": "frames/cam0/000000.png", "cam1": "frames/cam1/000000.png"}
    assert s2.first_missing(5) == 3 and s2.first_missing(3) is None


def test_torn_last_line_is_ignored_and_cut_before_the_next_append(tmp_path):
    rng = np.random.default_rng(2)
    s = Session.create(tmp_path / "s", meta={})
    for i in range(2):
        s.append_record(_record(s, i, rng)[0])
    f = tmp_path / "s" / "poses.jsonl"
    whole = f.read_bytes()
    f.write_bytes(whole + b'{"index": 2, "commanded": {"A": 2')  # power cut in the middle of a write
    s2 = Session.open(tmp_path / "s")
    assert [r.index for r in s2.records()] == [0, 1] and s2.first_missing(4) == 2
    s2.append_record(_record(s2, 2, rng)[0])
    assert [r.index for r in Session.open(tmp_path / "s").records()] == [0, 1, 2]
    assert f.read_bytes().startswith(whole) and f.read_bytes().count(b"\n") == 3


def test_bad_line_in_the_middle_names_the_line(tmp_path):
    rng = np.random.default_rng(3)
    s = Session.create(tmp_path / "s", meta={})
    s.append_record(_record(s, 0, rng)[0])
    f = tmp_path / "s" / "poses.jsonl"
    f.write_bytes(f.read_bytes() + b"garbage\n")
    with pytest.raises(SessionError, match="line 2"):
        Session.open(tmp_path / "s").records()


def test_record_needs_its_frames_on_disk_first(tmp_path):
    s = Session.create(tmp_path / "s", meta={})
    rec = PoseRecord(0, {}, {}, {"cam0": s.frame_path("cam0", 0)}, 0.0, {}, 0.0)
    with pytest.raises(SessionError, match="not on disk"):
        s.append_record(rec)
    assert s.records() == []


def test_create_refuses_existing_sessions_and_open_refuses_non_sessions(tmp_path):
    Session.create(tmp_path / "s", meta={})
    with pytest.raises(SessionError, match="already a session"):
        Session.create(tmp_path / "s", meta={})
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(SessionError, match="not empty"):
        Session.create(tmp_path / "full", meta={})
    with pytest.raises(SessionError, match="session.yaml is missing"):
        Session.open(tmp_path / "full")
    (tmp_path / "s" / "session.yaml").write_text("schema_version: 9\n")
    with pytest.raises(SessionError, match="schema_version 9"):
        Session.open(tmp_path / "s")


def test_temporaries_left_by_a_crash_are_cleaned(tmp_path):
    s = Session.create(tmp_path / "s", meta={})
    (tmp_path / "s" / "frames" / "cam0").mkdir(parents=True)
    (tmp_path / "s" / "frames" / "cam0" / ".tmp-123-000004.png").write_bytes(b"half a png")
    assert s.clean_temporaries() == 1
    assert not list((tmp_path / "s").rglob(".tmp-*"))


def test_a_session_takes_one_capture_at_a_time_and_a_killed_holder_frees_it(tmp_path):
    import subprocess
    import sys

    from rigcal.app.capture.session import SessionBusyError

    s = Session.create(tmp_path / "s", meta={})
    with s.lock():
        with pytest.raises(SessionBusyError, match="being captured by another process"):
            with Session.open(tmp_path / "s").lock():
                pass
    with s.lock():  # released on exit
        pass
    # a holder killed with SIGKILL leaves no stale lock
    code = ("import sys, time; from rigcal.app.capture.session import Session; l = Session.open(sys.argv[1]).lock(); "
            "l.__enter__(); print('locked', flush=True); time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "s")], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "locked"
    with pytest.raises(SessionBusyError):
        with s.lock():
            pass
    p.kill()
    p.wait(10)
    with s.lock():
        pass


# ---- hostile and damaged sessions -------------------------------------------------------------
def _session_with(tmp_path, n: int = 3) -> Session:
    rng = np.random.default_rng(5)
    s = Session.create(tmp_path / "s", meta={"cameras": ["cam0", "cam1"]})
    for i in range(n):
        s.append_record(_record(s, i, rng)[0])
    return Session.open(tmp_path / "s")


def _rewrite_line(s: Session, no: int, **changes) -> None:
    f = s.path / "poses.jsonl"
    lines = f.read_text().splitlines()
    d = json.loads(lines[no])
    d.update(changes)
    lines[no] = json.dumps(d)
    f.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize(
    "frame", ["/etc/passwd", "../../x.png", "frames/../../outside.png", "", "frames/cam0/\u0000.png"]
)
def test_frame_paths_leading_outside_the_session_are_refused(tmp_path, frame):
    # today: root / "/etc/passwd" is /etc/passwd, and calibrate read it
    s = _session_with(tmp_path)
    _rewrite_line(s, 1, frames={"cam0": frame})
    with pytest.raises(SessionError) as e:
        s.records()
    assert str(e.value).startswith(f"{s.path / 'poses.jsonl'} line 2: not a pose record (frames.cam0: {frame!r}")
    assert "\n" not in str(e.value)


def test_a_symlink_leading_out_of_the_session_is_refused(tmp_path):
    s = _session_with(tmp_path)
    (tmp_path / "secret.png").write_bytes(b"x")
    (s.path / "frames" / "cam0" / "link.png").symlink_to(tmp_path / "secret.png")
    _rewrite_line(s, 0, frames={"cam0": "frames/cam0/link.png"})
    with pytest.raises(SessionError, match="line 1: .*frames.cam0: 'frames/cam0/link.png' leads outside"):
        s.records()


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"index": "3"}, "index must be a whole number >= 0, found str '3'"),
        ({"index": True}, "index must be a whole number >= 0, found bool True"),
        ({"commanded": [1, 2]}, "commanded must be an object, found list [1, 2]"),
        ({"reported": {"A": "ten"}}, "reported.A must be a number, found str 'ten'"),
        ({"frames": {"cam0": 7}}, "frames.cam0 must be a file path, found int 7"),
        ({"skew_s": {"a": 1}}, "skew_s must be a number, found dict {'a': 1}"),
        ({"gates": "ok"}, "gates must be an object, found str 'ok'"),
        ({"ok": "yes"}, "ok must be true or false, found str 'yes'"),
    ],
)
def test_wrong_types_in_poses_jsonl_name_the_line_and_key(tmp_path, change, expected):
    s = _session_with(tmp_path)
    _rewrite_line(s, 2, **change)
    with pytest.raises(SessionError) as e:
        s.records()
    assert str(e.value) == f"{s.path / 'poses.jsonl'} line 3: not a pose record ({expected})"


def test_a_line_that_is_not_an_object_or_is_deeply_nested_names_its_line(tmp_path):
    s = _session_with(tmp_path, 1)
    f = s.path / "poses.jsonl"
    f.write_text(f.read_text() + "[1, 2]\n")
    with pytest.raises(SessionError, match=r"line 2: not a pose record \(expected a JSON object, found list"):
        s.records()
    f.write_text("[" * 5000 + "]" * 5000 + "\n")
    with pytest.raises(SessionError, match=r"line 1: not a pose record \(nested more than 64 levels deep\)"):
        s.records()
    f.write_text('{"index": ' + "9" * 5000 + "}\n")
    with pytest.raises(SessionError, match=r"line 1: not a pose record \(an integer of 5000 digits"):
        s.records()


@pytest.mark.parametrize("damage", ["missing", "empty", "truncated"])
def test_a_pose_whose_frame_is_damaged_counts_as_missing(tmp_path, damage):
    # today: resume reports "done" when a listed frame is missing, truncated or 0 bytes
    s = _session_with(tmp_path, 4)
    frame = s.frame_path("cam1", 2)
    if damage == "missing":
        frame.unlink()
    elif damage == "empty":
        frame.write_bytes(b"")
    else:
        frame.write_bytes(frame.read_bytes()[:-30])
    assert s.completed_indices() == {0, 1, 3}
    assert s.first_missing(4) == 2
    rec = s.records()[2]
    problem = s.frame_problem(rec)
    assert problem is not None and problem.startswith(f"pose 2, cam1: image {frame}")
    assert s.frame_problem(s.records()[1]) is None


def test_session_yaml_that_is_hostile_or_of_wrong_types_is_refused_in_one_line(tmp_path):
    s = _session_with(tmp_path, 1)
    f = s.path / "session.yaml"
    cases = {
        b"schema_version: 1\ncreated: caf\xe9\n": f"{f}: byte 30 is not UTF-8; session.yaml is YAML text",
        b"schema_version: 1\nplan:\n  a: &a [1, 1, 1, 1, 1, 1, 1, 1]\n  b: [*a, *a, *a, *a]\n":
            f"{f}: line 3: plan.a: YAML anchors and aliases (&a / *a) are not allowed",
        b"schema_version: 1\nplan: " + b"[" * 5000 + b"]" * 5000 + b"\n":
            f"{f}: line 2: plan: nested more than 64 levels deep",
        b"schema_version: 1\ncameras: cam0\n": f"{f}: cameras must be a mapping or a list, found str 'cam0'",
        b"schema_version: 1\ncameras: [cam0, [1]]\n": f"{f}: cameras[1] must be a camera name or a mapping",
        b"schema_version: 1\nplan: [1, 2]\n": f"{f}: plan must be a mapping, found list [1, 2]",
        b"schema_version: 1\ntarget: 5\n": f"{f}: target must be text or a mapping, found int 5",
        b"schema_version: 1\n? [1]\n: 2\n": f"{f}: line 2: top level: a key that is a list or mapping",
        b"schema_version: 1\nx: \"\x00\"\n": f"{f}: line 2: a NUL byte",
    }
    for content, expected in cases.items():
        f.write_bytes(content)
        with pytest.raises(SessionError) as e:
            Session.open(s.path)
        assert str(e.value).startswith(expected), (content, str(e.value))
        assert "\n" not in str(e.value)


def test_a_pose_captured_again_is_read_once_from_its_last_line_in_first_capture_order(tmp_path):
    rng = np.random.default_rng(4)
    s = Session.create(tmp_path / "s", meta={})
    for i in range(3):
        s.append_record(_record(s, i, rng)[0])
    again, _ = _record(s, 1, rng)  # a resume captured pose 1 again (its frame was damaged)
    again.reported = {"A": 10.5}
    s.append_record(again)
    recs = Session.open(tmp_path / "s").records()
    assert [r.index for r in recs] == [0, 1, 2]
    assert recs[1].reported == {"A": 10.5}
