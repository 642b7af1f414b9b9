"""OpenCV FileStorage XML: the same keys as the YAML files of :mod:`.opencv_yaml`, as ``.xml``.

Layout of ``cv2.FileStorage`` (``FILE_STORAGE_WRITE`` to a ``.xml`` name)::

    <?xml version="1.0"?>
    <opencv_storage>
    <image_width>640</image_width>
    <camera_name>"cam0"</camera_name>
    <camera_matrix type_id="opencv-matrix">
      <rows>3</rows>
      <cols>3</cols>
      <dt>d</dt>
      <data>
        fx 0. cx 0.
        fy cy 0. 0.
        1.</data></camera_matrix>
    </opencv_storage>

The content (which keys, for one camera, a pair or N cameras) is built once by
:func:`.opencv_yaml.opencv_entries`; this module only spells it. Numbers are Python's shortest
exact ``repr`` (OpenCV prints 17 significant digits), so ``cv2.FileStorage`` reads every value
back to the last bit. The reader turns an XML file into the mapping the YAML reader builds
(matrices as ``rows``/``cols``/``dt``/``data``), refusing document types and entities (no
OpenCV file has them) before the XML parser sees the text.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import FileFormatError
from .yamlsafe import MAX_DEPTH, MAX_YAML_BYTES, yaml_number

_NUMBER = re.compile(r"\A[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\Z")
_INTEGER = re.compile(r"\A[-+]?\d{1,20}\Z")
_KEY = re.compile(r"\A[A-Za-z_][A-Za-z0-9_\-]*\Z")


def xml_text(entries: Sequence[tuple[str, Any]]) -> str:
    """The FileStorage XML text of ``entries`` (key, int | float | quoted text | matrix)."""
    out = ['<?xml version="1.0"?>', "<opencv_storage>"]
    for key, v in entries:
        if not _KEY.match(key):
            raise FileFormatError(f"{key!r}: not a FileStorage XML key (letters, digits, _ and -)")
        if isinstance(v, np.ndarray):
            out += _matrix(key, v)
        elif isinstance(v, str):
            if re.search(r"[<>&]", v):
                raise FileFormatError(f"{key}: {v!r}: OpenCV XML text takes no < > &")
            out.append(f"<{key}>{v}</{key}>")
        elif isinstance(v, float):
            out.append(f"<{key}>{yaml_number(v)}</{key}>")
        else:
            out.append(f"<{key}>{int(v)}</{key}>")
    out.append("</opencv_storage>")
    return "\n".join(out) + "\n"


def _matrix(key: str, M: np.ndarray) -> list[str]:
    """OpenCV's XML layout of a double matrix, four numbers a line."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    if not np.all(np.isfinite(M)):
        raise FileFormatError(f"{key}: contains NaN or infinity; cannot be written")
    nums = [yaml_number(x) for x in M.ravel()]
    data = "\n    ".join(" ".join(nums[i : i + 4]) for i in range(0, len(nums), 4))
    return [
        f'<{key} type_id="opencv-matrix">',
        f"  <rows>{M.shape[0]}</rows>",
        f"  <cols>{M.shape[1]}</cols>",
        "  <dt>d</dt>",
        f"  <data>\n    {data}</data></{key}>",
    ]


def looks_like_opencv_xml(text: str) -> bool:
    """True for a FileStorage XML text (an XML document whose root is ``opencv_storage``)."""
    head = text.lstrip()[:512]
    return head.startswith("<") and "<opencv_storage" in head


def parse_opencv_xml(text: str, source: str) -> dict[str, Any]:
    """The top-level mapping of an OpenCV FileStorage XML text, shaped as the YAML reader's.

    Scalars become int, float or text (quotes removed); matrices mappings of ``rows``, ``cols``,
    ``dt`` and ``data`` (a list of number texts, which the YAML reader's number rules read).
    """
    if len(text) > MAX_YAML_BYTES:
        raise FileFormatError(f"{source}: larger than {MAX_YAML_BYTES} bytes; not an OpenCV calibration file")
    if re.search(r"<!(?:DOCTYPE|ENTITY)", text, re.IGNORECASE):
        raise FileFormatError(f"{source}: XML document types and entities are not read (OpenCV files have none)")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise FileFormatError(f"{source}: not well-formed XML ({e})") from None
    if root.tag != "opencv_storage":
        raise FileFormatError(f"{source}: root element <{root.tag}>: an OpenCV file's is <opencv_storage>")
    return _mapping(root, source, 0)


def _mapping(node: ET.Element, source: str, depth: int) -> dict[str, Any]:
    if depth > MAX_DEPTH:
        raise FileFormatError(f"{source}: nested more than {MAX_DEPTH} levels deep")
    out: dict[str, Any] = {}
    for child in node:
        if child.tag in out:
            raise FileFormatError(f"{source}: <{child.tag}> given twice")
        out[child.tag] = _value(child, source, depth + 1)
    return out


def _value(node: ET.Element, source: str, depth: int) -> Any:
    if node.get("type_id") == "opencv-matrix":
        m = _mapping(node, source, depth)
        if "data" in m and not isinstance(m["data"], list):
            m["data"] = str(m["data"]).split()
        return m
    if len(node):
        return _mapping(node, source, depth)
    s = (node.text or "").strip()
    if len(s) >= 2 and s[0] == s[-1] == '"':
        return s[1:-1]
    if _INTEGER.match(s):
        return int(s)
    if _NUMBER.match(s):
        return float(s)
    parts = s.split()
    if len(parts) > 1 and all(_NUMBER.match(p) for p in parts):
        return parts
    return s


__all__ = ["looks_like_opencv_xml", "parse_opencv_xml", "xml_text"]
