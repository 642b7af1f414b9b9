"""A V4L2 capture device over a ``DeviceFile``: what it can do, its format, controls, and
memory-mapped streaming with kernel timestamps and sequence numbers.

Follows the V4L2 API specification ("Streaming I/O (Memory Mapping)"): REQBUFS, QUERYBUF + mmap,
QBUF every buffer, STREAMON; then per frame select → DQBUF → copy → QBUF. The copy means a frame
handed out never aliases a kernel buffer, so frames already stored stay valid when the device
goes away.
"""

from __future__ import annotations

import ctypes as C
import errno
import time
from dataclasses import dataclass, field
from typing import Any

from . import abi
from .errors import (
    CameraDisconnectedError,
    CameraError,
    CameraNotFoundError,
    CameraTimeoutError,
    ControlError,
    FormatRejectedError,
)
from .kernel import DeviceFile

_GONE = (errno.ENODEV, errno.EIO, errno.ENXIO, errno.EBADF)


@dataclass(frozen=True)
class FrameSize:
    """A frame size and the rates (frames/s) offered at it; ``stepwise`` sizes list their bounds."""

    width: int
    height: int
    fps: tuple[float, ...] = ()


@dataclass(frozen=True)
class FormatInfo:
    """One pixel format: fourcc (``MJPG``), the driver's description, compressed flag, sizes."""

    fourcc: str
    description: str
    compressed: bool
    sizes: tuple[FrameSize, ...]


@dataclass(frozen=True)
class ControlInfo:
    """One control: id, name, V4L2 type, range, default, current value, menu entries, flags."""

    id: int
    name: str
    type: int
    minimum: int
    maximum: int
    step: int
    default: int
    value: int | None
    menu: dict[int, str] = field(default_factory=dict)
    flags: int = 0


@dataclass(frozen=True)
class PixFormat:
    """The format in force: size in pixels, fourcc, bytes per line and per image."""

    width: int
    height: int
    fourcc: str
    bytesperline: int
    sizeimage: int


@dataclass
class RawFrame:
    """One dequeued buffer, copied: the bytes used, kernel timestamp (s, CLOCK_MONOTONIC), sequence
    number, buffer flags."""

    data: bytes
    timestamp_s: float
    sequence: int
    flags: int


