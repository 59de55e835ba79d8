"""Sources of camera frames for one episode: mp4 files (PyAV) and PNG sequences (OpenCV).

A source is probed first (cheap: container metadata / file listing) so frame-count and size
mismatches quarantine an episode before anything is written, then iterated frame by frame.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import av
import cv2
import numpy as np


class FrameSourceError(Exception):
    """A camera source cannot be read; the message names the file and what failed."""


@dataclass(frozen=True)
class Probe:
    n_frames: int
    height: int
    width: int
    channels: int
    dtype: str  # "uint8" (rgb) or "uint16" (depth, mm)


class FrameSource(Protocol):
    path: str

    def probe(self) -> Probe: ...

    def frames(self) -> Iterator[np.ndarray]:
        """Yields (H, W, C) arrays: uint8 RGB for colour, uint16 millimetres for depth."""
        ...


@dataclass(frozen=True)
class VideoFile:
    """An mp4 (or any container PyAV opens) holding one video stream."""

    path: str

    def probe(self) -> Probe:
        try:
            with av.open(self.path) as container:
                if not container.streams.video:
                    raise FrameSourceError(f"{self.path}: corrupt or unreadable video (no video stream)")
                stream = container.streams.video[0]
                n = stream.frames
                if not n:  # container without a frame count: count packets (no decoding)
                    n = sum(1 for p in container.demux(stream) if p.size)
                return Probe(int(n), stream.codec_context.height, stream.codec_context.width, 3, "uint8")
        except FrameSourceError:
            raise
        except FileNotFoundError as err:
            raise FrameSourceError(f"{self.path}: file not found") from err
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt or unreadable video ({err})") from err

    def frames(self) -> Iterator[np.ndarray]:
        try:
            with av.open(self.path) as container:
                stream = container.streams.video[0]
                stream.thread_type = "AUTO"
                for frame in container.decode(stream):
                    yield frame.to_ndarray(format="rgb24")
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt video, decoding failed ({err})") from err


@dataclass(frozen=True)
class PngSequence:
    """Numbered images `pattern.format(frame=i)` for i in range(n); 16-bit PNG = depth in mm."""

    directory: str
    pattern: str
    n: int

    @property
    def path(self) -> str:
        return str(Path(self.directory) / self.pattern)

    def _file(self, i: int) -> Path:
        return Path(self.directory) / self.pattern.format(frame=i)

    def _read(self, i: int) -> np.ndarray:
        img = cv2.imread(str(self._file(i)), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise FrameSourceError(f"{self._file(i)}: image missing or fails to decode")
        if img.ndim == 2:
            img = img[:, :, None]
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img

    def probe(self) -> Probe:
        present = 0
        while self._file(present).exists():
            present += 1
        if present == 0:
            raise FrameSourceError(f"{self.path}: no images (expected frame 0 at {self._file(0)})")
        first = self._read(0)
        return Probe(present, first.shape[0], first.shape[1], first.shape[2], str(first.dtype))

    def frames(self) -> Iterator[np.ndarray]:
        for i in range(self.n):
            yield self._read(i)
