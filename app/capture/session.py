"""The session store: one folder per capture, safe against crashes, kill -9 and power cuts.

Layout (DESIGN.md)::

    <session>/
      session.yaml     rig, target, plan, devices, software version, schema_version
      poses.jsonl      append-only, one JSON line per pose, written and fsynced after its frames
      frames/<camera>/<pose:06d>.png
      recording.rrd    rerun recording (written by app/output/recording.py)
      results/         calibration.yaml, exports, report
      truth.yaml       simulated sessions only

Why it survives a crash: a frame is written to a temporary name in its own folder, fsynced and
renamed (``os.replace`` is atomic on POSIX), then the folder is fsynced so that the rename itself is
durable. Only then is the pose's line appended to ``poses.jsonl`` in a single ``write`` and fsynced.
A crash therefore leaves at most (a) stray temporary files, (b) frames of the pose in flight without a
line, or (c) a torn last line without its newline; :meth:`Session.open` tolerates all three and the
next append removes the torn tail, so a resumed capture starts at the first missing pose.
"""

from __future__ import annotations

import errno
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rigcal.calib.errors import FileFormatError, InputError
from rigcal.calib.io.atomic import OutputError, output_error
from rigcal.calib.io.yamlsafe import load_json, load_yaml, plain_data

SCHEMA_VERSION = 1
SESSION_FILE = "session.yaml"
POSES_FILE = "poses.jsonl"
FRAMES_DIR = "frames"
RESULTS_DIR = "results"
RECORDING_FILE = "recording.rrd"
TRUTH_FILE = "truth.yaml"
LOCK_FILE = ".lock"
_TMP_PREFIX = ".tmp-"


class SessionError(FileFormatError):
    """A session folder is missing, not a session, or damaged beyond what a crash can leave."""


class SessionBusyError(SessionError):
    """Another process is capturing into the session right now."""


@dataclass
class PoseRecord:
    """One captured pose, as one line of ``poses.jsonl``.

    ``index`` is the plan step index (also the frame file number); ``commanded`` the stage targets
    sent and ``reported`` the positions the stage read back (axis units, as in the plan);
    ``frames`` camera name (``cam0``…) -> absolute PNG path; ``skew_s`` the stereo skew of the kept
    shot (seconds); ``gates`` gate name -> result dict of the kept shot; ``time`` Unix time (s) of the
    grab. ``ok`` is False when the pose failed its gates after every retry (its frames are kept).
    ``extra`` holds the remaining fields of the line (pose, shot, exposure, attempts, timestamps…).
    """

    index: int
    commanded: dict[str, float]
    reported: dict[str, float]
    frames: dict[str, Path]
    skew_s: float
    gates: dict[str, Any]
    time: float
    ok: bool = True
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self, root: Path) -> dict[str, Any]:
        """The JSON object of this record; frame paths relative to the session ``root``."""
        d: dict[str, Any] = {
            "index": int(self.index),
            "commanded": {k: float(v) for k, v in self.commanded.items()},
            "reported": {k: float(v) for k, v in self.reported.items()},
            "frames": {c: Path(p).relative_to(root).as_posix() for c, p in self.frames.items()},
            "skew_s": float(self.skew_s),
            "gates": self.gates,
            "time": float(self.time),
            "ok": bool(self.ok),
        }
        for k, v in self.extra.items():
            d.setdefault(k, v)
        return d

    @classmethod
    def from_json(cls, d: Any, root: Path) -> PoseRecord:
        """The record of one parsed ``poses.jsonl`` line; SessionError naming the key when a field
        has the wrong type or a frame path leads outside the session folder ``root``."""
        if not isinstance(d, dict):
            raise SessionError(f"expected a JSON object, found {_kind(d)}")
        known = {"index", "commanded", "reported", "frames", "skew_s", "gates", "time", "ok"}
        if "index" not in d:
            raise SessionError("missing key 'index'")
        index = d["index"]
        if isinstance(index, bool) or not isinstance(index, int) or index < 0:
            raise SessionError(f"index must be a whole number >= 0, found {_kind(index)}")
        gates = d.get("gates", {})
        if not isinstance(gates, dict):
            raise SessionError(f"gates must be an object, found {_kind(gates)}")
        ok = d.get("ok", True)
        if not isinstance(ok, bool):
            raise SessionError(f"ok must be true or false, found {_kind(ok)}")
        frames = _mapping(d, "frames", str)
        return cls(
            index=index,
            commanded={k: float(v) for k, v in _mapping(d, "commanded", float).items()},
            reported={k: float(v) for k, v in _mapping(d, "reported", float).items()},
            frames={c: confined_frame(root, c, p) for c, p in frames.items()},
            skew_s=_number(d, "skew_s"),
            gates=gates,
            time=_number(d, "time"),
            ok=ok,
            extra={k: v for k, v in d.items() if k not in known},
        )


