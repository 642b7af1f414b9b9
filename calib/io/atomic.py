"""Atomic file writes: a reader sees the old file or the new one, never half of either.

The bytes go to a temporary file in the destination folder (same file system, so the
rename is atomic), are flushed and fsynced, then renamed over the destination; the folder
is fsynced too so that the rename survives a power cut. A failure at any point (disk full,
read-only file system, Ctrl-C) removes the temporary file.

:func:`atomic_write_set` writes several files all or nothing: every file goes to its
temporary name first, and only when all of them are on disk are they renamed; a failure
before that leaves none of them behind.

:func:`write_folder_set` does the same for files named inside one folder, creating the folder
when needed and removing the folders it created when the files fail.

:func:`output_error` turns an ``OSError`` into an :class:`OutputError` whose one-line message
says which file, what is wrong and what to do, with exit status 1 when the machine is at
fault (disk full, read-only, no permission) and 2 when the path given is (a folder where a
file should be, a file where a folder should be, a folder that does not exist).
"""

from __future__ import annotations

import errno
import os
import tempfile
import threading
from collections.abc import Mapping
from pathlib import Path

from ..errors import FileFormatError, RigcalError


class OutputError(RigcalError):
    """A file could not be written or read because of the disk, the folder or the path given.

    ``exit_status`` is per instance: 1 for the environment (disk full, read-only file system,
    permission), 2 for a path the user can correct (see :func:`output_error`).
    """

    def __init__(self, message: str, exit_status: int = 1, errno_: int | None = None) -> None:
        super().__init__(message)
        self.exit_status = exit_status
        self.errno = errno_


#: errno -> (what is wrong, what to do, exit status)
_ERRNO_TEXT: dict[int, tuple[str, str, int]] = {
    errno.ENOSPC: ("no space left on the disk", "free space or write to another disk, then run again", 1),
    errno.EDQUOT: ("disk quota exceeded", "free space or write to another disk, then run again", 1),
    errno.EROFS: ("the file system is read-only", "write to a folder on a writable disk", 1),
    errno.EACCES: ("permission denied", "write to a folder you may write to, or fix its permissions", 1),
    errno.EPERM: ("operation not permitted", "write to a folder you may write to, or fix its permissions", 1),
    errno.EIO: ("input/output error", "check the disk (dmesg) and write to another one", 1),
    errno.EMFILE: ("too many open files", "close other programs or raise the limit (ulimit -n)", 1),
    errno.ENOTDIR: ("a part of the path is a file, not a folder", "give a path through folders only", 2),
    errno.EISDIR: ("it is a folder, not a file", "give a file name, not a folder", 2),
    errno.ENOENT: ("no such file or folder", "check the path; create the output folder first", 2),
    errno.EEXIST: ("it exists already and is not a folder", "give a new path or an existing folder", 2),
    errno.ENAMETOOLONG: ("the file name is too long", "give a shorter name", 2),
    errno.ELOOP: ("too many symbolic links in the path", "give a path without a symbolic-link loop", 2),
}


def output_error(e: OSError, path: str | os.PathLike[str] | None = None, note: str = "") -> OutputError:
    """One-line :class:`OutputError` for ``e`` about ``path`` (default: the error's own file name).

    ``note`` is appended after the advice (e.g. "no file of the export was written").
    """
    where = path if path is not None else (e.filename if e.filename is not None else None)
    known = _ERRNO_TEXT.get(e.errno) if e.errno is not None else None
    if known is not None:
        what, todo, status = known
    else:
        what, todo, status = (e.strerror or str(e) or type(e).__name__), "check the path and the disk", 1
    head = f"{os.fspath(where)}: {what}" if where is not None else what
    tail = f"; {note}" if note else ""
    return OutputError(f"{head} — {todo}{tail}", status, e.errno)


