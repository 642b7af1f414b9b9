"""Small fake devices for the capture tests: a stereo camera that renders a chessboard exactly
through a pinhole camera with OpenCV distortion, a stage that carries the board, and a chessboard
detector on cv2.findChessboardCornersSB with the Detection shape of rigcal.calib.detect.

Board frame: origin at the first inner corner, x along the rows (right), y down, z = 0 on the board.
The stage's axes place the board: X, Y (mm) shift its centre sideways and up/down, Z (mm) away from
the camera, A (deg) turns it about its vertical axis, B (deg) about its horizontal axis.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from rigcal.drivers.errors import StageError
from rigcal.drivers.protocols import (
    Axis,
    CameraInfo,
    Frame,
    FrameSet,
    StageReference,
    StreamInfo,
    check_soft_limits,
)

W, H = 640, 480
K0 = np.array([[520.0, 0, 318.0], [0, 520.0, 242.0], [0, 0, 1]])
D0 = np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0])
BASELINE_M = 0.10


@dataclass
class Detection:
    ids: np.ndarray
    q: np.ndarray
    p_board: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)


@dataclass(frozen=True)
class Board:
    cols: int = 9
    rows: int = 6
    square: float = 0.03

    def corners(self) -> tuple[np.ndarray, np.ndarray]:
        j, i = np.meshgrid(np.arange(self.rows), np.arange(self.cols), indexing="ij")
        p = np.column_stack([i.ravel() * self.square, j.ravel() * self.square, np.zeros(i.size)])
        return np.arange(len(p)), p

    @property
    def centre(self) -> np.ndarray:
        return np.array([(self.cols - 1) * self.square / 2, (self.rows - 1) * self.square / 2, 0.0])


def detect_chessboard(target: Board, image: np.ndarray) -> Detection:
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    ok, c = cv2.findChessboardCornersSB(gray, (target.cols, target.rows), flags=cv2.CALIB_CB_ACCURACY)
    if not ok:
        return Detection(np.zeros(0, int), np.zeros((0, 2)), np.zeros((0, 3)))
    q = np.asarray(c, dtype=np.float64).reshape(-1, 2)
    ids, p = target.corners()
    # the detector may return the grid reversed; put id 0 nearest to where the board's origin projects
    if np.linalg.norm(q[0] - q[-1]) > 0 and q[0, 0] > q[-1, 0]:
        q = q[::-1].copy()
    return Detection(ids, q, p)


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def board_pose(pos: dict[str, float], board: Board, z0: float = 0.55) -> tuple[np.ndarray, np.ndarray]:
    """(R_cam0_board, t_cam0_board) for stage position ``pos`` (X, Y, Z mm; A, B deg)."""
    R = rot_y(math.radians(pos.get("A", 0.0))) @ rot_x(math.radians(pos.get("B", 0.0)))
    centre = np.array([pos.get("X", 0.0) / 1000, pos.get("Y", 0.0) / 1000, z0 + pos.get("Z", 0.0) / 1000])
    t = centre - R @ board.centre
    return R, t


class _Rays:
    """Undistorted normalised image coordinates of every pixel (computed once per K, D)."""

    cache: dict[tuple, np.ndarray] = {}

    @classmethod
    def get(cls, K: np.ndarray, D: np.ndarray) -> np.ndarray:
        key = (K.tobytes(), D.tobytes())
        if key not in cls.cache:
            u, v = np.meshgrid(np.arange(W, dtype=np.float64), np.arange(H, dtype=np.float64))
            pts = np.column_stack([u.ravel(), v.ravel()]).reshape(-1, 1, 2)
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)
            xy = cv2.undistortPoints(pts, K, D, None, None, None, crit).reshape(H, W, 2)
            cls.cache[key] = xy
        return cls.cache[key]


def render(board: Board, R: np.ndarray, t: np.ndarray, K: np.ndarray = K0, D: np.ndarray = D0,
           exposure: float = 1.0, blur_sigma: float = 0.0) -> np.ndarray:
    """(H, W) uint8 image of the chessboard (white margin of one square) at pose R, t in the camera."""
    xy = _Rays.get(K, D)
    rays = np.dstack([xy, np.ones((H, W))])
    n = R[:, 2]
    denom = rays @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (n @ t) / denom
    p = rays * s[..., None] - t
    b = p @ R  # board coordinates: R^T (p - t)
    bx, by = b[..., 0] / board.square, b[..., 1] / board.square
    inside = (bx > -2) & (bx < board.cols + 1) & (by > -2) & (by < board.rows + 1) & (s > 0)
    pattern = (bx > -1) & (bx < board.cols) & (by > -1) & (by < board.rows)
    # anti-aliased squares: sin(π b) / (π |∇b|) is the signed distance (pixels) to the nearest line,
    # clipped to a one-pixel ramp, so corners land where they project (no half-pixel aliasing bias)
    ramp = []
    for c in (bx, by):
        gv, gu = np.gradient(c)
        d = np.sin(np.pi * c) / (np.pi * np.maximum(np.hypot(gu, gv), 1e-9))
        ramp.append(np.clip(d, -0.5, 0.5))
    white = 0.5 - 2.0 * ramp[0] * ramp[1]  # 1 on white squares, 0 on black ones
    img = np.full((H, W), 60.0)  # grey background
    img[inside] = 215.0
    sel = inside & pattern
    img[sel] = 25.0 + (215.0 - 25.0) * white[sel]
    if blur_sigma > 0:
        img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur_sigma)
    return np.clip(img * exposure, 0, 255).astype(np.uint8)


def project(board: Board, R: np.ndarray, t: np.ndarray, K: np.ndarray = K0, D: np.ndarray = D0) -> np.ndarray:
    _, p = board.corners()
    q, _ = cv2.projectPoints(p, cv2.Rodrigues(R)[0], t, K, D)
    return q.reshape(-1, 2)


class FakeStage:
    """A stage with soft limits that carries the board; moves take ``move_s`` (interruptible).

    ``reference()`` reports ``controller``, whether it is homed, its position as the machine
    position and no work offset. ``absolute`` models absolute encoders (always homed, the
    position survives a power cycle); otherwise :meth:`power_cycle` makes the position 0 where
    the stage stands and forgets the homing, as a stepper controller does. ``stop_fails`` makes
    ``stop()`` raise (a controller that no longer answers)."""

    def __init__(self, axes: dict[str, tuple[str, float, float]] | None = None, move_s: float = 0.0, *,
                 controller: str = "fake-stage 1.0", absolute: bool = False) -> None:
        spec = axes or {"A": ("deg", -60, 60)}
        self._axes = {k: Axis(k, u, lo, hi) for k, (u, lo, hi) in spec.items()}
        self.pos = {k: 0.0 for k in self._axes}
        self.move_s = move_s
        self.moves: list[dict[str, float]] = []
        self.stops = 0
        self.homes = 0
        self.opened = False
        self.controller = controller
        self.absolute = absolute
        self.homed = absolute
        self.stop_fails = False
        self._stop = threading.Event()
        self.lock = threading.Lock()

    def reference(self) -> StageReference:
        with self.lock:
            return StageReference(self.controller, self.homed, dict(self.pos), {k: 0.0 for k in self._axes})

    def power_cycle(self) -> None:
        if not self.absolute:
            with self.lock:
                self.pos = {k: 0.0 for k in self._axes}
            self.homed = False

    @property
    def axes(self) -> dict[str, Axis]:
        return self._axes

    def open(self) -> None:
        self.opened = True

    def close(self) -> None:
        self.opened = False

    def home(self) -> None:
        self.move_to(**{k: 0.0 for k in self._axes})
        self.homes += 1
        self.homed = True

    def move_to(self, **targets: float) -> None:
        check_soft_limits("fake-stage", self._axes, targets)
        self._stop.clear()
        self.moves.append(dict(targets))
        if self.move_s and self._stop.wait(self.move_s):
            raise StageError("fake-stage", "motion stopped")
        with self.lock:
            self.pos.update({k: float(v) for k, v in targets.items()})

    def position(self) -> dict[str, float]:
        with self.lock:
            return dict(self.pos)

    def stop(self) -> None:
        self.stops += 1
        self._stop.set()
        if self.stop_fails:
            raise StageError("fake-stage", "no answer to the stop command")


@dataclass
class FakeStereo:
    """A two-stream camera rendering the board carried by ``stage``; knobs for gate tests.

    ``shake_px`` moves the board by that many pixels (roughly) between consecutive grabs for the first
    ``shake_grabs`` grabs after each move; ``skew_s`` the stereo skew reported; ``exposure`` a gain on
    the rendered image (set_controls(exposure=e) sets it to e / nominal_exposure).
    """

    stage: FakeStage | None
    board: Board = field(default_factory=Board)
    streams: tuple[str, ...] = ("left", "right")
    skew_s: float = 0.0002
    shake_px: float = 0.0
    shake_grabs: int = 0
    blur_sigma: float = 0.0
    exposure: float = 1.0
    nominal_exposure: float = 0.01
    fixed_pose: dict[str, float] | None = None
    grab_s: float = 0.0
    grabs: int = 0
    controls: list[dict] = field(default_factory=list)
    _since_move: int = 0
    _last_moves: int = 0

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def info(self) -> CameraInfo:
        return CameraInfo("fake-stereo", "test", "0001",
                          tuple(StreamInfo(s, W, H, "GREY") for s in self.streams), "fake")

    def set_controls(self, **controls):
        self.controls.append(dict(controls))
        if "exposure" in controls:
            self.exposure = float(controls["exposure"]) / self.nominal_exposure
        return dict(controls)

    def grab(self, timeout_s: float = 2.0) -> FrameSet:
        if self.grab_s:
            time.sleep(self.grab_s)
        pos = dict(self.fixed_pose or (self.stage.position() if self.stage else {}))
        if self.stage is not None and len(self.stage.moves) != self._last_moves:
            self._last_moves, self._since_move = len(self.stage.moves), 0
        if self._since_move < self.shake_grabs:  # the board still swings after the move
            pos["X"] = pos.get("X", 0.0) + (self._since_move % 2) * self.shake_px * 0.55 / 520 * 1000
        self._since_move += 1
        R, t = board_pose(pos, self.board)
        frames = {}
        for i, s in enumerate(self.streams):
            ti = t + np.array([-BASELINE_M * i, 0, 0])
            img = render(self.board, R, ti, exposure=self.exposure, blur_sigma=self.blur_sigma)
            frames[s] = Frame(img, 1000.0 + self.grabs * 0.05 + i * self.skew_s, self.grabs)
        self.grabs += 1
        return FrameSet(frames, skew_s=self.skew_s)


# ---- fast devices for the crash test (registered as spec kinds ``fake:``) --------------------
_LAST_STAGE: list[FakeStage] = []


def noise_image(a_value: float, stream: int, shape: tuple[int, int] = (48, 64)) -> np.ndarray:
    """A reproducible image for stage position ``a_value`` and stream number: lets a test check
    that every stored frame is the whole, right frame."""
    rng = np.random.default_rng([int(round(a_value * 1000)) & 0xFFFFFFFF, stream])
    return rng.integers(0, 256, shape, dtype=np.uint8)


class NoiseCamera:
    """Two streams of :func:`noise_image` for the current position of the last fast stage."""

    def __init__(self) -> None:
        self.grabs = 0

    def open(self) -> None:
        pass

    def close(self) -> None:
        pass

    def info(self) -> CameraInfo:
        return CameraInfo("noise", "test", "0002", (StreamInfo("left", 64, 48, "GREY"),
                                                  StreamInfo("right", 64, 48, "GREY")), "fake")

    def set_controls(self, **controls):
        return dict(controls)

    def grab(self, timeout_s: float = 2.0) -> FrameSet:
        a = _LAST_STAGE[-1].position().get("A", 0.0) if _LAST_STAGE else 0.0
        self.grabs += 1
        return FrameSet({s: Frame(noise_image(a, i), float(self.grabs), self.grabs)
                         for i, s in enumerate(("left", "right"))}, skew_s=0.0)


def open_noise_camera(rest: str, **options) -> NoiseCamera:
    return NoiseCamera()


def open_fast_stage(rest: str, **options) -> FakeStage:
    """A new fast stage per call (per process in the crash test): absolute encoders, so a resume
    finds it referenced as the session left it."""
    st = FakeStage({"A": ("deg", -1000, 1000)}, move_s=0.0, absolute=True)
    _LAST_STAGE.append(st)
    return st


#: the stage ``fake:bench`` opens: one object that outlives a capture, for resume tests that
#: power-cycle it in between; tests replace it (``BENCH[0] = FakeStage(...)``)
BENCH: list[FakeStage] = [FakeStage({"A": ("deg", -1000, 1000)})]
#: the options the last ``fake:`` stage was opened with (``--unlock`` passes allow_unlock)
OPENED_WITH: list[dict] = []


def open_bench_stage(rest: str, **options) -> FakeStage:
    OPENED_WITH.append(dict(options))
    _LAST_STAGE.append(BENCH[0])
    return BENCH[0]


class UnreachableStage(FakeStage):
    """A stage whose controller is not plugged in: ``open()`` fails, as a serial port that is not there."""

    def open(self) -> None:
        from rigcal.drivers.errors import DeviceNotFoundError

        raise DeviceNotFoundError("fake:unplugged", "no such port /dev/ttyUSB9")


def open_unreachable_stage(rest: str, **options) -> FakeStage:
    st = UnreachableStage({"A": ("deg", -1000, 1000)})
    _LAST_STAGE.append(st)
    return st