def _kind(v: Any) -> str:
    """A value as a message shows it: its type, and the value when it is short."""
    text = repr(v)
    return f"{type(v).__name__} {text}" if len(text) <= 40 else type(v).__name__


def _is_number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _number(d: dict[str, Any], key: str) -> float:
    v = d.get(key, 0.0)
    if not _is_number(v):
        raise SessionError(f"{key} must be a number, found {_kind(v)}")
    try:
        return float(v)
    except OverflowError:
        raise SessionError(f"{key} is too large a number") from None


def _mapping(d: dict[str, Any], key: str, kind: type) -> dict[str, Any]:
    """``d[key]`` (default empty) checked to be an object of name -> number (``float``) or text (``str``)."""
    v = d.get(key, {})
    if not isinstance(v, dict):
        raise SessionError(f"{key} must be an object, found {_kind(v)}")
    for k, x in v.items():
        if (kind is float and not _is_number(x)) or (kind is str and not isinstance(x, str)):
            want = "a number" if kind is float else "a file path"
            raise SessionError(f"{key}.{k} must be {want}, found {_kind(x)}")
        if kind is float and abs(x) > 1e300:
            raise SessionError(f"{key}.{k} is too large a number")
    return v


def confined_frame(root: Path, camera: str, rel: str) -> Path:
    """``root / rel`` for a frame path stored in ``poses.jsonl``, refused (SessionError) when it is
    absolute or leads outside the session folder ``root``, through ``..`` or a symbolic link."""
    p = Path(rel)
    if not rel or "\x00" in rel or p.is_absolute():
        raise SessionError(f"frames.{camera}: {rel!r} is not a path inside the session folder")
    full = root / p
    try:
        inside = full.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError, ValueError):  # a symlink loop, a path too long
        inside = False
    if not inside:
        raise SessionError(f"frames.{camera}: {rel!r} leads outside the session folder; "
                           "a session reads only its own frames")
    return full


def fsync_dir(path: Path) -> None:
    """Make renames and new entries in folder ``path`` durable (POSIX: fsync the folder)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that a reader sees the old file or the whole new one, never a part.

    On any failure (disk full, read-only file system, Ctrl-C) the temporary file is removed; an
    ``OSError`` becomes an :class:`~rigcal.calib.io.atomic.OutputError` naming ``path``.
    """
    path = Path(path)
    tmp = path.with_name(f"{_TMP_PREFIX}{os.getpid()}-{path.name}")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)  # the umask applies
    except OSError as e:
        raise output_error(e, path) from None
    try:
        try:
            view = memoryview(data)
            while view:
                n = os.write(fd, view)
                view = view[n:]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as e:
        # a 0-byte or partial temporary frame must not stay behind on a full disk
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        if isinstance(e, OSError):
            raise output_error(e, path) from None
        raise
    fsync_dir(path.parent)


def atomic_write_png(path: Path, image: np.ndarray) -> None:
    """Encode ``image`` ((H, W) uint8/uint16 or (H, W, 3) uint8 BGR) as PNG and write it atomically."""
    import cv2

    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise InputError(f"cannot encode frame {path.name} as PNG (shape {image.shape}, dtype {image.dtype})")
    atomic_write_bytes(path, buf.tobytes())


