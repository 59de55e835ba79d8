"""Cameras stored as one encoded image (JPEG / PNG bytes) per frame, as RLDS Image features hold them.

`EncodedImages` is a FrameSource (rhinovla_data.sources.frames) over such a tuple of byte strings;
frames are decoded with OpenCV (BGR -> RGB) on demand, and a frame that does not decode, or whose
size differs from frame 0, raises FrameSourceError naming the camera and the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources.frames import FrameSourceError, Probe

cv2 = lazy_import("cv2")  # imported on first use: `--help` and `--list` stay fast


def decode_image(data: bytes, where: str) -> np.ndarray:
    """JPEG / PNG bytes -> (H, W, 3) uint8 RGB; raises FrameSourceError naming `where`."""
    buf = np.frombuffer(bytes(data), dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        head = bytes(data[:4]).hex() if len(data) else "empty"
        raise FrameSourceError(f"{where}: image fails to decode ({len(data)} bytes, starts 0x{head}; not a JPEG/PNG)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class EncodedImages:
    """A camera stored as one encoded image per step (RLDS Image features): a FrameSource."""

    path: str  # "<shard>#record<N>:<feature>", for messages
    images: tuple[bytes, ...]

    def _frame(self, i: int) -> np.ndarray:
        return decode_image(self.images[i], f"{self.path} frame {i}")

    def probe(self) -> Probe:
        if not self.images:
            raise FrameSourceError(f"{self.path}: no images")
        first = self._frame(0)
        return Probe(len(self.images), first.shape[0], first.shape[1], 3, "uint8")

    def frames(self):
        shape = None
        for i in range(len(self.images)):
            img = self._frame(i)
            if shape is None:
                shape = img.shape
            elif img.shape != shape:
                raise FrameSourceError(f"{self.path} frame {i}: size {img.shape[:2]} differs from frame 0 {shape[:2]}")
            yield img

    def is_blank(self) -> bool:
        """True when the first, middle and last frames are each one flat colour (a placeholder camera)."""
        n = len(self.images)
        for i in sorted({0, n // 2, n - 1}):
            img = self._frame(i)
            if int(img.max()) != int(img.min()):
                return False
        return True
