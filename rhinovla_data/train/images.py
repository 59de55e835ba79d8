"""Image preparation shared by training samples and inference: square resize per modality."""

from __future__ import annotations

import cv2
import numpy as np


def resize(img: np.ndarray, size: int, depth: bool) -> np.ndarray:
    """(H, W, C) -> (size, size, C) with cv2: nearest for depth (no invented depths), area/linear for rgb."""
    if img.shape[0] == size and img.shape[1] == size:
        out = img
    else:
        interp = cv2.INTER_NEAREST if depth else (cv2.INTER_AREA if img.shape[0] > size else cv2.INTER_LINEAR)
        out = cv2.resize(img, (size, size), interpolation=interp)
    return out.reshape(size, size, -1)