class Session:
    """A capture session folder. Create with :meth:`create`, reopen with :meth:`open`."""

    def __init__(self, path: Path, meta: dict[str, Any]) -> None:
        self.path = Path(path)
        self.meta = meta
        self._tail_checked = False

    # ---- creation and opening -------------------------------------------------------------
    @classmethod
    def create(cls, directory: str | os.PathLike[str], *, meta: dict[str, Any]) -> Session:
        """Make a new session in ``directory`` (created, or existing and empty) with ``meta`` as
        ``session.yaml`` (``schema_version``, ``software`` and ``created`` are added)."""
        path = Path(directory)
        if (path / SESSION_FILE).exists():
            raise SessionError(
                f"{path} is already a session ({SESSION_FILE} exists); "
                "resume it with `rigcal capture --resume` or choose another --out folder"
            )
        if path.exists() and not path.is_dir():
            raise SessionError(f"{path} exists and is not a folder; choose another --out folder")
        if path.is_dir() and any(path.iterdir()):
            raise SessionError(f"{path} is not empty; a new session needs an empty or new folder")
        from rigcal.app import __version__

        full = {"schema_version": SCHEMA_VERSION, "software": f"rigcal {__version__}",
                "created": time.time()}
        full.update(plain_data(meta))
        full["schema_version"] = SCHEMA_VERSION
        s = cls(path, full)
        created = [p for p in (path, *path.parents) if not p.exists()]
        try:
            path.mkdir(parents=True, exist_ok=True)
            s._write_meta()  # first, so that an interrupted create leaves nothing or a session that opens
            (path / FRAMES_DIR).mkdir(exist_ok=True)
            (path / RESULTS_DIR).mkdir(exist_ok=True)
        except BaseException as e:
            _undo_create(path, created)
            if isinstance(e, OSError):
                raise output_error(e, path, "no session was created") from None
            if isinstance(e, OutputError):
                raise OutputError(f"{e}; no session was created", e.exit_status, e.errno) from None
            raise
        return s

    @classmethod
    def open(cls, directory: str | os.PathLike[str]) -> Session:
        """Open an existing session (also one interrupted by a crash)."""
        path = Path(directory)
        f = path / SESSION_FILE
        if not f.is_file():
            raise SessionError(f"{path} is not a session: {SESSION_FILE} is missing")
        try:
            text = f.read_bytes().decode("utf-8")
        except UnicodeDecodeError as e:
            raise SessionError(f"{f}: byte {e.start} is not UTF-8; session.yaml is YAML text") from None
        except OSError as e:
            raise SessionError(f"{f} cannot be read ({e.strerror or e})") from None
        try:
            meta = load_yaml(text, str(f))
        except FileFormatError as e:
            raise SessionError(str(e)) from None
        if not isinstance(meta, dict):
            raise SessionError(f"{f}: expected a mapping at the top, found {type(meta).__name__}")
        ver = meta.get("schema_version")
        if ver != SCHEMA_VERSION:
            raise SessionError(
                f"{f}: schema_version {ver!r} is not supported (this rigcal reads {SCHEMA_VERSION})"
            )
        _check_meta(meta, f)
        return cls(path, meta)

    # ---- metadata ------------------------------------------------------------------------
    def _write_meta(self) -> None:
        text = yaml.safe_dump(self.meta, sort_keys=False, allow_unicode=True)
        atomic_write_bytes(self.path / SESSION_FILE, text.encode("utf-8"))

    def update_meta(self, **fields: Any) -> None:
        """Set top-level fields of ``session.yaml`` and rewrite it atomically."""
        self.meta.update(plain_data(fields))
        self._write_meta()

    def frame_problem(self, record: PoseRecord) -> str | None:
        """Why ``record``'s frames cannot be used (one missing, 0 bytes, truncated, not an image),
        or None when every one is whole; the header and the end of each file are read, nothing decoded."""
        from rigcal.calib.io.images import ImageReadError, check_image

        for cam, p in record.frames.items():
            try:
                check_image(p)
            except ImageReadError as e:
                return f"pose {record.index}, {cam}: {e}"
        return None

    @property
    def camera_names(self) -> list[str]:
        """Camera names (``cam0``, ``cam1``…) in stream order: from ``session.yaml``, else the frame folders."""
        cams = self.meta.get("cameras")
        if isinstance(cams, dict):
            return list(cams)
        if isinstance(cams, list):
            return [c if isinstance(c, str) else c["name"] for c in cams]
        frames = self.path / FRAMES_DIR
        return sorted(p.name for p in frames.iterdir() if p.is_dir()) if frames.is_dir() else []

    @property
    def target_spec(self) -> str | dict[str, Any] | None:
        """The target as the plan gave it (file name, short form, or mapping)."""
        return self.meta.get("target")

    @property
    def results_dir(self) -> Path:
        d = self.path / RESULTS_DIR
        d.mkdir(exist_ok=True)
        return d

    @property
    def recording_path(self) -> Path:
        return self.path / RECORDING_FILE

    @property
    def truth_path(self) -> Path:
        return self.path / TRUTH_FILE

    def frame_path(self, camera: str, index: int) -> Path:
        """Where frame ``index`` of ``camera`` lives: ``frames/<camera>/<index:06d>.png``."""
        return self.path / FRAMES_DIR / camera / f"{int(index):06d}.png"

    # ---- exclusive use ---------------------------------------------------------------------
    def lock(self) -> SessionLock:
        """An exclusive lock for capturing into this session (``with session.lock(): …``).

        Two captures appending to one ``poses.jsonl`` would interleave their poses; the lock is a
        ``flock`` on ``<session>/.lock``, which the kernel releases when the holder dies, even by
        kill -9, so a crashed capture never leaves the session locked.
        """
        return SessionLock(self.path / LOCK_FILE)

    # ---- writing -------------------------------------------------------------------------
    def write_frame(self, camera: str, index: int, image: np.ndarray) -> Path:
        """Store one frame atomically; returns its path."""
        p = self.frame_path(camera, index)
        if not p.parent.is_dir():
            try:
                p.parent.mkdir(parents=True, exist_ok=True)
                fsync_dir(p.parent.parent)  # the new camera folder must survive a power cut too
            except OSError as e:
                raise output_error(e, p.parent, _KEPT) from None
        try:
            atomic_write_png(p, image)
        except OutputError as e:
            raise OutputError(f"{e}; {_KEPT}", e.exit_status, e.errno) from None
        return p

    def write_result(self, name: str, data: dict[str, Any]) -> Path:
        """Write ``results/<name>`` as YAML, atomically; returns its path."""
        p = self.results_dir / name
        atomic_write_bytes(p, yaml.safe_dump(plain_data(data), sort_keys=False, allow_unicode=True).encode("utf-8"))
        return p

    def append_record(self, record: PoseRecord) -> None:
        """Append ``record`` to ``poses.jsonl`` in one write and fsync it. Its frames must be on disk."""
        for cam, p in record.frames.items():
            if not Path(p).is_file():
                raise SessionError(f"pose {record.index}: frame of {cam} {p} is not on disk; store it first")
        if not self._tail_checked:
            self._repair_tail()
        line = json.dumps(record.to_json(self.path), sort_keys=True, default=_json_default) + "\n"
        f = self.path / POSES_FILE
        new = not f.exists()
        data = line.encode("utf-8")
        try:
            fd = os.open(f, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o666)  # the umask applies
        except OSError as e:
            raise output_error(e, f, _KEPT) from None
        try:
            start = os.fstat(fd).st_size
            try:
                n = os.write(fd, data)
                if n != len(data):  # a short write on a regular file means the disk is full
                    raise OSError(errno.ENOSPC, f"short write ({n} of {len(data)} bytes)")
                os.fsync(fd)
            except BaseException:
                # no torn line: the file ends at the last whole record, as before this append
                try:
                    os.ftruncate(fd, start)
                except OSError:
                    pass  # the torn tail is cut by the next append (_repair_tail) instead
                raise
        except OSError as e:
            raise output_error(e, f, _KEPT) from None
        finally:
            os.close(fd)
        if new:
            fsync_dir(self.path)

    def _repair_tail(self) -> None:
        """Cut a torn last line (no newline: the writer died mid-write) so that appends stay line-aligned."""
        f = self.path / POSES_FILE
        self._tail_checked = True
        if not f.exists():
            return
        data = f.read_bytes()
        if data and not data.endswith(b"\n"):
            keep = data.rfind(b"\n") + 1
            with open(f, "r+b") as fh:
                fh.truncate(keep)
                fh.flush()
                os.fsync(fh.fileno())

    # ---- reading -------------------------------------------------------------------------
    def records(self) -> list[PoseRecord]:
        """All complete pose records, one per pose index (the last line written for it), in file
        order. A torn last line is ignored; a bad line elsewhere raises :class:`SessionError` naming
        the line."""
        f = self.path / POSES_FILE
        if not f.exists():
            return []
        data = f.read_bytes()
        lines = data.split(b"\n")
        torn = lines[-1]  # empty when the file ends with a newline
        out: list[PoseRecord] = []
        for no, raw in enumerate(lines[:-1], start=1):
            if not raw.strip():
                continue
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                raise SessionError(f"{f} line {no}: byte {e.start} is not UTF-8") from None
            try:
                d = load_json(text, "", allow_nan=True)
                out.append(PoseRecord.from_json(d, self.path))
            except FileFormatError as e:
                raise SessionError(f"{f} line {no}: not a pose record ({str(e).lstrip(': ')})") from None
        del torn  # a line without its newline was being written when the process died: not a pose
        # a pose captured again on resume (its frames were missing or damaged) appends a new line:
        # the last line of an index is the pose, in the order the poses were first captured
        latest: dict[int, PoseRecord] = {}
        for r in out:
            latest[r.index] = r
        return list(latest.values())

    def completed_indices(self) -> set[int]:
        """Step indices with a record whose frames are all whole (see :meth:`frame_problem`): a
        pose whose frame is missing, empty or truncated counts as not captured."""
        return {r.index for r in self.records() if self.frame_problem(r) is None}

    def first_missing(self, total: int) -> int | None:
        """The first step index in ``range(total)`` without a record with whole frames, or None
        when all are there."""
        done = self.completed_indices()
        for i in range(total):
            if i not in done:
                return i
        return None

    def clean_temporaries(self) -> int:
        """Remove temporary files a crash left behind; returns how many were removed."""
        n = 0
        for p in self.path.rglob(f"{_TMP_PREFIX}*"):
            p.unlink(missing_ok=True)
            n += 1
        return n