class V4L2Device:
    """One device node. ``device`` is the spec string named by errors; ``file`` the open node."""

    def __init__(self, device: str, file: DeviceFile) -> None:
        self.device = device
        self.file = file
        self._maps: list[Any] = []
        self._streaming = False
        cap = abi.v4l2_capability()
        try:
            self._ioctl(abi.VIDIOC_QUERYCAP, cap, "query capabilities")
        except OSError as e:
            if e.errno in (errno.ENOTTY, errno.EINVAL):
                raise CameraNotFoundError(device, f"not a V4L2 device (VIDIOC_QUERYCAP: {e.strerror})") from e
            raise CameraError(device, f"cannot query capabilities: {e}") from e
        self.driver = cap.driver.decode(errors="replace")
        self.card = cap.card.decode(errors="replace")
        self.bus_info = cap.bus_info.decode(errors="replace")
        self.version = cap.version
        self.caps = cap.device_caps if cap.capabilities & abi.CAP_DEVICE_CAPS else cap.capabilities

    # -- ioctl with errors that name the device ---------------------------------------------------
    def _ioctl(self, request: int, arg: Any, what: str) -> None:
        try:
            self.file.ioctl(request, arg)
        except OSError as e:
            if e.errno in _GONE:
                raise CameraDisconnectedError(self.device, f"device gone while trying to {what}: {e}") from e
            raise

    @property
    def can_capture(self) -> bool:
        return bool(self.caps & abi.CAP_VIDEO_CAPTURE) and bool(self.caps & abi.CAP_STREAMING)

    # -- enumeration -----------------------------------------------------------------------------
    def formats(self) -> list[FormatInfo]:
        """Every pixel format with its frame sizes and rates (ENUM_FMT, ENUM_FRAMESIZES, ENUM_FRAMEINTERVALS)."""
        out = []
        for i in range(64):
            d = abi.v4l2_fmtdesc(index=i, type=abi.BUF_TYPE_VIDEO_CAPTURE)
            try:
                self._ioctl(abi.VIDIOC_ENUM_FMT, d, "enumerate formats")
            except OSError as e:
                if e.errno == errno.EINVAL:
                    break
                raise
            sizes = self._sizes(d.pixelformat)
            out.append(FormatInfo(abi.fourcc_str(d.pixelformat), d.description.decode(errors="replace"),
                                  bool(d.flags & 0x1), tuple(sizes)))
        return out

    def _sizes(self, pixfmt: int) -> list[FrameSize]:
        sizes = []
        for i in range(256):
            s = abi.v4l2_frmsizeenum(index=i, pixel_format=pixfmt)
            try:
                self._ioctl(abi.VIDIOC_ENUM_FRAMESIZES, s, "enumerate frame sizes")
            except OSError as e:
                if e.errno == errno.EINVAL:
                    break
                raise
            if s.type == abi.FRMSIZE_TYPE_DISCRETE:
                w, h = s.discrete.width, s.discrete.height
                sizes.append(FrameSize(w, h, tuple(self._rates(pixfmt, w, h))))
            else:
                sw = s.stepwise
                for w, h in ((sw.min_width, sw.min_height), (sw.max_width, sw.max_height)):
                    sizes.append(FrameSize(w, h, tuple(self._rates(pixfmt, w, h))))
                break
        return sizes

    def _rates(self, pixfmt: int, w: int, h: int) -> list[float]:
        rates = []
        for i in range(64):
            f = abi.v4l2_frmivalenum(index=i, pixel_format=pixfmt, width=w, height=h)
            try:
                self._ioctl(abi.VIDIOC_ENUM_FRAMEINTERVALS, f, "enumerate frame intervals")
            except OSError as e:
                if e.errno == errno.EINVAL:
                    break
                raise
            fr = f.discrete if f.type == abi.FRMIVAL_TYPE_DISCRETE else f.stepwise.min
            if fr.numerator:
                rates.append(fr.denominator / fr.numerator)
            if f.type != abi.FRMIVAL_TYPE_DISCRETE:
                break
        return rates

    def controls(self) -> list[ControlInfo]:
        """Every enabled control with its current value (QUERYCTRL with NEXT_CTRL, QUERYMENU, G_CTRL)."""
        out = []
        cid = abi.CTRL_FLAG_NEXT_CTRL
        for _ in range(512):
            q = abi.v4l2_queryctrl(id=cid)
            try:
                self._ioctl(abi.VIDIOC_QUERYCTRL, q, "enumerate controls")
            except OSError as e:
                if e.errno == errno.EINVAL:
                    break
                raise
            cid = q.id | abi.CTRL_FLAG_NEXT_CTRL
            if q.flags & abi.CTRL_FLAG_DISABLED or q.type == abi.CTRL_TYPE_CTRL_CLASS:
                continue
            menu = {}
            if q.type in (abi.CTRL_TYPE_MENU, abi.CTRL_TYPE_INTEGER_MENU):
                for k in range(q.minimum, q.maximum + 1):
                    m = abi.v4l2_querymenu(id=q.id, index=k)
                    try:
                        self._ioctl(abi.VIDIOC_QUERYMENU, m, "enumerate a menu")
                    except OSError:
                        continue
                    menu[k] = m.name.decode(errors="replace") if q.type == abi.CTRL_TYPE_MENU else str(m.value)
            value = None
            if q.type in (abi.CTRL_TYPE_INTEGER, abi.CTRL_TYPE_BOOLEAN, abi.CTRL_TYPE_MENU,
                          abi.CTRL_TYPE_INTEGER_MENU):
                try:
                    value = self.get_control(q.id)
                except (OSError, ControlError):
                    value = None
            out.append(ControlInfo(q.id, q.name.decode(errors="replace"), q.type, q.minimum, q.maximum,
                                   q.step, q.default_value, value, menu, q.flags))
        return out

    def query_control(self, cid: int) -> abi.v4l2_queryctrl | None:
        q = abi.v4l2_queryctrl(id=cid)
        try:
            self._ioctl(abi.VIDIOC_QUERYCTRL, q, "query a control")
        except OSError as e:
            if e.errno == errno.EINVAL:
                return None
            raise
        return None if q.flags & abi.CTRL_FLAG_DISABLED else q

    def get_control(self, cid: int) -> int:
        c = abi.v4l2_control(id=cid)
        try:
            self._ioctl(abi.VIDIOC_G_CTRL, c, f"read control 0x{cid:x}")
        except OSError as e:
            raise ControlError(self.device, f"cannot read control 0x{cid:x}: {e}") from e
        return int(c.value)

    def set_control(self, cid: int, value: int) -> int:
        """Set a control; returns the value read back (the device may clamp or round it)."""
        c = abi.v4l2_control(id=cid, value=int(value))
        try:
            self._ioctl(abi.VIDIOC_S_CTRL, c, f"set control 0x{cid:x}")
        except OSError as e:
            raise ControlError(self.device, f"control 0x{cid:x} refused value {value}: {e}") from e
        return self.get_control(cid)

    # -- format ----------------------------------------------------------------------------------
    def get_format(self) -> PixFormat:
        f = abi.v4l2_format(type=abi.BUF_TYPE_VIDEO_CAPTURE)
        self._ioctl(abi.VIDIOC_G_FMT, f, "read the format")
        p = f.fmt.pix
        return PixFormat(p.width, p.height, abi.fourcc_str(p.pixelformat), p.bytesperline, p.sizeimage)

    def set_format(self, fourcc: str, width: int, height: int) -> PixFormat:
        """S_FMT; FormatRejectedError when the driver substitutes another format or size."""
        f = abi.v4l2_format(type=abi.BUF_TYPE_VIDEO_CAPTURE)
        f.fmt.pix.width, f.fmt.pix.height = width, height
        f.fmt.pix.pixelformat = abi.fourcc(fourcc)
        f.fmt.pix.field = abi.FIELD_NONE
        try:
            self._ioctl(abi.VIDIOC_S_FMT, f, "set the format")
        except OSError as e:
            raise FormatRejectedError(self.device, f"format {fourcc} {width}x{height} refused: {e}") from e
        p = f.fmt.pix
        got = PixFormat(p.width, p.height, abi.fourcc_str(p.pixelformat), p.bytesperline, p.sizeimage)
        if (got.fourcc, got.width, got.height) != (fourcc.strip(), width, height):
            offered = ", ".join(
                f"{fi.fourcc} " + "/".join(f"{s.width}x{s.height}" for s in fi.sizes) for fi in self.formats()
            )
            raise FormatRejectedError(
                self.device,
                f"asked for {fourcc} {width}x{height}, the device gives {got.fourcc} {got.width}x{got.height}; "
                f"it offers: {offered or 'nothing'}",
            )
        return got

    def set_fps(self, fps: float) -> float:
        """S_PARM time per frame; returns the rate the device took (frames/s)."""
        p = abi.v4l2_streamparm(type=abi.BUF_TYPE_VIDEO_CAPTURE)
        p.parm.capture.timeperframe.numerator = 1000
        p.parm.capture.timeperframe.denominator = int(round(fps * 1000))
        self._ioctl(abi.VIDIOC_S_PARM, p, "set the frame rate")
        tpf = p.parm.capture.timeperframe
        return tpf.denominator / tpf.numerator if tpf.numerator else 0.0

    # -- streaming -------------------------------------------------------------------------------
    def start(self, buffers: int = 4) -> None:
        """Request, map and queue ``buffers`` buffers, then stream on; CameraError names the step."""
        try:
            self._start(buffers)
        except OSError as e:
            raise CameraError(self.device, f"cannot start streaming: {e}") from e

    def _start(self, buffers: int) -> None:
        req = abi.v4l2_requestbuffers(count=buffers, type=abi.BUF_TYPE_VIDEO_CAPTURE, memory=abi.MEMORY_MMAP)
        self._ioctl(abi.VIDIOC_REQBUFS, req, "request buffers")
        if req.count < 2:
            raise FormatRejectedError(self.device, f"only {req.count} capture buffer(s) granted; need 2 or more")
        for i in range(req.count):
            b = abi.v4l2_buffer(index=i, type=abi.BUF_TYPE_VIDEO_CAPTURE, memory=abi.MEMORY_MMAP)
            self._ioctl(abi.VIDIOC_QUERYBUF, b, "query a buffer")
            self._maps.append(self.file.mmap(b.length, b.m.offset))
            self._ioctl(abi.VIDIOC_QBUF, b, "queue a buffer")
        self._ioctl(abi.VIDIOC_STREAMON, C.c_int(abi.BUF_TYPE_VIDEO_CAPTURE), "start streaming")
        self._streaming = True

    def read(self, timeout_s: float) -> RawFrame:
        """The next frame, copied out of its buffer (which goes back to the kernel)."""
        deadline = time.monotonic() + timeout_s
        remaining = timeout_s  # the first wait is the whole timeout, not less the time to get here
        while True:
            try:
                ready = self.file.select(max(0.0, remaining))
            except OSError as e:
                raise CameraDisconnectedError(self.device, f"device gone while waiting for a frame: {e}") from e
            if not ready:
                raise CameraTimeoutError(self.device, f"no frame within {timeout_s:g} s")
            b = abi.v4l2_buffer(type=abi.BUF_TYPE_VIDEO_CAPTURE, memory=abi.MEMORY_MMAP)
            try:
                self._ioctl(abi.VIDIOC_DQBUF, b, "dequeue a frame")
            except OSError as e:
                remaining = deadline - time.monotonic()
                if e.errno == errno.EAGAIN and remaining > 0:
                    continue
                if e.errno == errno.EAGAIN:
                    raise CameraTimeoutError(self.device, f"no frame within {timeout_s:g} s") from e
                raise CameraError(self.device, f"dequeueing a frame failed: {e}") from e
            data = bytes(self._maps[b.index][: b.bytesused])
            frame = RawFrame(data, b.timestamp.tv_sec + b.timestamp.tv_usec * 1e-6, int(b.sequence), int(b.flags))
            self._ioctl(abi.VIDIOC_QBUF, b, "requeue a buffer")
            return frame

    def stop(self) -> None:
        if self._streaming:
            self._streaming = False
            try:
                self._ioctl(abi.VIDIOC_STREAMOFF, C.c_int(abi.BUF_TYPE_VIDEO_CAPTURE), "stop streaming")
            except (OSError, CameraDisconnectedError):
                pass  # a device that is gone has stopped
        for m in self._maps:
            close = getattr(m, "close", None)
            if close is not None:
                try:
                    close()
                except (BufferError, ValueError, OSError):
                    pass
        self._maps.clear()

    def close(self) -> None:
        self.stop()
        try:
            self.file.close()
        except OSError:
            pass
