"""Cameras stored as one encoded image (JPEG / PNG bytes) per frame, as RLDS Image features hold them.

`EncodedImages` is a FrameSource (rhinovla_data.sources.frames) over such a tuple of byte strings;
frames are decoded with OpenCV (BGR -> RGB) on demand, after their header is checked
(rhinovla_data.sources.image_header: a declared size over the cap, other than the dataset's, or
other than frame 0's is refused undecoded); a frame that does not decode raises FrameSourceError
naming the camera and the frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources import image_header
from rhinovla_data.sources.frames import FrameSourceError, Probe

cv2 = lazy_import("cv2")  # imported on first use: `--help` and `--list` stay fast


def decode_image(data: bytes, where: str, expect: tuple[int, int] | None = None, expected_by: str = "the dataset declares") -> np.ndarray:
    """JPEG / PNG bytes -> (H, W, 3) uint8 RGB; the header is checked first (image_header: a size over
    the cap, or other than `expect`, is refused undecoded); raises FrameSourceError naming `where`."""
    img, _ = image_header.decode(bytes(data), where, cv2.IMREAD_COLOR, expect=expect, expected_by=expected_by)
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


@dataclass(frozen=True)
class EncodedImages:
    """A camera stored as one encoded image per step (RLDS Image features): a FrameSource.

    `expect` is the (height, width) the dataset declares for the camera (an RLDS features.json
    image shape); without it frame 0's header sets the size the others must have.
    """

    path: str  # "<shard>#record<N>:<feature>", for messages
    images: tuple[bytes, ...]
    expect: tuple[int, int] | None = None

    def _frame(self, i: int, first: tuple[int, int] | None = None) -> np.ndarray:
        """Frame i, its header held to the declared size, else to frame 0's (`first`)."""
        if self.expect is not None:
            return decode_image(self.images[i], f"{self.path} frame {i}", self.expect)
        return decode_image(self.images[i], f"{self.path} frame {i}", first, "frame 0 of the stream is")

    def probe(self) -> Probe:
        if not self.images:
            raise FrameSourceError(f"{self.path}: no images")
        first = self._frame(0)
        return Probe(len(self.images), first.shape[0], first.shape[1], 3, "uint8")

    def frames(self):
        size = None
        for i in range(len(self.images)):
            img = self._frame(i, size)
            size = size or img.shape[:2]
            yield img

    def is_blank(self) -> bool:
        """True when the first, middle and last frames are each one flat colour (a placeholder camera)."""
        n = len(self.images)
        for i in sorted({0, n // 2, n - 1}):
            img = self._frame(i)
            if int(img.max()) != int(img.min()):
                return False
        return True
