"""ROS bags as camera input: ROS 1 ``.bag``, ROS 2 ``.db3`` and ``.mcap`` files, or a rosbag2 folder.

Read through the ``rosbags`` package (pure Python, no ROS install). Image topics carry
``sensor_msgs/Image`` (encodings ``mono8``, ``mono16``, ``8UC1``, ``16UC1``, ``bgr8``, ``rgb8``,
``bgra8``, ``rgba8``, ``bayer_{rggb,bggr,gbrg,grbg}{8,16}``) or ``sensor_msgs/CompressedImage``
(JPEG, PNG; decoded within the product's pixel budget, ``calib/io/images.MAX_PIXELS``).
Colour comes out BGR, as from every other camera of the product.

The frames of several topics are matched by their header stamps: each frame of the first topic
is paired with the nearest frame of every other topic when the two are each other's nearest and
at most ``max_skew_s`` apart; the frames left over are counted per topic (:class:`BagIndex`).
A bag whose header stamps are all zero is matched by the time the messages were logged.

Streams are named ``cam0``, ``cam1``, … in the order the topics are given. As a camera spec:
``replay:run.bag?topics=/left/image_raw,/right/image_raw&max_skew=0.01&loop=1`` (a path that is
not a bag goes on to the folder replay of ``drivers/replay.py``).
"""

from __future__ import annotations

import bisect
import struct
import threading
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.images import MAX_PIXELS, ImageReadError, decode_image_bytes

from .errors import CameraError, DeviceSpecError
from .protocols import CameraInfo, Frame, FrameSet, StreamInfo

#: file suffixes read as bags (a folder with ``metadata.yaml`` is a rosbag2 bag too)
BAG_SUFFIXES = (".bag", ".db3", ".mcap")
#: message types read as images -> kind
IMAGE_TYPES = {"sensor_msgs/msg/Image": "raw", "sensor_msgs/msg/CompressedImage": "compressed"}
#: default largest stamp difference (s) between the frames of one set: a third of a 30 Hz period
DEFAULT_MAX_SKEW_S = 0.010

#: raw encoding -> (channels, dtype, OpenCV conversion to BGR or None)
_RAW_ENCODINGS: dict[str, tuple[int, str, str | None]] = {
    "mono8": (1, "u1", None), "8uc1": (1, "u1", None),
    "mono16": (1, "u2", None), "16uc1": (1, "u2", None),
    "bgr8": (3, "u1", None), "8uc3": (3, "u1", None),
    "rgb8": (3, "u1", "COLOR_RGB2BGR"),
    "bgra8": (4, "u1", "COLOR_BGRA2BGR"), "rgba8": (4, "u1", "COLOR_RGBA2BGR"),
    **{f"bayer_{p}{bits}": (1, "u1" if bits == 8 else "u2", f"COLOR_Bayer{p.upper()}2BGR")
       for p in ("rggb", "bggr", "gbrg", "grbg") for bits in (8, 16)},
}


class BagError(FileFormatError):
    """A bag cannot be read, lacks a topic asked for, or holds an image message that cannot be decoded."""


def is_bag(path: str | Path | None) -> bool:
    """Whether ``path`` names a bag: a ``.bag``/``.db3``/``.mcap`` file or a folder with a
    rosbag2 ``metadata.yaml`` (and no ``session.yaml``)."""
    if not path:
        return False
    p = Path(path)
    if p.is_file():
        return p.suffix.lower() in BAG_SUFFIXES
    return p.is_dir() and (p / "metadata.yaml").is_file() and not (p / "session.yaml").is_file()


# --- decoding -----------------------------------------------------------------------------


