"""One image reader for the whole product: the header first, then a budgeted decode.

:func:`image_header` reads the width and height from the file's header (PNG ``IHDR``; JPEG
``SOF`` markers; BMP, PGM/PPM and TIFF headers) without decoding; :func:`check_image` adds the
completeness check (a PNG ends with its ``IEND`` chunk, a JPEG with its ``EOI`` marker), and
:func:`read_image` decodes only an image that passed both and is within the pixel budget. So a
PNG header claiming 100000×100000 pixels is refused before a 10-gigabyte buffer is asked for,
and a truncated JPEG is refused instead of being decoded partially (OpenCV fills the missing
rows with grey and returns it as if whole).
"""

from __future__ import annotations

import os
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import FileFormatError

#: Largest image decoded, in pixels (width × height): 100 megapixels, 4× the largest bench camera.
MAX_PIXELS = 100_000_000
#: Largest image file read, in bytes.
MAX_IMAGE_BYTES = 1024 * 1024 * 1024

#: how much of a file's start :func:`check_image` reads: headers, EXIF and a JPEG thumbnail fit
_HEAD_BYTES = 256 * 1024
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_END = b"IEND\xaeB`\x82"
#: JPEG start-of-frame markers (C0-CF except DHT C4, JPG C8 and DAC CC): height and width follow
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


class ImageReadError(FileFormatError):
    """An image file is missing, truncated, not an image, or larger than the pixel budget."""


@dataclass(frozen=True)
class ImageHeader:
    """What a file's header says: ``format`` (png, jpeg, bmp, pnm, tiff), ``width``, ``height`` (pixels)."""

    format: str
    width: int
    height: int

    @property
    def pixels(self) -> int:
        return self.width * self.height


def _read_error(path: Path, e: OSError) -> ImageReadError:
    """The one-line error for an image file that cannot be opened or read."""
    if isinstance(e, FileNotFoundError):
        return ImageReadError(f"image {path} does not exist")
    if isinstance(e, IsADirectoryError):
        return ImageReadError(f"image {path} is a folder, not an image file")
    return ImageReadError(f"image {path} cannot be read ({e.strerror or e})")


def _read_bytes(path: Path) -> bytes:
    try:
        size = path.stat().st_size
        if size > MAX_IMAGE_BYTES:
            raise ImageReadError(f"image {path}: {size} bytes is larger than the {MAX_IMAGE_BYTES} allowed")
        return path.read_bytes()
    except OSError as e:
        raise _read_error(path, e) from None


def header_of(data: bytes, name: str | os.PathLike[str] = "<image>") -> ImageHeader:
    """The header of image bytes ``data``; ImageReadError naming ``name`` when there is none."""
    if not data:
        raise ImageReadError(f"image {name} is empty (0 bytes)")
    try:
        if data.startswith(_PNG_SIGNATURE):
            if data[12:16] != b"IHDR":
                raise ImageReadError(f"image {name}: a PNG without its IHDR header")
            w, h = struct.unpack(">II", data[16:24])
            return ImageHeader("png", w, h)
        if data.startswith(b"\xff\xd8"):
            return _jpeg_header(data, name)
        if data.startswith(b"BM"):
            w, h = struct.unpack("<ii", data[18:26])
            return ImageHeader("bmp", abs(w), abs(h))
        if data[:1] == b"P" and data[1:2] in b"123456" and len(data) > 2:
            return _pnm_header(data, name)
        if data[:4] in (b"II*\x00", b"MM\x00*"):
            return _tiff_header(data, name)
    except struct.error:
        raise ImageReadError(f"image {name} is truncated inside its header") from None
    raise ImageReadError(f"image {name} is not a PNG, JPEG, BMP, PGM/PPM or TIFF file")


def _jpeg_header(data: bytes, name: object) -> ImageHeader:
    i = 2
    while i + 4 <= len(data):
        if data[i] != 0xFF:
            raise ImageReadError(f"image {name}: a JPEG whose marker at byte {i} is damaged")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            h, w = struct.unpack(">HH", data[i + 5 : i + 9])
            return ImageHeader("jpeg", w, h)
        if marker == 0xDA or length < 2:
            break  # image data before any frame header
        i += 2 + length
    raise ImageReadError(f"image {name}: a JPEG without a frame header (truncated or damaged)")


def _pnm_header(data: bytes, name: object) -> ImageHeader:
    fields: list[bytes] = []
    for line in data[2:4096].split(b"\n"):
        fields.extend(line.split(b"#", 1)[0].split())
        if len(fields) >= 2:
            break
    try:
        w, h = int(fields[0]), int(fields[1])
    except (IndexError, ValueError):
        raise ImageReadError(f"image {name}: a PGM/PPM without its width and height") from None
    return ImageHeader("pnm", w, h)


