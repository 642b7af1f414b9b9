"""Writers' safety: file names made from camera names stay in their folder; a set of files is
written all or nothing; an OSError becomes one line naming the file and an exit status."""

from __future__ import annotations

import errno
import os

import pytest

from rigcal.calib.io.atomic import OutputError, atomic_write_bytes, atomic_write_set, output_error
from rigcal.calib.io.names import UnsafeNameError, safe_file_name, safe_file_names


@pytest.mark.parametrize("name, safe", [
    ("left", "left"), ("cam0.ir", "cam0.ir"), ("../../x", "x"), ("/srv/abs", "srv_abs"),
    ("..\\..\\y", "y"), (".hidden", "hidden"), ("a\x00b", "a_b"), ("left cam", "left_cam"),
    ("kamera-ü", "kamera-_"), ("./../.a/b", "a_b"),
])
def test_safe_file_name(name, safe):
    assert safe_file_name(name) == safe


@pytest.mark.parametrize("name", ["", "..", "/", "./.", "\x00", "___", "CON", "nul.txt", "x" * 201])
def test_names_that_cannot_be_a_file_name_are_refused(name):
    with pytest.raises(UnsafeNameError) as e:
        safe_file_name(name)
    assert e.value.exit_status == 2 and "rename the camera" in str(e.value)


def test_two_names_becoming_one_file_are_refused():
    assert safe_file_names(["left", "right"]) == {"left": "left", "right": "right"}
    with pytest.raises(UnsafeNameError, match=r"'a/b' and 'a_b' both become the file name 'a_b'"):
        safe_file_names(["a/b", "a_b"])
    with pytest.raises(UnsafeNameError, match=r"'Left' and 'left'"):
        safe_file_names(["Left", "left"])


def _failing_fsync(monkeypatch, text: str, code: int) -> None:
    real = os.fsync

    def fsync(fd: int) -> None:
        if text in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(code, os.strerror(code))
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


def test_a_set_failing_on_its_last_file_writes_none_and_keeps_the_old_ones(tmp_path, monkeypatch):
    (tmp_path / "a.yaml").write_text("old a\n")
    _failing_fsync(monkeypatch, "c.yaml", errno.ENOSPC)
    with pytest.raises(OutputError) as e:
        atomic_write_set({tmp_path / "a.yaml": "new a\n", tmp_path / "b.npz": b"\x00" * 10,
                          tmp_path / "c.yaml": "new c\n"}, "the test set")
    assert str(e.value) == (f"{tmp_path / 'c.yaml'}: no space left on the disk — free space or write to another "
                            "disk, then run again; no file of the test set was written")
    assert e.value.exit_status == 1 and e.value.errno == errno.ENOSPC
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.yaml"]
    assert (tmp_path / "a.yaml").read_text() == "old a\n"


def test_a_set_that_succeeds_writes_every_file(tmp_path):
    paths = atomic_write_set({tmp_path / "x.yaml": "x: 1\n", tmp_path / "y.bin": b"\x01\x02"})
    assert paths == [tmp_path / "x.yaml", tmp_path / "y.bin"]
    assert (tmp_path / "x.yaml").read_text() == "x: 1\n" and (tmp_path / "y.bin").read_bytes() == b"\x01\x02"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.yaml", "y.bin"]


def test_a_failed_single_write_leaves_no_temporary_and_names_the_destination(tmp_path, monkeypatch):
    _failing_fsync(monkeypatch, "out.yaml", errno.EROFS)
    with pytest.raises(OutputError) as e:
        atomic_write_bytes(tmp_path / "out.yaml", b"x")
    assert str(e.value).startswith(f"{tmp_path / 'out.yaml'}: the file system is read-only — ")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("code, status, words", [
    (errno.ENOSPC, 1, "no space left on the disk"), (errno.EROFS, 1, "the file system is read-only"),
    (errno.EACCES, 1, "permission denied"), (errno.ENOTDIR, 2, "a part of the path is a file, not a folder"),
    (errno.EISDIR, 2, "it is a folder, not a file"), (errno.ENOENT, 2, "no such file or folder"),
    (errno.EXDEV, 1, os.strerror(errno.EXDEV)),
])
def test_output_error_status_and_words(code, status, words):
    e = output_error(OSError(code, os.strerror(code), "/data/out.yaml"))
    assert e.exit_status == status and str(e).startswith(f"/data/out.yaml: {words} — ")
    assert "\n" not in str(e)