def check_output_file(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Refuse, before any work, an output file path that cannot be written as a file.

    A folder at ``path``, or a file where one of its folders should be, is an
    :class:`OutputError` with exit status 2 naming ``option``. A missing folder is allowed
    (the writer may create it). Returns ``path`` as a Path.
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{option} {p}: it is a folder, not a file — give a file name inside it", 2, errno.EISDIR)
    for parent in p.parents:
        if parent.exists():
            if not parent.is_dir():
                raise OutputError(f"{option} {p}: {parent} is a file, not a folder — give a path through folders only",
                                  2, errno.ENOTDIR)
            break
    return p


def check_output_folder(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Refuse an output folder path that is a file or lies under one (exit status 2)."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {p}: it is a file, not a folder — give a folder (new or existing)",
                          2, errno.EEXIST)
    check_output_file(p / "x", option)
    return p


def _folder_of(path: Path) -> Path:
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        if folder.exists():
            raise OutputError(f"{path}: {folder} is a file, not a folder — give a path through folders only",
                              2, errno.ENOTDIR)
        raise FileFormatError(f"{path}: folder {folder} does not exist; create it first")
    return folder


def _write_temporary(path: Path, data: bytes) -> str:
    """``data`` in a fsynced temporary file beside ``path``; its name. Nothing is left on failure."""
    folder = _folder_of(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        os.fchmod(fd, file_mode())  # mkstemp makes 0600; the result is read by others (a ROS node, a colleague)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except BaseException:
        _remove(tmp)
        raise
    return tmp


_UMASK_LOCK = threading.Lock()


def file_mode() -> int:
    """The mode a new file gets from ``open()`` under the process' umask: ``0o666 & ~umask``."""
    with _UMASK_LOCK:  # the umask can only be read by setting it; set it straight back
        mask = os.umask(0o022)
        os.umask(mask)
    return 0o666 & ~mask


def _remove(tmp: str | os.PathLike[str]) -> None:
    try:
        os.unlink(tmp)
    except OSError:
        pass  # already gone, or the file system refuses even this: nothing more can be done


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path written.

    An ``OSError`` becomes an :class:`OutputError` naming ``path`` (not the temporary name).
    """
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: it is a folder, not a file — give a file name, not a folder", 2, errno.EISDIR)
    try:
        tmp = _write_temporary(path, data)
    except OSError as e:
        raise output_error(e, path) from None
    try:
        os.replace(tmp, path)
    except BaseException as e:
        # Leave no temporary file behind, whatever went wrong (disk full, Ctrl-C).
        _remove(tmp)
        if isinstance(e, OSError):
            raise output_error(e, path) from None
        raise
    _fsync_folder(path.parent if str(path.parent) else Path("."))
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; return the path written."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_set(files: Mapping[str | os.PathLike[str], bytes | str], what: str = "the export") -> list[Path]:
    """Write every file of ``files`` (path -> bytes, or text written as UTF-8), all or nothing.

    Each file is written to a temporary name beside it and fsynced; the renames happen only
    when every temporary file is complete. A failure writing any of them removes every
    temporary file and raises :class:`OutputError` naming the file that failed and saying that
    no file of ``what`` was written. Returns the paths, in the order given.

    The renames themselves are not one atomic step: a power cut between two renames can leave
    the first file new and the second old; a rename failing after another one succeeded
    (rare: both are in folders just written to) removes the files already renamed.
    """
    paths = [Path(p) for p in files]
    datas = [d.encode("utf-8") if isinstance(d, str) else bytes(d) for d in files.values()]
    if len(set(paths)) != len(paths):
        raise FileFormatError(f"{what}: two of its files have one name; nothing was written")
    for p in paths:
        if p.is_dir():
            raise OutputError(f"{p}: it is a folder, not a file — give a file name; no file of {what} was written",
                              2, errno.EISDIR)
    temporaries: list[str] = []
    try:
        for p, data in zip(paths, datas):
            try:
                temporaries.append(_write_temporary(p, data))
            except OSError as e:
                raise output_error(e, p, f"no file of {what} was written") from None
            except OutputError as e:
                raise OutputError(f"{e}; no file of {what} was written", e.exit_status, e.errno) from None
    except BaseException:
        for t in temporaries:
            _remove(t)
        raise
    renamed: list[Path] = []
    try:
        for tmp, p in zip(temporaries, paths):
            try:
                os.replace(tmp, p)
            except OSError as e:
                raise output_error(e, p, f"no file of {what} was written") from None
            renamed.append(p)
    except BaseException:
        for t in temporaries[len(renamed):]:
            _remove(t)
        for p in renamed:  # the set is all or nothing: the files already renamed go too
            _remove(p)
        raise
    for folder in {p.parent if str(p.parent) else Path(".") for p in paths}:
        _fsync_folder(folder)
    return paths


def write_folder_set(
    folder: str | os.PathLike[str], files: Mapping[str, bytes | str], what: str = "the export"
) -> list[Path]:
    """Write ``files`` (file name inside ``folder`` -> bytes or text) all or nothing, as
    :func:`atomic_write_set` does; return their paths, in the order given.

    ``folder`` (and any folder above it) is created when missing; when the files fail, the
    folders created here are removed again, so a failed export leaves nothing behind.
    """
    out = check_output_folder(folder)
    created = [p for p in (out, *out.parents) if not p.exists()]
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise output_error(e, out, "no file of the export was written") from None
    try:
        return atomic_write_set({out / name: data for name, data in files.items()}, what)
    except BaseException:
        for made in created:  # innermost first
            try:
                made.rmdir()
            except OSError:
                break
        raise


def _fsync_folder(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return  # folders cannot be opened on some platforms; the rename is still atomic
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
