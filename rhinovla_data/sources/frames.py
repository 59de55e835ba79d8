"""Sources of camera frames for one episode: mp4 files (PyAV) and PNG sequences (OpenCV).

A source is probed first (cheap: container metadata / file listing) so frame-count and size
mismatches quarantine an episode before anything is written, then iterated frame by frame.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

import numpy as np

from rhinovla_data.contract.inputs import InputError, require_regular
from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.sources import image_header
from rhinovla_data.sources.frame_error import FrameSourceError
from rhinovla_data.sources.stream_facts import stream_facts

__all__ = ["FrameSourceError", "FrameSource", "Probe", "VideoFile", "PngSequence", "Resized", "FrameRange", "Checked", "decoded_ahead", "settled"]

av = lazy_import("av")  # imported on first use: `--help` stays fast
cv2 = lazy_import("cv2")

T = TypeVar("T")
# Image files are decoded this many at a time, ahead of the consumer: OpenCV's imread releases the
# GIL, so a 16-bit depth PNG sequence decodes on every core while the encoder threads work.
DECODE_THREADS = max(1, min(4, os.cpu_count() or 1))


def regular(path: str | Path, what: str) -> None:
    """FrameSourceError unless `path` is a regular file (a FIFO would block PyAV or OpenCV forever)."""
    try:
        require_regular(path, what)
    except InputError as err:
        raise FrameSourceError(str(err)) from None


@dataclass(frozen=True)
class Probe:
    n_frames: int
    height: int
    width: int
    channels: int
    dtype: str  # "uint8" (rgb) or "uint16" (depth, mm)
    fps: float | None = None  # the stream's frame rate where the container states one (None: untimed frames)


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
            regular(self.path, "video file")
            facts = stream_facts(self.path)  # read once per file (the copy plan asks again)
            return Probe(facts.frames, facts.height, facts.width, 3, "uint8", float(facts.rate) if facts.rate else None)
        except FrameSourceError:
            raise
        except FileNotFoundError as err:
            raise FrameSourceError(f"{self.path}: file not found") from err
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt or unreadable video ({err})") from err

    def frames(self) -> Iterator[np.ndarray]:
        try:
            regular(self.path, "video file")
            with av.open(self.path) as container:
                stream = container.streams.video[0]
                stream.thread_type = "AUTO"
                with settled(stream):
                    size = None
                    for i, frame in enumerate(container.decode(stream)):
                        if size is None:
                            size = (frame.height, frame.width)
                        elif (frame.height, frame.width) != size:
                            raise FrameSourceError(
                                f"{self.path}: frame {i} is {frame.height}x{frame.width}, the stream began at {size[0]}x{size[1]} "
                                "(rule: one frame size per video; a mid-file change is never rescaled silently)"
                            )
                        yield frame.to_ndarray(format="rgb24")
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt video, decoding failed ({err})") from err


@contextlib.contextmanager
def settled(stream):
    """Drain a frame-threaded decoder when its consumer stops early (a cut, a segment's end).

    Freeing a codec context while its frame threads still decode ahead deadlocks when one of them
    logs through PyAV's log callback (it needs the GIL that the freeing thread holds). Sending the
    flush packet releases the GIL while the threads finish, so the context is idle when freed.
    """
    try:
        yield
    finally:
        with contextlib.suppress(av.error.FFmpegError, ValueError):
            for _ in stream.codec_context.decode(None):
                pass


@dataclass(frozen=True)
class PngSequence:
    """Numbered images `pattern.format(frame=i)` for i in range(n); 16-bit PNG = depth in mm.

    Each file's header is checked before it is decoded (rhinovla_data.sources.image_header): a
    declared size over the cap or other than frame 0's, or (`bits`, 16 for a depth view) another
    bit depth, is refused naming the file.
    """

    directory: str
    pattern: str
    n: int
    bits: int | None = None  # bits per channel every image must have (16: depth in millimetres)

    @property
    def path(self) -> str:
        return str(Path(self.directory) / self.pattern)

    def _file(self, i: int) -> Path:
        return Path(self.directory) / self.pattern.format(frame=i)

    def _bytes(self, i: int) -> bytes:
        f = self._file(i)
        regular(f, "image file")  # also a FIFO, a directory, a dangling link: named, never opened (a FIFO would block)
        try:
            return f.read_bytes()
        except OSError as err:
            raise FrameSourceError(f"{f}: image unreadable ({err.strerror})") from err

    def _read(self, i: int, expect: tuple[int, int] | None = None) -> np.ndarray:
        img, _ = image_header.decode(self._bytes(i), str(self._file(i)), bits=self.bits, expect=expect, expected_by="frame 0 of the sequence is")
        if img.ndim == 2:
            img = img[:, :, None]
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return img

    def probe(self) -> Probe:
        present = 0
        while os.path.lexists(self._file(present)):  # a FIFO or dangling link among the frames is named when read
            present += 1
        if present == 0:
            raise FrameSourceError(f"{self.path}: no images (expected frame 0 at {self._file(0)})")
        first = self._read(0)
        return Probe(present, first.shape[0], first.shape[1], first.shape[2], str(first.dtype))

    def frames(self) -> Iterator[np.ndarray]:
        """Frames in order, `DECODE_THREADS` files decoded in parallel ahead of the consumer."""
        head = image_header.check(self._bytes(0), str(self._file(0)), bits=self.bits) if self.n else None
        expect = (head.height, head.width) if head is not None else None
        return decoded_ahead(lambda i: self._read(i, expect), range(self.n), DECODE_THREADS)


def decoded_ahead(read: Callable[[int], T], items: Iterable[int], threads: int, ahead: int | None = None) -> Iterator[T]:
    """`read(i)` for each item, in order, computed by `threads` threads up to `ahead` items early.

    The same values and the same errors as `(read(i) for i in items)`: an item's exception is
    raised when that item is reached, after every earlier one was yielded. When the consumer
    stops early (a cut, a failed episode), the reads still queued are cancelled.
    """
    if threads <= 1:
        yield from (read(i) for i in items)
        return
    ahead = ahead or 2 * threads
    it = iter(items)
    with ThreadPoolExecutor(threads, thread_name_prefix="decode") as pool:
        pending = deque(pool.submit(read, i) for i in _take(it, ahead))
        try:
            while pending:
                value = pending.popleft().result()
                pending.extend(pool.submit(read, i) for i in _take(it, 1))
                yield value
        finally:
            for f in pending:
                f.cancel()


def _take(it: Iterator[int], n: int) -> list[int]:
    out = []
    for x in it:
        out.append(x)
        if len(out) == n:
            break
    return out


@dataclass(frozen=True)
class Resized:
    """Another source's frames resized to (height, width): area averaging when shrinking colour,
    bilinear when enlarging it, nearest neighbour for depth (never a depth value that was not measured)."""

    inner: FrameSource
    height: int
    width: int

    @property
    def path(self) -> str:
        return self.inner.path

    def probe(self) -> Probe:
        return dataclasses.replace(self.inner.probe(), height=self.height, width=self.width)

    def frames(self) -> Iterator[np.ndarray]:
        size = (self.width, self.height)
        for img in self.inner.frames():
            if img.shape[:2] == (self.height, self.width):
                yield img
                continue
            if img.dtype != np.uint8:
                how = cv2.INTER_NEAREST
            else:
                how = cv2.INTER_AREA if img.shape[0] > self.height else cv2.INTER_LINEAR
            out = cv2.resize(img, size, interpolation=how)
            yield out[:, :, None] if out.ndim == 2 else out


@dataclass(frozen=True)
class Checked:
    """Another source's frames held to its probe: every frame has the probed (H, W, C) and dtype.

    A frame of another size or type inside one episode (a depth PNG of another size, an 8-bit
    one among 16-bit ones) is refused naming the frame, never resized or re-typed silently; an
    episode whose frames all differ from the dataset's size is resized with a warning instead
    (rhinovla_data.write.writer, README "view rules").
    """

    inner: FrameSource
    expected: Probe

    @property
    def path(self) -> str:
        return self.inner.path

    def probe(self) -> Probe:
        return self.expected

    def frames(self) -> Iterator[np.ndarray]:
        p = self.expected
        want = (p.height, p.width, p.channels)
        for i, img in enumerate(self.inner.frames()):
            if img.shape != want or str(img.dtype) != p.dtype:
                raise FrameSourceError(
                    f"{self.path}: frame {i} is {'x'.join(map(str, img.shape))} {img.dtype}, the episode's frames are "
                    f"{'x'.join(map(str, want))} {p.dtype} (rule: one frame size and type per view and episode; never resized or "
                    "re-typed silently)"
                )
            yield img


@dataclass(frozen=True)
class FrameRange:
    """Frames [start, end) of another source (one task cut out of a long recording)."""

    inner: FrameSource
    start: int
    end: int

    @property
    def path(self) -> str:
        return f"{self.inner.path}[frames {self.start}:{self.end}]"

    def probe(self) -> Probe:
        p = self.inner.probe()
        return dataclasses.replace(p, n_frames=max(0, min(p.n_frames, self.end) - self.start))

    def frames(self) -> Iterator[np.ndarray]:
        for i, img in enumerate(self.inner.frames()):
            if i >= self.end:
                break
            if i >= self.start:
                yield img


@dataclass(frozen=True)
class FramePick:
    """Frames `rows[k]` of another source, in order (rows non-decreasing; a repeated row gives
    its frame again): an episode resampled onto a frame grid by nearest recorded row."""

    inner: FrameSource
    rows: tuple[int, ...]

    @property
    def path(self) -> str:
        return f"{self.inner.path}[{len(self.rows)} frames picked by row]"

    def probe(self) -> Probe:
        p = self.inner.probe()
        if self.rows and self.rows[-1] >= p.n_frames:
            raise FrameSourceError(f"{self.inner.path}: has {p.n_frames} frames, the resampled episode uses frame {self.rows[-1]}")
        return dataclasses.replace(p, n_frames=len(self.rows))

    def frames(self) -> Iterator[np.ndarray]:
        it = iter(self.inner.frames())
        at, img = -1, None
        for row in self.rows:
            while at < row:
                img = next(it, None)
                if img is None:
                    raise FrameSourceError(f"{self.inner.path}: ended at frame {at + 1}, the resampled episode uses frame {row}")
                at += 1
            yield img
