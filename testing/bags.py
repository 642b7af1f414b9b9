"""Small ROS bags for the tests: every kind rosbags writes (ROS 1 ``.bag``, ROS 2 ``.db3`` and
``.mcap``), with Image and CompressedImage messages built from numpy images."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

T0 = 1_700_000_000_000_000_000


def _writer(path: Path, kind: str):
    if kind == "ros1":
        return Writer1(path)
    return Writer2(path, version=9, storage_plugin=StoragePlugin.SQLITE3 if kind == "db3" else StoragePlugin.MCAP)


def write_messages(path: Path, kind: str, messages: list[tuple[str, str, int, dict]], *,
                   log_delay_ns: int = 1_000_000) -> Path:
    """A bag of ``kind`` with ``(topic, msgtype, stamp_ns, fields)`` messages, logged in that order
    ``log_delay_ns`` after their stamps; returns the path to open (the storage file for db3 and mcap)."""
    ts = get_typestore(Stores.ROS1_NOETIC if kind == "ros1" else Stores.ROS2_HUMBLE)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    with _writer(path, kind) as w:
        conns: dict[str, object] = {}
        for topic, msgtype, stamp, fields in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=ts)
            t = Time(sec=stamp // 10**9, nanosec=stamp % 10**9)
            header = Header(seq=0, stamp=t, frame_id="c") if kind == "ros1" else Header(stamp=t, frame_id="c")
            msg = ts.types[msgtype](header=header, **fields)
            raw = ts.serialize_ros1(msg, msgtype) if kind == "ros1" else ts.serialize_cdr(msg, msgtype)
            w.write(conns[topic], max(stamp, 0) + log_delay_ns, raw)
    return path if kind == "ros1" else next(p for p in path.iterdir() if p.suffix in (".db3", ".mcap"))


def raw(img: np.ndarray, encoding: str, *, bigendian: bool = False, pad: int = 0) -> dict:
    """Fields of a sensor_msgs/Image holding ``img`` (rows padded by ``pad`` bytes)."""
    h, w = img.shape[:2]
    data = img.astype(img.dtype.newbyteorder(">" if bigendian else "<")).tobytes() if img.dtype.itemsize > 1 \
        else img.tobytes()
    row = len(data) // h
    rows = np.frombuffer(data, np.uint8).reshape(h, row)
    padded = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1).reshape(-1)
    return {"height": h, "width": w, "encoding": encoding, "is_bigendian": int(bigendian), "step": row + pad,
            "data": padded}


def compressed(img: np.ndarray, ext: str, fmt: str) -> dict:
    return {"format": fmt, "data": np.frombuffer(cv2.imencode(ext, img)[1].tobytes(), np.uint8)}


IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
