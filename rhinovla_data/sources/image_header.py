"""Encoded images (PNG / JPEG) checked from their header before anything is decoded.

A compressed image declares its size in a few header bytes, and a decoder allocates what it
declares: a 30 KB PNG can declare 30000 x 30000 pixels (2.7 GB as RGB) and a decoder honours it
(OpenCV's own limit is 2**30 pixels). Every reader of encoded frames (ROS CompressedImage,
RLDS / TFRecord image features, image files on disk such as AgiBot depth PNGs) reads the header
with `read_header`, then `check` refuses, before decoding:

- a buffer that is not a PNG or a baseline / progressive JPEG (no size can be known);
- more than `MAX_IMAGE_PIXELS` pixels (64 Mpx: an 8K frame is 33 Mpx);
- a size other than the one the dataset declares for it (`expect`, e.g. an RLDS features.json
  image shape, or the first frame of the same stream), and a bit depth other than `bits`
  (depth in millimetres is 16-bit: an 8-bit PNG holds no millimetres).

`decode(buf, where, ...)` is check + cv2.imdecode. Errors are FrameSourceError naming `where`
(and `what`: "image", "compressed image ('png', 812 bytes)").
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources.frame_error import FrameSourceError

cv2 = lazy_import("cv2")

MAX_IMAGE_PIXELS = 64 * 2**20
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # IHDR colour type -> channels once decoded (palette -> RGB)
# JPEG start-of-frame markers (ITU T.81 B.1.1.3): C0-C3, C5-C7, C9-CB, CD-CF; C4 (DHT), C8 (JPG), CC (DAC) are not
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_STANDALONE = {0x01, 0xD8, *range(0xD0, 0xD8)}  # markers without a length field


@dataclass(frozen=True)
class ImageHeader:
    """What an encoded image declares: format, (height, width), channels, bits per channel."""

    format: str  # "png" | "jpeg"
    height: int
    width: int
    channels: int
    bits: int

    @property
    def pixels(self) -> int:
        return self.height * self.width

    def describe(self) -> str:
        return f"{self.height}x{self.width} {self.bits}-bit {self.format.upper()}"


def read_header(buf: bytes | memoryview | np.ndarray) -> ImageHeader | None:
    """The header of a PNG or JPEG buffer, or None when it is neither (or too short to say)."""
    b = _bytes(buf)
    if b.startswith(PNG_MAGIC):
        if len(b) < 33 or b[12:16] != b"IHDR":
            return None
        width, height, bits, colour = struct.unpack(">IIBB", b[16:26])
        return ImageHeader("png", height, width, _PNG_CHANNELS.get(colour, 0), bits)
    if b.startswith(b"\xff\xd8"):
        return _jpeg_header(b)
    return None


def _jpeg_header(b: bytes) -> ImageHeader | None:
    """Walk the JPEG marker segments to the first start-of-frame (APPn segments may be long: EXIF)."""
    i = 2
    while i + 4 <= len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _STANDALONE:
            i += 2
            continue
        (length,) = struct.unpack(">H", b[i + 2 : i + 4])
        if marker in _SOF:
            if i + 10 > len(b):
                return None
            bits, height, width, comps = struct.unpack(">BHHB", b[i + 4 : i + 10])
            return ImageHeader("jpeg", height, width, comps, bits)
        if marker == 0xDA or length < 2:  # scan data before any frame header: not a valid JPEG
            return None
        i += 2 + length
    return None


def check(
    buf: bytes | memoryview | np.ndarray,
    where: str,
    *,
    what: str = "image",
    expect: tuple[int, int] | None = None,
    expected_by: str = "the dataset declares",
    bits: int | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
) -> ImageHeader:
    """The header of `buf`, or FrameSourceError ("<where>: <what> ...") when it is unknown, over
    the cap, or not what is expected."""
    b = _bytes(buf)
    h = read_header(b)
    if h is None:
        if b.startswith((PNG_MAGIC, b"\xff\xd8")):
            fmt = "PNG" if b.startswith(PNG_MAGIC) else "JPEG"
            raise FrameSourceError(f"{where}: {what} fails to decode: a {fmt} whose header is cut short or damaged ({len(b)} bytes)")
        head = b[:4].hex() if b else "empty"
        raise FrameSourceError(f"{where}: {what} fails to decode: not a PNG or JPEG ({len(b)} bytes, starts 0x{head})")
    if h.height <= 0 or h.width <= 0:
        raise FrameSourceError(f"{where}: {what}: the {h.format.upper()} header declares {h.height}x{h.width} pixels (rule: a frame has pixels)")
    if h.pixels > max_pixels:
        raise FrameSourceError(
            f"{where}: {what}: the {h.format.upper()} header declares {h.height}x{h.width} = {h.pixels / 1e6:.0f} Mpx in {len(b)} bytes, "
            f"more than the {max_pixels / 1e6:.0f} Mpx a frame may have (rule: declared image sizes are checked before decoding; "
            "a decompression bomb is not decoded)"
        )
    if expect is not None and (h.height, h.width) != tuple(expect):
        raise FrameSourceError(
            f"{where}: {what}: the {h.format.upper()} header declares {h.height}x{h.width}, {expected_by} {expect[0]}x{expect[1]} "
            "(rule: frames have the declared size; checked before decoding)"
        )
    if bits is not None and h.bits != bits:
        raise FrameSourceError(
            f"{where}: {what}: a {h.describe()}, a {bits}-bit image is needed"
            + (" (rule: depth in millimetres is 16-bit; an 8-bit image holds no millimetres)" if bits == 16 else "")
        )
    return h


def _bytes(buf: bytes | memoryview | np.ndarray) -> bytes:
    if isinstance(buf, bytes):
        return buf
    if isinstance(buf, np.ndarray):
        return np.ascontiguousarray(buf).reshape(-1).view(np.uint8).tobytes()
    return bytes(memoryview(buf).cast("B"))


def decode(
    buf: bytes | memoryview | np.ndarray,
    where: str,
    flags: int | None = None,
    *,
    what: str = "image",
    expect: tuple[int, int] | None = None,
    expected_by: str = "the dataset declares",
    bits: int | None = None,
    max_pixels: int = MAX_IMAGE_PIXELS,
) -> tuple[np.ndarray, ImageHeader]:
    """`check`, then cv2.imdecode with `flags` (default IMREAD_UNCHANGED) -> (image, its header);
    FrameSourceError when either fails."""
    b = _bytes(buf)
    h = check(b, where, what=what, expect=expect, expected_by=expected_by, bits=bits, max_pixels=max_pixels)
    img = cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED if flags is None else flags)
    if img is None:
        raise FrameSourceError(f"{where}: {what} fails to decode (cv2.imdecode): a damaged {h.format.upper()} ({len(b)} bytes, starts 0x{b[:4].hex()})")
    return img, h