def decode_raw_image(msg: Any, name: str, *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """A ``sensor_msgs/Image`` as (H, W) or (H, W, 3) BGR, uint8 or uint16 (own memory).

    Rows are read ``step`` bytes apart; 16-bit data follows ``is_bigendian``. BagError names
    ``name`` for an unknown encoding, a size over ``max_pixels`` or data shorter than the header says.
    """
    enc = str(msg.encoding).lower()
    if enc not in _RAW_ENCODINGS:
        raise BagError(f"{name}: image encoding {msg.encoding!r} is not read; use one of "
                       f"{', '.join(sorted(_RAW_ENCODINGS))} or a CompressedImage topic")
    ch, kind, conversion = _RAW_ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise BagError(f"{name}: an image message of {w}×{h} pixels")
    if h * w > max_pixels:
        raise BagError(f"{name}: an image message of {w}×{h} = {w * h} pixels, more than the {max_pixels} allowed")
    itemsize = 1 if kind == "u1" else 2
    row = w * ch * itemsize
    data = np.asarray(msg.data, np.uint8).reshape(-1)
    if step < row or data.size < step * (h - 1) + row:
        raise BagError(f"{name}: {msg.encoding} image {w}×{h} with step {step} needs {step * h} bytes, "
                       f"the message holds {data.size}")
    if data.size < step * h:  # a last row without its padding
        data = np.concatenate([data, np.zeros(step * h - data.size, np.uint8)])
    rows = data[: step * h].reshape(h, step)[:, :row]
    dtype = np.dtype(np.uint8) if kind == "u1" else np.dtype(">u2" if msg.is_bigendian else "<u2")
    img = np.ascontiguousarray(rows).view(dtype).reshape((h, w, ch) if ch > 1 else (h, w))
    img = img.astype(np.uint8 if kind == "u1" else np.uint16, copy=True)
    if conversion is not None:
        import cv2

        img = cv2.cvtColor(img, getattr(cv2, conversion))
    return img


def decode_compressed_image(msg: Any, name: str, *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (JPEG or PNG) as (H, W) or (H, W, 3) BGR.

    Checked as the product's image reader checks a file (``decode_image_bytes``): the header
    first (size within ``max_pixels``), then completeness (PNG ``IEND``, JPEG end-of-image), then
    the decode. A
    Bayer mosaic compressed losslessly (format ``bayer_rggb8; png compressed …``) is demosaiced.
    """
    import cv2

    fmt = str(msg.format)
    if "compresseddepth" in fmt.lower().replace(" ", ""):
        raise BagError(f"{name}: compressedDepth images are not read; record the camera's image topic")
    data = bytes(np.asarray(msg.data, np.uint8).reshape(-1))
    try:
        img = decode_image_bytes(data, name, max_pixels=max_pixels)
    except ImageReadError as e:
        raise BagError(f"a CompressedImage ({fmt!r}): {e}; record the topic again") from None
    original = fmt.split(";", 1)[0].strip().lower()
    if img.ndim == 2 and original.startswith("bayer_") and original in _RAW_ENCODINGS:
        img = cv2.cvtColor(img, getattr(cv2, _RAW_ENCODINGS[original][2]))
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    return img


def decode_image(msg: Any, msgtype: str, name: str, *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """An Image or CompressedImage message as an image array (see the two decoders)."""
    if IMAGE_TYPES.get(msgtype) == "compressed":
        return decode_compressed_image(msg, name, max_pixels=max_pixels)
    return decode_raw_image(msg, name, max_pixels=max_pixels)


def _header_stamp_ns(raw: bytes | memoryview, ros2: bool) -> int:
    """The ``header.stamp`` of a serialized Image/CompressedImage, read without deserializing the
    pixels: ROS 1 puts ``seq`` then ``secs nsecs`` (uint32, little-endian) first; CDR puts the
    4-byte encapsulation header, then ``sec`` (int32) and ``nanosec`` (uint32) in its byte order."""
    if ros2:
        endian = "<" if raw[1] & 1 else ">"
        sec, nsec = struct.unpack(endian + "iI", bytes(raw[4:12]))
    else:
        sec, nsec = struct.unpack("<II", bytes(raw[4:12]))
    return int(sec) * 1_000_000_000 + int(nsec)


# --- stamp matching ---------------------------------------------------------------------------


def _nearest(sorted_vals: list[int], idx: np.ndarray, t: int) -> int:
    """The original index (``idx[k]``) of the value of ``sorted_vals`` nearest ``t``."""
    k = bisect.bisect_left(sorted_vals, t)
    best = min((c for c in (k - 1, k) if 0 <= c < len(sorted_vals)), key=lambda c: abs(sorted_vals[c] - t))
    return int(idx[best])


def match_stamps(stamps: Sequence[Sequence[int]], max_skew_ns: int) -> list[tuple[int, ...]]:
    """Sets of frames, one per topic, matched by stamp: ``[(i0, i1, …), …]`` indices into
    ``stamps[t]``, ordered by the first topic's stamp.

    A frame ``i0`` of the first topic and ``j`` of topic t match when each is the other's nearest
    and they are at most ``max_skew_ns`` apart; a set is made only when every topic matched ``i0``.
    """
    ref = np.asarray(stamps[0], np.int64)
    order0 = np.argsort(ref, kind="stable")
    sorted_ref = ref[order0].tolist()
    partners: list[dict[int, int]] = []
    for other in stamps[1:]:
        s = np.asarray(other, np.int64)
        order = np.argsort(s, kind="stable")
        sorted_s = s[order].tolist()
        mapping: dict[int, int] = {}
        if sorted_s:
            for i in range(ref.size):
                j = _nearest(sorted_s, order, int(ref[i]))
                if abs(int(s[j]) - int(ref[i])) <= max_skew_ns and _nearest(sorted_ref, order0, int(s[j])) == i:
                    mapping[i] = j
        partners.append(mapping)
    return [(int(i), *(p[int(i)] for p in partners)) for i in order0 if all(int(i) in p for p in partners)]


@dataclass
class BagIndex:
    """What a bag holds for the chosen topics, and how their frames were matched.

    ``topics``: the image topics, one per stream (``streams[k]`` reads ``topics[k]``);
    ``msgtypes``: their message types; ``counts``: messages per topic; ``sets``: the matched
    frames, each a tuple of per-topic message indices (k-th message of that topic in log order);
    ``stamps_ns``: each set's stamp (the first topic's, nanoseconds); ``skews_ns``: each set's
    largest stamp difference; ``unmatched``: per topic, its messages in no set;
    ``stamp_source``: ``header`` or ``log`` (all header stamps zero).
    """

    path: Path
    topics: list[str]
    msgtypes: list[str]
    counts: dict[str, int]
    sets: list[tuple[int, ...]]
    stamps_ns: list[int]
    skews_ns: list[int]
    unmatched: dict[str, int]
    stamp_source: str
    max_skew_s: float
    streams: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Plain figures for a calibration's ``extra`` and the ``--json`` summary."""
        return {
            "file": str(self.path),
            "topics": dict(zip(self.streams, self.topics)),
            "messages": dict(self.counts),
            "matched": len(self.sets),
            "unmatched": dict(self.unmatched),
            "max_skew_s": self.max_skew_s,
            "largest_skew_s": max(self.skews_ns, default=0) / 1e9,
            "stamp_source": self.stamp_source,
        }


class BagReader:
    """A bag opened for its image topics: :meth:`open` indexes and matches the frames (header
    stamps only), :meth:`frame_sets` decodes them. ``topics`` None: the bag's one image topic."""

    def __init__(self, path: str | Path, topics: Sequence[str] | None = None, *,
                 max_skew_s: float = DEFAULT_MAX_SKEW_S, max_pixels: int = MAX_PIXELS) -> None:
        if not (np.isfinite(max_skew_s) and max_skew_s >= 0):
            raise BagError(f"the largest stamp skew must be a number of seconds >= 0, got {max_skew_s!r}")
        self.path = Path(path)
        self.wanted = [t for t in (topics or []) if t]
        self.max_skew_s = float(max_skew_s)
        self.max_pixels = int(max_pixels)
        self.index: BagIndex | None = None
        self._reader: Any = None
        self._connections: dict[str, Any] = {}

    def _fail(self, what: str, e: BaseException) -> BagError:
        detail = " ".join(str(e).split())[:160] or type(e).__name__
        return BagError(f"bag {self.path} {what} ({detail})")

    def open(self) -> BagIndex:
        """Open the bag, check the topics, match the frames; returns the :class:`BagIndex`."""
        # the two type stores rosbags imports by name are named here too, so that a bundle carries them
        import rosbags.typesys.stores.empty  # noqa: F401
        import rosbags.typesys.stores.ros2_humble  # noqa: F401
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        if not self.path.exists():
            raise BagError(f"bag {self.path} does not exist")
        ros2 = self.path.is_dir() or self.path.suffix.lower() != ".bag"
        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE) if ros2 else None)
            reader.open()
        except Exception as e:  # rosbags raises many kinds on a damaged or foreign file
            raise self._fail("cannot be read as a ROS 1 bag, ROS 2 db3 or MCAP file", e) from None
        self._reader = reader
        try:
            self.index = self._index(reader, ros2)
        except BagError:
            self.close()
            raise
        except Exception as e:
            self.close()
            raise self._fail("is damaged", e) from None
        return self.index

    def image_topics(self) -> dict[str, tuple[str, int]]:
        """The bag's image topics -> (message type, message count)."""
        topics = self._reader.topics
        return {t: (info.msgtype, info.msgcount) for t, info in sorted(topics.items()) if info.msgtype in IMAGE_TYPES}

    def _index(self, reader: Any, ros2: bool) -> BagIndex:
        images = self.image_topics()
        listing = ", ".join(f"{t} ({n} {m.rsplit('/', 1)[-1]})" for t, (m, n) in images.items()) or "none"
        if not images:
            raise BagError(f"bag {self.path} holds no Image or CompressedImage topic "
                           f"(topics: {', '.join(sorted(reader.topics)) or 'none'})")
        topics = self.wanted
        if not topics:
            if len(images) > 1:
                raise BagError(f"bag {self.path} has several image topics; choose them (left first): {listing}")
            topics = list(images)
        for t in topics:
            if t not in images:
                what = "is not an image topic" if t in reader.topics else "is not in the bag"
                raise BagError(f"bag {self.path}: topic {t!r} {what}; its image topics: {listing}")
        if len(set(topics)) != len(topics):
            raise BagError(f"bag {self.path}: a topic is given twice in {', '.join(topics)}")
        conns = [c for c in reader.connections if c.topic in topics]
        self._connections = {t: [c for c in conns if c.topic == t] for t in topics}
        header: dict[str, list[int]] = {t: [] for t in topics}
        logged: dict[str, list[int]] = {t: [] for t in topics}
        for conn, log_ns, raw in reader.messages(connections=conns):
            header[conn.topic].append(_header_stamp_ns(raw, ros2))
            logged[conn.topic].append(int(log_ns))
        source = "header"
        if any(all(s == 0 for s in header[t]) for t in topics):
            source = "log"
        stamps = [header[t] if source == "header" else logged[t] for t in topics]
        skew_ns = int(round(self.max_skew_s * 1e9))
        sets = match_stamps(stamps, skew_ns)
        used = [{s[k] for s in sets} for k in range(len(topics))]
        per_set = [[stamps[k][s[k]] for k in range(len(topics))] for s in sets]
        return BagIndex(
            path=self.path, topics=list(topics), msgtypes=[images[t][0] for t in topics],
            counts={t: len(header[t]) for t in topics}, sets=sets,
            stamps_ns=[p[0] for p in per_set], skews_ns=[max(p) - min(p) for p in per_set],
            unmatched={t: len(header[t]) - len(used[k]) for k, t in enumerate(topics)},
            stamp_source=source, max_skew_s=self.max_skew_s,
            streams=[f"cam{k}" for k in range(len(topics))],
        )

    def frame_sets(self, which: Sequence[int] | None = None) -> Iterator[tuple[int, list[np.ndarray]]]:
        """Decode the matched sets ``which`` (positions in ``index.sets``; all by default), in that
        order: yields ``(position, [image per topic])``. One pass over the bag; only the sets not
        yet complete are held in memory."""
        if self.index is None:
            raise BagError(f"bag {self.path} is not open; call open() first")
        index = self.index
        wanted = sorted(set(range(len(index.sets)) if which is None else (int(w) for w in which)))
        slot: dict[tuple[int, int], int] = {}  # (topic position, message index) -> set position
        for pos in wanted:
            for k, i in enumerate(index.sets[pos]):
                slot[(k, i)] = pos
        topic_pos = {t: k for k, t in enumerate(index.topics)}
        seen = dict.fromkeys(index.topics, 0)
        pending: dict[int, list[np.ndarray | None]] = {}
        cursor = 0
        conns = [c for cs in self._connections.values() for c in cs]
        try:
            for conn, _, raw in self._reader.messages(connections=conns):
                k = topic_pos[conn.topic]
                i = seen[conn.topic]
                seen[conn.topic] += 1
                pos = slot.get((k, i))
                if pos is None:
                    continue
                msg = self._reader.deserialize(raw, conn.msgtype)
                img = decode_image(msg, conn.msgtype, f"bag {self.path} {conn.topic} message {i}",
                                   max_pixels=self.max_pixels)
                pending.setdefault(pos, [None] * len(index.topics))[k] = img
                while cursor < len(wanted) and all(x is not None for x in pending.get(wanted[cursor], [None])):
                    yield wanted[cursor], pending.pop(wanted[cursor])  # type: ignore[misc]
                    cursor += 1
        except BagError:
            raise
        except Exception as e:
            raise self._fail("is damaged", e) from None

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None