def _tiff_header(data: bytes, name: object) -> ImageHeader:
    e = "<" if data[:2] == b"II" else ">"
    (ifd,) = struct.unpack(e + "I", data[4:8])
    (n,) = struct.unpack(e + "H", data[ifd : ifd + 2])
    size: dict[int, int] = {}
    for k in range(min(n, 4096)):
        entry = data[ifd + 2 + 12 * k : ifd + 14 + 12 * k]
        tag, typ = struct.unpack(e + "HH", entry[:4])
        if tag in (256, 257):  # ImageWidth, ImageLength: SHORT (3) or LONG (4)
            size[tag] = struct.unpack(e + ("H" if typ == 3 else "I"), entry[8:10] if typ == 3 else entry[8:12])[0]
    if 256 not in size or 257 not in size:
        raise ImageReadError(f"image {name}: a TIFF without its width and height")
    return ImageHeader("tiff", size[256], size[257])


def _check_whole(data: bytes, header: ImageHeader, name: object) -> None:
    if header.format == "png" and not data.rstrip(b"\x00").endswith(_PNG_END):
        raise ImageReadError(f"image {name}: a truncated PNG (its IEND chunk is missing); capture it again")
    if header.format == "jpeg" and not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        raise ImageReadError(f"image {name}: a truncated JPEG (its end-of-image marker is missing); "
                             "capture it again")


def _check_budget(header: ImageHeader, name: object, max_pixels: int) -> None:
    if header.width <= 0 or header.height <= 0:
        raise ImageReadError(f"image {name}: its header gives {header.width}×{header.height} pixels")
    if header.pixels > max_pixels:
        raise ImageReadError(f"image {name}: its header gives {header.width}×{header.height} = {header.pixels} "
                             f"pixels, more than the {max_pixels} allowed")


def check_image(path: str | os.PathLike[str], *, max_pixels: int = MAX_PIXELS) -> ImageHeader:
    """The header of the image file ``path`` after checking, without decoding, that the file is
    there, not empty, whole (PNG IEND, JPEG EOI) and within ``max_pixels``; ImageReadError otherwise."""
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            head = fh.read(_HEAD_BYTES)
            if size > _HEAD_BYTES:
                fh.seek(size - 64)
                tail = fh.read()
            else:
                tail = head
    except OSError as e:
        raise _read_error(p, e) from None
    header = header_of(head, p)
    _check_budget(header, p, max_pixels)
    _check_whole(tail, header, p)
    return header


def decode_image_bytes(data: bytes, name: str | os.PathLike[str] = "<image>", *,
                       max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Decode an encoded image held in memory (a file's bytes, a message's payload) as stored:
    (H, W) or (H, W, 3|4) BGR(A), uint8 or uint16. The header is checked first (size within
    ``max_pixels``), then completeness (PNG IEND, JPEG EOI), then the decode; ImageReadError names
    ``name`` when any of them fails."""
    import cv2

    header = header_of(data, name)
    _check_budget(header, name, max_pixels)
    _check_whole(data, header, name)
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as e:
        raise ImageReadError(f"image {name} cannot be decoded ({' '.join(str(e).split())[-120:]})") from None
    if img is None:
        raise ImageReadError(f"image {name} cannot be decoded (a damaged {header.format.upper()} file)")
    if img.shape[0] != header.height or img.shape[1] != header.width:
        raise ImageReadError(f"image {name}: decoded as {img.shape[1]}×{img.shape[0]} where its header "
                             f"gives {header.width}×{header.height}")
    return img


def read_image(path: str | os.PathLike[str], *, max_pixels: int = MAX_PIXELS) -> np.ndarray:
    """Decode the image file ``path`` as stored: (H, W) or (H, W, 3|4) BGR(A), uint8 or uint16.

    The header is checked first (see :func:`check_image`); ImageReadError names the file when the
    image is missing, truncated, not decodable, or over ``max_pixels``.
    """
    p = Path(path)
    return decode_image_bytes(_read_bytes(p), p, max_pixels=max_pixels)


def read_image_or_none(path: str | os.PathLike[str], *, max_pixels: int = MAX_PIXELS) -> np.ndarray | None:
    """:func:`read_image`, or None where it would refuse (for readers that skip a bad frame)."""
    try:
        return read_image(path, max_pixels=max_pixels)
    except ImageReadError:
        return None


__all__ = ["MAX_PIXELS", "ImageHeader", "ImageReadError", "check_image", "decode_image_bytes", "header_of",
           "read_image", "read_image_or_none"]