#: what a failed write during capture leaves: the whole poses before it
_KEPT = "the poses stored before are kept; resume with rigcal capture --resume once fixed"


def _undo_create(path: Path, created: list[Path]) -> None:
    """Remove what :meth:`Session.create` made (the folder was new or empty, so what is in it is
    its own), and the folders in ``created`` (made by it, innermost first) when they are empty."""
    for name in (SESSION_FILE, FRAMES_DIR, RESULTS_DIR):
        p = path / name
        try:
            p.rmdir() if p.is_dir() else p.unlink(missing_ok=True)
        except OSError:
            pass
    for p in path.glob(f"{_TMP_PREFIX}*"):
        try:
            p.unlink()
        except OSError:
            pass
    for folder in created:  # innermost first; stops at the first that is not empty
        try:
            folder.rmdir()
        except OSError:
            break


class SessionLock:
    """Context manager holding an exclusive, non-blocking ``flock`` on a file (see Session.lock)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None

    def __enter__(self) -> SessionLock:
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise SessionBusyError(
                f"{self.path.parent} is being captured by another process; wait for it to finish "
                "or stop it before resuming"
            ) from None
        self._fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the lock
            self._fd = None


#: top-level fields of session.yaml that readers use, and the types they must have
_META_TYPES: dict[str, tuple[type, ...]] = {
    "plan": (dict,), "target": (str, dict), "cameras": (dict, list), "devices": (dict,), "scene": (dict,),
    "created": (int, float), "software": (str,),
}


def _check_meta(meta: dict[Any, Any], f: Path) -> None:
    """Refuse session.yaml fields of the wrong type (SessionError naming the key)."""
    for key, types in _META_TYPES.items():
        v = meta.get(key)
        if v is not None and (not isinstance(v, types) or isinstance(v, bool)):
            want = " or ".join({"dict": "a mapping", "list": "a list", "str": "text", "int": "a number",
                                "float": "a number"}[t.__name__] for t in types)
            raise SessionError(f"{f}: {key} must be {want}, found {_kind(v)}")
    cams = meta.get("cameras")
    if isinstance(cams, list):
        for i, c in enumerate(cams):
            if not isinstance(c, str) and not (isinstance(c, dict) and isinstance(c.get("name"), str)):
                raise SessionError(f"{f}: cameras[{i}] must be a camera name or a mapping with a name, "
                                   f"found {_kind(c)}")


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return o.as_posix()
    raise TypeError(f"cannot store {type(o).__name__} in poses.jsonl")