# --- the replay:BAG camera ------------------------------------------------------------------


class BagCamera:
    """A Camera that plays the matched frame sets of a bag: one stream per topic (``cam0``, …),
    stamped with their header stamps (seconds); ``loop`` repeats, later rounds shifted by the span."""

    def __init__(self, path: str | Path, *, name: str | None = None, topics: Sequence[str] | None = None,
                 max_skew_s: float = DEFAULT_MAX_SKEW_S, loop: bool = False) -> None:
        self.path = Path(path)
        self.name = name or f"replay:{path}"
        self.topics = list(topics or [])
        self.max_skew_s = float(max_skew_s)
        self.loop = bool(loop)
        self._reader: BagReader | None = None
        self._iter: Iterator[tuple[int, list[np.ndarray]]] | None = None
        self._shapes: list[tuple[int, int, str]] = []
        self._round = 0
        self._count = 0
        self._lock = threading.Lock()

    @property
    def index(self) -> BagIndex:
        if self._reader is None or self._reader.index is None:
            raise CameraError(self.name, "camera is not open; call open() first")
        return self._reader.index

    def open(self) -> None:
        reader = BagReader(self.path, self.topics, max_skew_s=self.max_skew_s)
        try:
            index = reader.open()
        except BagError as e:
            raise CameraError(self.name, str(e)) from None
        if not index.sets:
            reader.close()
            raise CameraError(self.name, f"no frames of {', '.join(index.topics)} match within "
                              f"{self.max_skew_s} s; raise max_skew")
        self._reader = reader
        probe = reader.frame_sets([0])
        first = next(probe)[1]
        probe.close()
        self._shapes = [(img.shape[1], img.shape[0], _pixel_format(img)) for img in first]
        self._iter = reader.frame_sets()
        self._round = 0
        self._count = 0

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
        self._reader = None
        self._iter = None

    def info(self) -> CameraInfo:
        index = self.index
        streams = tuple(StreamInfo(s, w, h, fmt) for s, (w, h, fmt) in zip(index.streams, self._shapes))
        return CameraInfo(name=self.name, bus="file", serial=str(self.path), streams=streams,
                          driver="rigcal.drivers.bag")

    def set_controls(self, **controls: Any) -> dict[str, Any]:
        """Recorded frames cannot change: any control is refused by name."""
        if controls:
            raise CameraError(self.name, f"a replay has no controls; cannot set {sorted(controls)}")
        return {}

    def grab(self, timeout_s: float = 2.0) -> FrameSet:
        """The next matched set; CameraError at the end unless ``loop``."""
        index = self.index
        with self._lock:
            assert self._reader is not None and self._iter is not None
            try:
                pos, images = next(self._iter)
            except StopIteration:
                if not self.loop:
                    raise CameraError(self.name, f"end of replay after {len(index.sets)} frame sets") from None
                self._round += 1
                self._iter = self._reader.frame_sets()
                pos, images = next(self._iter)
            except BagError as e:
                raise CameraError(self.name, str(e)) from None
            seq = self._count
            self._count += 1
        length = (index.stamps_ns[-1] - index.stamps_ns[0]) / 1e9
        span = length + (length / (len(index.sets) - 1) if len(index.sets) > 1 else 1.0)
        t = index.stamps_ns[pos] / 1e9 + self._round * span
        frames = {s: Frame(img, float(t), seq) for s, img in zip(index.streams, images)}
        return FrameSet(frames=frames, skew_s=index.skews_ns[pos] / 1e9,
                        meta={"frame": str(pos), "topics": dict(zip(index.streams, index.topics)),
                              "messages": dict(zip(index.topics, index.sets[pos]))})


