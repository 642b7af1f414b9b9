"""The one image reader: headers checked against a pixel budget, truncated files refused."""

from __future__ import annotations

import struct
import time
import zlib

import cv2
import numpy as np
import pytest

from rigcal.calib.errors import FileFormatError
from rigcal.calib.io.images import ImageReadError, check_image, read_image, read_image_or_none


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _png_claiming(width: int, height: int) -> bytes:
    """A small, valid-looking PNG whose IHDR claims ``width`` × ``height`` grey pixels."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 4096))
            + _chunk(b"IEND", b""))


@pytest.fixture
def picture():
    rng = np.random.default_rng(3)
    return rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".tif", ".pgm"])
def test_whole_images_read_as_stored(tmp_path, picture, ext):
    img = picture[..., 0] if ext == ".pgm" else picture
    path = tmp_path / f"a{ext}"
    assert cv2.imwrite(str(path), img)
    header = check_image(path)
    assert (header.width, header.height) == (64, 48)
    out = read_image(path)
    assert out.shape == img.shape and out.dtype == np.uint8
    if ext != ".jpg":
        assert np.array_equal(out, img)


def test_a_16_bit_png_keeps_its_depth(tmp_path):
    img = np.arange(12 * 10, dtype=np.uint16).reshape(12, 10) * 500
    assert cv2.imwrite(str(tmp_path / "d.png"), img)
    out = read_image(tmp_path / "d.png")
    assert out.dtype == np.uint16 and int(out[11, 9]) == 119 * 500


def test_a_png_claiming_100000_by_100000_is_refused_before_decoding(tmp_path):
    path = tmp_path / "bomb.png"
    path.write_bytes(_png_claiming(100_000, 100_000))
    t0 = time.perf_counter()
    with pytest.raises(ImageReadError) as e:
        read_image(path)
    assert time.perf_counter() - t0 < 0.5
    assert str(e.value) == (f"image {path}: its header gives 100000×100000 = 10000000000 pixels, "
                            "more than the 100000000 allowed")
    assert isinstance(e.value, FileFormatError)
    with pytest.raises(ImageReadError, match="more than the 1000 allowed"):
        read_image(path, max_pixels=1000)


def test_a_truncated_jpeg_is_refused_not_decoded_partially(tmp_path, picture):
    ok, buf = cv2.imencode(".jpg", picture)
    data = buf.tobytes()
    path = tmp_path / "cut.jpg"
    path.write_bytes(data[: len(data) * 2 // 3])
    # OpenCV decodes the first two thirds and fills the rest: the silent failure this guards against
    assert cv2.imread(str(path)) is not None
    with pytest.raises(ImageReadError, match=r"cut\.jpg: a truncated JPEG \(its end-of-image marker is missing\)"):
        read_image(path)
    assert read_image_or_none(path) is None


def test_a_truncated_png_and_an_empty_file_are_refused(tmp_path, picture):
    ok, buf = cv2.imencode(".png", picture)
    (tmp_path / "cut.png").write_bytes(buf.tobytes()[:-20])
    with pytest.raises(ImageReadError, match="a truncated PNG"):
        check_image(tmp_path / "cut.png")
    (tmp_path / "empty.png").write_bytes(b"")
    with pytest.raises(ImageReadError, match=r"empty\.png is empty \(0 bytes\)"):
        read_image(tmp_path / "empty.png")
    with pytest.raises(ImageReadError, match="does not exist"):
        read_image(tmp_path / "none.png")
    (tmp_path / "text.png").write_text("hello")
    with pytest.raises(ImageReadError, match="is not a PNG, JPEG, BMP, PGM/PPM or TIFF file"):
        read_image(tmp_path / "text.png")
