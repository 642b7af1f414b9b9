"""``replay:DIR`` — a Camera that plays back PNG frames from a session or a folder.

Layouts, tried in this order:

- a session: ``DIR/frames/<stream>/<index:06d>.png`` (streams are the sub-folders, e.g. ``cam0``,
  ``cam1``); timestamps come from ``DIR/poses.jsonl`` (its ``time`` field) where present;
- a folder of sub-folders of PNGs: one stream per sub-folder;
- a folder of PNGs: one stream ``image``.

Frames play in name order; with several streams only the names present in every stream are
played, so that a grab always returns a complete set. Without timestamps from a session, frame
k is stamped ``k / fps``. Options: ``replay:DIR?loop=1&fps=10``.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.images import ImageReadError, read_image
from rigcal.calib.io.yamlsafe import load_json

from .errors import CameraError, DeviceNotFoundError, DeviceSpecError
from .protocols import CameraInfo, Frame, FrameSet, StreamInfo

_OPTIONS = {"loop": lambda v: v.lower() in ("1", "true", "yes"), "fps": float}


def _pngs(folder: Path) -> dict[str, Path]:
    return {p.stem: p for p in sorted(folder.glob("*.png")) if not p.name.startswith(".")}


class ReplayCamera:
    """Plays back frames; see the module text for the layouts. ``fps`` > 0, ``loop`` repeats."""

    def __init__(self, directory: str | Path, *, name: str | None = None, fps: float = 30.0, loop: bool = False):
        self.directory = Path(directory)
        self.name = name or f"replay:{directory}"
        if not (np.isfinite(fps) and fps > 0):
            raise DeviceSpecError(f"{self.name}: fps must be a positive number of frames per second, got {fps!r}")
        self.fps = float(fps)
        self.loop = bool(loop)
        self._streams: dict[str, dict[str, Path]] = {}
        self._names: list[str] = []
        self._times: dict[str, float] = {}
        self._cursor = 0
        self._open = False
        self._lock = threading.Lock()
        self._shapes: dict[str, tuple[int, int, str]] = {}

    # --- Camera protocol --------------------------------------------------------------
    def open(self) -> None:
        d = self.directory
        if not d.is_dir():
            raise DeviceNotFoundError(self.name, f"folder {d} does not exist")
        frames = d / "frames"
        if frames.is_dir():
            streams = {p.name: _pngs(p) for p in sorted(frames.iterdir()) if p.is_dir()}
            self._times = _session_times(d / "poses.jsonl")
        else:
            subdirs = {p.name: _pngs(p) for p in sorted(d.iterdir()) if p.is_dir()}
            subdirs = {k: v for k, v in subdirs.items() if v}
            streams = subdirs or {"image": _pngs(d)}
        streams = {k: v for k, v in streams.items() if v}
        if not streams:
            raise DeviceNotFoundError(self.name, f"no PNG frames in {d} (nor in {d}/frames/<camera>/)")
        common = set.intersection(*(set(v) for v in streams.values()))
        if not common:
            raise CameraError(self.name, f"streams {sorted(streams)} in {d} share no frame names")
        self._streams = streams
        self._names = sorted(common)
        first = {s: self._read(s, self._names[0]) for s in streams}
        self._shapes = {s: (img.shape[1], img.shape[0], _pixel_format(img)) for s, img in first.items()}
        self._cursor = 0
        self._open = True

    def close(self) -> None:
        self._open = False

    def info(self) -> CameraInfo:
        if not self._open:
            raise CameraError(self.name, "camera is not open; call open() first")
        streams = tuple(StreamInfo(s, w, h, fmt) for s, (w, h, fmt) in self._shapes.items())
        return CameraInfo(name=self.name, bus="file", serial=str(self.directory), streams=streams,
                          driver="rigcal.drivers.replay")

    def set_controls(self, **controls: Any) -> dict[str, Any]:
        """Recorded frames cannot change: any control is refused by name."""
        if controls:
            raise CameraError(self.name, f"a replay has no controls; cannot set {sorted(controls)}")
        return {}

    def grab(self, timeout_s: float = 2.0) -> FrameSet:
        """The next frame of every stream; raises CameraError at the end unless ``loop``."""
        if not self._open:
            raise CameraError(self.name, "camera is not open; call open() before grab()")
        with self._lock:
            k = self._cursor
            if k >= len(self._names):
                if not self.loop:
                    raise CameraError(self.name, f"end of replay after {len(self._names)} frames")
            self._cursor += 1
        n = len(self._names)
        name = self._names[k % n]
        t = self._times.get(name, (k % n) / self.fps) + (k // n) * self._span_s()
        frames = {s: Frame(self._read(s, name), float(t), k) for s in self._streams}
        return FrameSet(frames=frames, skew_s=0.0, meta={"frame": name, "files": {
            s: str(self._streams[s][name]) for s in self._streams}})

    # --- frames -----------------------------------------------------------------------
    def frame_names(self) -> list[str]:
        """The names (file stems) that play, in order."""
        return list(self._names)

    def _span_s(self) -> float:
        """Duration of one round of the replay, so that a looped clock keeps increasing."""
        times = [self._times[n] for n in self._names if n in self._times]
        if len(times) == len(self._names) and times:
            return max(times) - min(times) + 1.0 / self.fps
        return len(self._names) / self.fps

    def _read(self, stream: str, name: str) -> np.ndarray:
        path = self._streams[stream][name]
        try:
            return read_image(path)
        except ImageReadError as e:
            raise CameraError(self.name, f"frame {path} cannot be read ({e})") from None


def _pixel_format(img: np.ndarray) -> str:
    if img.ndim == 3:
        return "BGR8" if img.dtype == np.uint8 else "BGR16"
    return "GRAY8" if img.dtype == np.uint8 else "GRAY16"


def _session_times(path: Path) -> dict[str, float]:
    """Frame name -> ``time`` of each complete line of a session's poses.jsonl (torn lines ignored)."""
    if not path.is_file():
        return {}
    out: dict[str, float] = {}
    for line in path.read_text(encoding="utf-8", errors="replace").splitlines():
        try:
            rec = load_json(line, str(path), allow_nan=True)
            out[f"{int(rec['index']):06d}"] = float(rec["time"])
        except (FileFormatError, ValueError, KeyError, TypeError, OverflowError):
            continue  # a torn last line after a crash, a line without a time, or not a record at all
    return out


def open_replay_camera(rest: str, **options: Any) -> ReplayCamera:
    """``replay:DIR[?loop=1&fps=10]`` -> a ReplayCamera (not yet opened)."""
    spec = f"replay:{rest}"
    where, _, query = rest.partition("?")
    if not where:
        raise DeviceSpecError(f"{spec!r}: give the folder to play, e.g. replay:sessions/2024-01-01")
    opts: dict[str, Any] = {}
    for pair in filter(None, query.split("&")):
        key, sep, value = pair.partition("=")
        if not sep or key not in _OPTIONS:
            raise DeviceSpecError(f"{spec!r}: unknown option {pair!r}; replay takes loop=0|1 and fps=N")
        try:
            opts[key] = _OPTIONS[key](value)
        except ValueError:
            raise DeviceSpecError(f"{spec!r}: option {key}={value!r} is not valid") from None
    for key, value in options.items():
        if key not in _OPTIONS:
            raise DeviceSpecError(f"{spec!r}: unknown option {key!r}; replay takes loop and fps")
        opts[key] = value
    return ReplayCamera(where, name=spec, **opts)