def _pixel_format(img: np.ndarray) -> str:
    if img.ndim == 3:
        return "BGR8" if img.dtype == np.uint8 else "BGR16"
    return "GRAY8" if img.dtype == np.uint8 else "GRAY16"


_OPTIONS = ("topics", "max_skew", "loop")


def open_replay(rest: str, **options: Any) -> Any:
    """``replay:BAG[?topics=/a,/b&max_skew=S&loop=1]`` -> a :class:`BagCamera`; any other
    ``replay:`` path -> the folder replay (``drivers/replay.open_replay_camera``)."""
    where, _, query = rest.partition("?")
    if not is_bag(where):
        from .replay import open_replay_camera

        return open_replay_camera(rest, **options)
    spec = f"replay:{rest}"
    raw: dict[str, Any] = {}
    for pair in filter(None, query.split("&")):
        key, sep, value = pair.partition("=")
        if not sep or key not in _OPTIONS:
            raise DeviceSpecError(f"{spec!r}: unknown option {pair!r}; a bag replay takes topics=/a,/b, "
                                  "max_skew=SECONDS and loop=0|1")
        raw[key] = value
    for key, value in options.items():
        if key not in _OPTIONS:
            raise DeviceSpecError(f"{spec!r}: unknown option {key!r}; a bag replay takes topics, max_skew and loop")
        raw[key] = value
    topics = raw.get("topics", [])
    if isinstance(topics, str):
        topics = [t for t in topics.split(",") if t]
    try:
        skew = float(raw.get("max_skew", DEFAULT_MAX_SKEW_S))
    except (TypeError, ValueError):
        raise DeviceSpecError(f"{spec!r}: max_skew={raw['max_skew']!r} is not a number of seconds") from None
    if not (np.isfinite(skew) and skew >= 0):
        raise DeviceSpecError(f"{spec!r}: max_skew must be a number of seconds >= 0")
    loop = raw.get("loop", False)
    if isinstance(loop, str):
        loop = loop.lower() in ("1", "true", "yes")
    return BagCamera(where, name=spec, topics=topics, max_skew_s=skew, loop=bool(loop))
