"""The command line's error boundary: a read-only folder, a full disk, ``--out`` through a file or onto
a folder, hostile camera names and unexpected exceptions each end as one line on stderr with the
documented exit status, never a traceback, and leave nothing half-written behind.

The suite runs as root, which chmod does not stop, so read-only and full-disk file systems are
injected: ``os.fsync`` raises ``OSError(EROFS)`` or ``OSError(ENOSPC)`` for the files whose path
(read back from ``/proc/self/fd``) contains a given text, as the kernel does when a write-back fails.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
import uuid
from pathlib import Path

import numpy as np
import pytest

from rigcal.app import cli
from rigcal.app.capture.session import Session
from rigcal.app.cli.commands import COMMANDS
from rigcal.calib.calibration import Calibration, CameraResult, Residuals
from rigcal.calib.geometry import T_from_rvec_tvec
from rigcal.calib.io.calibration_yaml import write_calibration
from rigcal.calib.io.ros_camera_info import read_ros
from rigcal.calib.models.pinhole import PinholeOpenCV

_REAL_FSYNC = os.fsync


@pytest.fixture(autouse=True)
def _commands(monkeypatch):
    # The commands are reached through the real CLI, whether or not the registry lists them yet.
    monkeypatch.setitem(COMMANDS, "export", ("rigcal.app.cli.export", "write a calibration for other systems"))
    monkeypatch.setitem(COMMANDS, "target", ("rigcal.app.cli.target", "write a printable calibration board"))


@pytest.fixture
def disk(monkeypatch):
    """``disk(text, errno)``: from now on, fsync of a file whose path contains ``text`` fails (this
    fault replaces the one set before)."""
    failing: list[tuple[str, int]] = []

    def fsync(fd: int) -> None:
        try:
            path = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            path = ""
        for text, code in failing:
            if text in path and os.path.isfile(path):
                raise OSError(code, os.strerror(code))
        _REAL_FSYNC(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    return lambda text, code: failing.__setitem__(slice(None), [(text, code)])


def _main(capsys, *argv) -> tuple[int, str, str]:
    status = cli.main([*map(str, argv)])
    out = capsys.readouterr()
    return status, out.out, out.err


def _one_line(err: str, command: str) -> str:
    """The single error line of ``err``; fails on a traceback or on more than one line."""
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith(f"rigcal {command}: error: ")
    return lines[0]


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


def _temporaries(folder: Path) -> list[str]:
    return [p.name for p in folder.rglob("*") if p.name.startswith(".") and (".tmp" in p.name)]


def _pair(names=("left", "right")) -> Calibration:
    values = {"fx": 521.3, "fy": 519.8, "cx": 322.4, "cy": 238.1, "k1": -0.271, "k2": 0.094, "p1": 0.0011,
              "p2": -0.0007}
    cams = {}
    for name, T in zip(names, (np.eye(4), T_from_rvec_tvec([0.01, -0.02, 0.003], [0.1, 0.001, -0.002]))):
        m = PinholeOpenCV.from_values((640, 480), values, distortion=("k1", "k2", "p1", "p2"))
        cams[name] = CameraResult(model=m, T_rig_cam=T, rms_px=0.3)
    return Calibration(method="stereo", cameras=cams, residuals=Residuals(rms_px=0.31, views=12, points=600))


# --- export: camera names never leave the output folder ------------------------------------------
def test_ros_export_of_cameras_named_dot_dot_and_absolute_writes_only_inside_its_folder(tmp_path, capsys):
    absolute = str(Path(tempfile.gettempdir()) / f"rigcal-abs-{uuid.uuid4().hex[:8]}")
    src = tmp_path / "a" / "b" / "calibration.yaml"
    src.parent.mkdir(parents=True)
    write_calibration(_pair(("../../x", absolute)), src)
    out = tmp_path / "a" / "b" / "ros"
    status, stdout, err = _main(capsys, "export", src, "--format", "ros", "--out", out)
    assert status == 0, err
    assert _files(out) == sorted(["x.yaml", f"{absolute[1:].replace('/', '_')}.yaml"])
    assert _files(tmp_path) == ["a/b/calibration.yaml", *(f"a/b/ros/{n}" for n in _files(out))]
    assert not Path(absolute + ".yaml").exists() and not (tmp_path / "a" / "x.yaml").exists()


def test_ros_camera_name_read_from_a_file_is_not_carried_into_a_file_name(tmp_path, capsys):
    first = tmp_path / "in"
    first.mkdir()
    status, _, err = _main(capsys, "export", _write(tmp_path, _pair()), "--format", "ros", "--out", first)
    assert status == 0, err
    for side, hostile in (("left", "../../x"), ("right", "..\\..\\y")):
        f = first / f"{side}.yaml"
        f.write_text(f.read_text().replace(f"camera_name: {side}", f"camera_name: {json.dumps(hostile)}"))
    assert list(read_ros([first / "left.yaml", first / "right.yaml"]).cameras) == ["../../x", "..\\..\\y"]
    out = tmp_path / "deep" / "er" / "out"
    status, _, err = _main(capsys, "export", first / "left.yaml", first / "right.yaml", "--format", "ros",
                           "--out", out)
    assert status == 0, err
    assert _files(out) == ["x.yaml", "y.yaml"]
    assert not (tmp_path / "deep" / "x.yaml").exists() and not (tmp_path / "x.yaml").exists()


def test_ros_export_of_a_camera_name_with_nothing_left_is_refused(tmp_path, capsys):
    status, _, err = _main(capsys, "export", _write(tmp_path, _pair(("..", "right"))), "--format", "ros",
                           "--out", tmp_path / "ros")
    line = _one_line(err, "export")
    assert status == 2 and "camera name '..' cannot be a file name" in line
    assert not (tmp_path / "ros").exists()


def _write(tmp_path: Path, cal: Calibration) -> Path:
    src = tmp_path / "calibration.yaml"
    write_calibration(cal, src)
    return src


# --- export: all or nothing -------------------------------------------------------------------
@pytest.mark.parametrize("code, status, words", [(errno.ENOSPC, 1, "no space left on the disk"),
                                                 (errno.EROFS, 1, "the file system is read-only")])
def test_ros_pair_failing_on_its_second_file_leaves_no_file_of_the_export(tmp_path, capsys, disk, code, status,
                                                                          words):
    src = _write(tmp_path, _pair())
    disk("right.yaml", code)
    out = tmp_path / "ros"
    rc, _, err = _main(capsys, "export", src, "--format", "ros", "--out", out)
    line = _one_line(err, "export")
    assert rc == status
    assert f"{out / 'right.yaml'}: {words}" in line and "no file of the ROS export was written" in line
    assert not out.exists()  # the folder made for the export is gone too
    assert _files(tmp_path) == ["calibration.yaml"]


def test_ros_pair_into_an_existing_folder_keeps_the_earlier_export_when_it_fails(tmp_path, capsys, disk):
    src = _write(tmp_path, _pair())
    out = tmp_path / "ros"
    out.mkdir()
    (out / "left.yaml").write_text("earlier\n")
    disk("right.yaml", errno.ENOSPC)
    rc, stdout, err = _main(capsys, "export", src, "--format", "ros", "--out", out, "--json")
    assert rc == 1
    reply = json.loads(stdout)
    assert reply["ok"] is False and reply["exit_status"] == 1 and reply["error_type"] == "OutputError"
    assert (out / "left.yaml").read_text() == "earlier\n" and _files(out) == ["left.yaml"]
    assert _temporaries(tmp_path) == []


@pytest.mark.parametrize("fmt", ["opencv", "kalibr", "json", "rigcal"])
def test_single_file_export_on_a_full_disk_keeps_no_temporary(tmp_path, capsys, disk, fmt):
    src = _write(tmp_path, _pair())
    disk("exported", errno.ENOSPC)
    rc, _, err = _main(capsys, "export", src, "--format", fmt, "--out", tmp_path / "exported.yaml")
    assert rc == 1 and "exported.yaml: no space left on the disk" in _one_line(err, "export")
    assert _files(tmp_path) == ["calibration.yaml"]


# --- export and target: --out through a file, onto a folder ----------------------------------
@pytest.mark.parametrize("fmt", ["opencv", "ros"])
def test_export_out_through_a_file_is_refused_with_exit_2(tmp_path, capsys, fmt):
    src = _write(tmp_path, _pair())
    rc, _, err = _main(capsys, "export", src, "--format", fmt, "--out", tmp_path / "calibration.yaml" / "x")
    line = _one_line(err, "export")
    assert rc == 2 and f"{tmp_path / 'calibration.yaml'} is a file, not a folder" in line
    assert _files(tmp_path) == ["calibration.yaml"]


def test_export_out_onto_a_folder_or_a_pair_onto_a_file_is_refused_with_exit_2(tmp_path, capsys):
    src = _write(tmp_path, _pair())
    (tmp_path / "folder.yml").mkdir()
    rc, _, err = _main(capsys, "export", src, "--format", "opencv", "--out", tmp_path / "folder.yml")
    assert rc == 2 and "it is a folder, not a file" in _one_line(err, "export")
    (tmp_path / "taken").write_text("keep\n")
    rc, _, err = _main(capsys, "export", src, "--format", "ros", "--out", tmp_path / "taken")
    assert rc == 2 and "it is a file, not a folder" in _one_line(err, "export")
    assert (tmp_path / "taken").read_text() == "keep\n" and list((tmp_path / "folder.yml").iterdir()) == []


_BOARD = ("--type", "chessboard", "--squares", "10x7", "--square", "0.02")


def test_target_out_through_a_file_and_onto_a_folder_exit_2(tmp_path, capsys):
    (tmp_path / "notes").write_text("x\n")
    rc, _, err = _main(capsys, "target", *_BOARD, "--out", tmp_path / "notes" / "board.pdf")
    assert rc == 2 and f"{tmp_path / 'notes'} is a file, not a folder" in _one_line(err, "target")
    (tmp_path / "board.svg").mkdir()
    rc, _, err = _main(capsys, "target", *_BOARD, "--out", tmp_path / "board.svg")
    assert rc == 2 and "it is a folder, not a file" in _one_line(err, "target")
    assert _files(tmp_path) == ["notes"]


@pytest.mark.parametrize("failing, code, status", [("board.yaml", errno.ENOSPC, 1), ("board.pdf", errno.EROFS, 1)])
def test_target_board_and_yaml_are_written_together_or_not_at_all(tmp_path, capsys, disk, failing, code, status):
    disk(failing, code)
    rc, _, err = _main(capsys, "target", *_BOARD, "--out", tmp_path / "board.pdf")
    line = _one_line(err, "target")
    assert rc == status and str(tmp_path / failing) in line and "no file of the board was written" in line
    assert _files(tmp_path) == []


# --- calibrate -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def left_images(shared_data: Path) -> str:
    return str(shared_data / "opencv_stereo_chessboard_9x6" / "left0[1-6].jpg")


@pytest.mark.parametrize("code, words", [(errno.ENOSPC, "no space left on the disk"),
                                         (errno.EROFS, "the file system is read-only")])
def test_calibrate_on_a_full_or_read_only_disk(tmp_path, capsys, disk, left_images, code, words):
    out = tmp_path / "results" / "calibration.yaml"
    out.parent.mkdir()
    out.write_text("earlier\n")
    disk("calibration.yaml", code)
    rc, _, err = _main(capsys, "calibrate", left_images, "--target", "chessboard:10x7:0.030", "--out", out,
                        "--no-progress")
    assert rc == 1 and f"{out}: {words}" in _one_line(err, "calibrate")
    assert out.read_text() == "earlier\n" and _files(tmp_path) == ["results/calibration.yaml"]


def test_calibrate_paths_that_cannot_be_written_are_refused_before_the_work(tmp_path, capsys, left_images):
    (tmp_path / "file").write_text("x\n")
    rc, _, err = _main(capsys, "calibrate", left_images, "--target", "chessboard:10x7:0.030",
                       "--out", tmp_path / "file" / "c.yaml")
    assert rc == 2 and f"--out {tmp_path / 'file' / 'c.yaml'}: {tmp_path / 'file'} is a file" in _one_line(
        err, "calibrate")
    rc, _, err = _main(capsys, "calibrate", left_images, "--target", "chessboard:10x7:0.030",
                       "--out", tmp_path / "c.yaml", "--recording", tmp_path / "file" / "c.rrd")
    assert rc == 2 and "--recording" in _one_line(err, "calibrate")
    assert _files(tmp_path) == ["file"]


# --- capture, new and resumed ----------------------------------------------------------------
_PLAN = """\
schema_version: 1
camera: sim:stereo?supersample=1
stage: {device: sim:turntable, axes: {A: {unit: deg, min: -360, max: 360}}}
gates: {motion_check: false}
poses:
  - sweep: {A: [0, 40, 10]}
