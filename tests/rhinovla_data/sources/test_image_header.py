"""Declared image sizes read from PNG / JPEG headers and checked before decoding (issue 29: image
decompression bombs in ROS CompressedImage, RLDS / TFRecord images and AgiBot depth PNGs)."""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest

from converters.fixtures.images import jpeg_declaring, png_declaring
from rhinovla_data.sources import image_header as ih
from rhinovla_data.sources.frames import FrameSourceError
from rhinovla_data.sources.images import EncodedImages
from rhinovla_data.sources.ros import decode_compressed

# (format, height, width, channels, dtype): sizes, channel counts and bit depths cv2 writes
ENCODED = [
    ("png", 37, 53, 3, np.uint8), ("png", 1, 1, 1, np.uint8), ("png", 480, 640, 1, np.uint16), ("png", 13, 7, 4, np.uint8),
    ("png", 64, 48, 3, np.uint16), ("jpeg", 37, 53, 3, np.uint8), ("jpeg", 200, 17, 1, np.uint8), ("jpeg", 9, 1025, 3, np.uint8),
]


def _encode(fmt: str, h: int, w: int, c: int, dtype) -> bytes:
    rng = np.random.default_rng(h * w + c)
    img = rng.integers(0, np.iinfo(dtype).max, (h, w, c) if c > 1 else (h, w), dtype=dtype)
    ok, buf = cv2.imencode(".png" if fmt == "png" else ".jpg", img)
    assert ok
    return buf.tobytes()


@pytest.mark.parametrize("fmt, h, w, c, dtype", ENCODED)
def test_the_header_declares_what_opencv_decodes(fmt, h, w, c, dtype):
    data = _encode(fmt, h, w, c, dtype)
    head = ih.read_header(data)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    assert (head.format, head.height, head.width) == (fmt, *img.shape[:2])
    assert head.channels == (img.shape[2] if img.ndim == 3 else 1)
    assert head.bits == np.dtype(img.dtype).itemsize * 8
    got, h2 = ih.decode(data, "x")
    assert got.shape == img.shape and h2 == head


BOMBS = [("png", 30000, 30000), ("png", 9000, 8000), ("png", 2**31 - 1, 3), ("jpeg", 30000, 30000), ("jpeg", 65535, 1100)]


@pytest.mark.parametrize("fmt, h, w", BOMBS)
def test_a_decompression_bomb_is_refused_before_decoding(fmt, h, w):
    data = png_declaring(h, w) if fmt == "png" else jpeg_declaring(h, w)
    assert len(data) < 1000
    tracemalloc.start()
    try:
        with pytest.raises(FrameSourceError) as err:
            ih.decode(data, "cam frame 3")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 1 << 20  # nothing of the declared size was allocated
    text = str(err.value)
    assert f"cam frame 3: image: the {fmt.upper()} header declares {h}x{w}" in text and "a decompression bomb is not decoded" in text


def test_the_declared_size_and_bit_depth_are_checked():
    data = _encode("png", 32, 40, 1, np.uint8)
    with pytest.raises(FrameSourceError, match="header declares 32x40, the dataset declares 64x64"):
        ih.check(data, "x", expect=(64, 64))
    with pytest.raises(FrameSourceError, match="a 32x40 8-bit PNG, a 16-bit image is needed .rule: depth in millimetres is 16-bit"):
        ih.check(data, "x", bits=16)
    assert ih.check(_encode("png", 32, 40, 1, np.uint16), "x", bits=16, expect=(32, 40)).bits == 16


@pytest.mark.parametrize("seed", range(6))
def test_cut_or_foreign_bytes_are_named_never_a_crash(seed):
    rng = np.random.default_rng(seed)
    good = _encode("png" if seed % 2 else "jpeg", 20, 30, 3, np.uint8)
    cut = good[: int(rng.integers(0, 40))]
    junk = rng.integers(0, 256, int(rng.integers(0, 64)), dtype=np.uint8).tobytes()
    for data in (cut, junk, b"", good[:2]):
        with pytest.raises(FrameSourceError, match="x: image fails to decode"):
            ih.decode(data, "x")


# -- the readers that use it ------------------------------------------------------------------


@pytest.mark.parametrize("fmt", ["png", "jpeg"])
def test_ros_compressed_images_check_the_header(fmt):
    bomb = png_declaring(30000, 30000) if fmt == "png" else jpeg_declaring(30000, 30000)
    with pytest.raises(FrameSourceError, match=rf"m 4: compressed image \('{fmt}', \d+ bytes\): the {fmt.upper()} header declares 30000x30000"):
        decode_compressed(fmt, np.frombuffer(bomb, np.uint8), "rgb", "m 4")
    depth8 = b"\0" * 12 + _encode("png", 24, 32, 1, np.uint8)
    with pytest.raises(FrameSourceError, match="a 24x32 8-bit PNG, a 16-bit image is needed"):
        decode_compressed("16UC1; compressedDepth png", np.frombuffer(depth8, np.uint8), "depth", "m 5")
    mm = np.full((24, 32), 812, np.uint16)
    ok = b"\0" * 12 + cv2.imencode(".png", mm)[1].tobytes()
    np.testing.assert_array_equal(decode_compressed("16UC1; compressedDepth png", np.frombuffer(ok, np.uint8), "depth", "m")[:, :, 0], mm)


def test_encoded_rlds_images_check_declared_and_first_sizes():
    frames = tuple(_encode("jpeg", 64, 64, 3, np.uint8) for _ in range(3))
    src = EncodedImages("shard#record0:steps/observation/image_0", frames + (jpeg_declaring(30000, 30000),), expect=(64, 64))
    with pytest.raises(FrameSourceError, match="frame 3: image: the JPEG header declares 30000x30000"):
        list(src.frames())
    odd = EncodedImages("s:cam", frames + (_encode("jpeg", 32, 64, 3, np.uint8),))
    with pytest.raises(FrameSourceError, match="s:cam frame 3: image: the JPEG header declares 32x64, frame 0 of the stream is 64x64"):
        list(odd.frames())
    declared = EncodedImages("s:cam", frames, expect=(48, 64))
    with pytest.raises(FrameSourceError, match="frame 0: image: the JPEG header declares 64x64, the dataset declares 48x64"):
        declared.probe()