"""


def _plan(tmp_path: Path) -> Path:
    f = tmp_path / "plan.yaml"
    f.write_text(_PLAN)
    return f


def test_capture_on_a_full_disk_keeps_the_earlier_poses_and_then_resumes_on_a_read_only_one(tmp_path, capsys,
                                                                                           disk):
    out = tmp_path / "s"
    disk("000002.png", errno.ENOSPC)
    rc, _, err = _main(capsys, "capture", "--plan", _plan(tmp_path), "--out", out, "--no-progress")
    line = _one_line(err, "capture")
    assert rc == 1 and "000002.png: no space left on the disk" in line and "--resume" in line
    session = Session.open(out)
    assert [r.index for r in session.records()] == [0, 1]
    assert [p for p in _files(out) if p.startswith("frames/")] == [
        f"frames/{c}/{i:06d}.png" for c in ("cam0", "cam1") for i in (0, 1)]
    assert _temporaries(out) == []
    assert (out / "poses.jsonl").read_bytes().endswith(b"\n")

    disk(".png", errno.EROFS)  # now every frame fails: a read-only disk
    rc, _, err = _main(capsys, "capture", "--resume", out, "--no-progress")
    assert rc == 1 and "000002.png: the file system is read-only" in _one_line(err, "capture")
    assert [r.index for r in Session.open(out).records()] == [0, 1]
    assert _temporaries(out) == [] and len([p for p in _files(out) if p.startswith("frames/")]) == 4


def test_capture_into_a_read_only_folder_leaves_no_session_behind(tmp_path, capsys, disk):
    disk("session.yaml", errno.EROFS)
    out = tmp_path / "new" / "s"
    rc, _, err = _main(capsys, "capture", "--plan", _plan(tmp_path), "--out", out, "--no-progress", "--json")
    assert rc == 1 and "session.yaml: the file system is read-only" in _one_line(err, "capture")
    assert not (tmp_path / "new").exists() and _files(tmp_path) == ["plan.yaml"]
    empty = tmp_path / "empty"
    empty.mkdir()  # an existing empty folder is kept, and kept empty
    rc, _, err = _main(capsys, "capture", "--plan", _plan(tmp_path), "--out", empty, "--no-progress")
    assert rc == 1 and "no session was created" in _one_line(err, "capture")
    assert empty.is_dir() and list(empty.iterdir()) == []


# --- what is not a rigcal error ----------------------------------------------------------------
def test_not_utf8_input_is_exit_2_in_one_line(tmp_path, capsys, monkeypatch):
    from rigcal.app.cli import export

    def run(args):
        return b"\xff\xfe plan".decode("utf-8")

    monkeypatch.setattr(export, "run", run)
    rc, _, err = _main(capsys, "export", "x.yaml", "--format", "json")
    assert rc == 2 and "a file is not UTF-8 text (byte 0xff at position 0) — save it as UTF-8" in _one_line(
        err, "export")


def test_an_unexpected_exception_is_one_line_naming_the_file_with_its_traceback(tmp_path, capsys, monkeypatch):
    from rigcal.app.cli import export

    def run(args):
        raise KeyError("cam9")

    monkeypatch.setattr(export, "run", run)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.delenv("RIGCAL_TRACEBACK", raising=False)
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", None)  # TMPDIR is read again
    rc, stdout, err = _main(capsys, "export", "x.yaml", "--format", "json", "--json")
    line = _one_line(err, "export")
    assert rc == 1 and "unexpected KeyError: 'cam9' — this is a bug; please report it with the traceback in" in line
    (report,) = tmp_path.glob("rigcal-bug-*.txt")
    assert line.endswith(str(report))
    assert "Traceback" in report.read_text() and "KeyError: 'cam9'" in report.read_text()
    assert json.loads(stdout)["error_type"] == "KeyError"
    monkeypatch.setenv("RIGCAL_TRACEBACK", "1")
    with pytest.raises(KeyError):
        cli.main(["export", "x.yaml", "--format", "json"])
    assert list(tmp_path.glob("rigcal-bug-*.txt")) == [report]  # raised: no second report file


def test_validate_and_report_refuse_an_out_folder_before_their_work(tmp_path, capsys):
    session = tmp_path / "s"
    (session / "results").mkdir(parents=True)
    (session / "session.yaml").write_text("schema_version: 1\n")
    (session / "results" / "calibration.yaml").write_text("not read: the --out check comes first\n")
    (tmp_path / "here.html").mkdir()
    rc, _, err = _main(capsys, "report", session, "--out", tmp_path / "here.html")
    assert rc == 2 and f"--out {tmp_path / 'here.html'}: it is a folder, not a file" in _one_line(err, "report")
    rc, _, err = _main(capsys, "validate", session, "--out", tmp_path / "here.html")
    assert rc == 2 and f"--out {tmp_path / 'here.html'}: it is a folder, not a file" in _one_line(err, "validate")


# --- the mapping itself --------------------------------------------------------------------------
def test_describe_maps_each_kind_of_failure_to_its_status():
    from rigcal.app.cli.failures import describe
    from rigcal.calib.errors import FileFormatError, SolverError

    cases = {
        FileFormatError("plan.yaml: line 3: bad"): (2, "plan.yaml: line 3: bad"),
        SolverError("no convergence after 50 iterations"): (1, "no convergence after 50 iterations"),
        OSError(errno.ENOSPC, "No space left on device"): (1, "no space left on the disk — free space"),
        OSError(errno.ENOENT, "No such file or directory", "in.yaml"): (2, "in.yaml: no such file or folder — "),
        OSError(errno.EIO, "Input/output error", "/dev/ttyUSB0"): (1, "/dev/ttyUSB0: Input/output error — check "
                                                                      "that the device is connected"),
        RecursionError("maximum recursion depth exceeded"): (2, "the input is nested too deeply to read"),
        MemoryError(): (1, "out of memory — the input is too large"),
        RuntimeError("Failed to create file: Read-only file system (os error 30), path: r.rrd"):
            (1, "the recording cannot be written (Failed to create file: Read-only file system"),
    }
    for e, (status, start) in cases.items():
        f = describe(e)
        assert (f.exit_status, f.bug) == (status, False), e
        assert f.message.startswith(start), f.message


def test_a_several_line_message_is_folded_into_one():
    from rigcal.app.cli.failures import describe
    from rigcal.calib.errors import FileFormatError

    text = ('plan.yaml: not valid YAML: while parsing a flow mapping\n  in "plan.yaml", line 1, column 1\n'
            '    {a: [1, 2\n    ^\nexpected \',\' or \'}\', but got \'<stream end>\'\n')
    assert describe(FileFormatError(text)).message == (
        'plan.yaml: not valid YAML: while parsing a flow mapping; in "plan.yaml", line 1, column 1; {a: [1, 2; '
        "expected ',' or '}', but got '<stream end>'")


def test_capture_out_through_a_file_is_exit_2_and_creates_nothing(tmp_path, capsys):
    (tmp_path / "notes").write_text("x\n")
    rc, _, err = _main(capsys, "capture", "--plan", _plan(tmp_path), "--out", tmp_path / "notes" / "s",
                       "--no-progress")
    line = _one_line(err, "capture")
    assert rc == 2 and "a part of the path is a file, not a folder" in line and "no session was created" in line
    assert _files(tmp_path) == ["notes", "plan.yaml"]
