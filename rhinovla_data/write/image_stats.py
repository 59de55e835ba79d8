"""Image statistics of decoded video frames, as lerobot's streaming encoder computes them, cheaply.

lerobot's encoder thread takes every frame as (C, H, W) RGB uint8, keeps every f-th row and
column (`auto_downsample_height_width`: f = int(max(H, W) / 150) for frames of 300 px or more)
and accumulates per-channel statistics. For a stream-copied view we decode the frames
ourselves (encoding.CopiedStreamCheck); this module gives those statistics without paying for
what is thrown away:

- `DownsampledRGB`: the (3, H/f, W/f) pixels lerobot keeps, converted by the same swscale
  routine PyAV's `to_ndarray(format="rgb24")` uses, but only for the kept pixels of 4:2:0
  frames, a batch of frames in one call (the class docstring says how and why it is exact).
- `Uint8ChannelStats`: exact statistics from a 256-bin count per channel, counted by OpenCV's
  calcHist (SIMD, GIL released) over batches of frames, without copying them channel by channel.
"""

from __future__ import annotations

import av
import cv2
import numpy as np
from av.video.reformatter import VideoReformatter

from rhinovla_data.write.lerobot_format import DEFAULT_QUANTILES, auto_downsample_height_width

SUBSAMPLED_420 = frozenset({"yuv420p", "yuvj420p"})


class Uint8ChannelStats:
    """Exact per-channel statistics of uint8 images, in the format of lerobot's RunningQuantileStats.

    A 256-bin count per channel holds the whole distribution, so min, max, mean, std and the
    quantiles (lerobot's rule: the first value whose cumulative count reaches q x count) are
    exact, at a fraction of the cost of lerobot's 5000-bin running histograms, whose quantiles
    approximate the same values. `count` is the number of pixels, as lerobot counts them.
    """

    def __init__(self, quantiles=DEFAULT_QUANTILES):
        self.quantiles = tuple(quantiles)
        self.hist: np.ndarray | None = None

    def update(self, image: np.ndarray, channels: int = 3) -> None:
        """Add the pixels of an (H, W, K) uint8 image (rows may be strided): channels 0 .. channels-1.

        Several frames can come stacked along H; K may exceed `channels` (DownsampledRGB hands
        pairs of pixels as 6-channel rows, of which the first 3 channels are the kept pixel)."""
        if self.hist is None:
            self.hist = np.zeros((channels, 256), np.int64)
        rows = max(1, (1 << 24) // max(1, image.shape[1]))  # float32 counts stay exact below 2^24 per call
        for start in range(0, image.shape[0], rows):
            part = image[start : start + rows]
            for c in range(channels):
                self.hist[c] += cv2.calcHist([part], [c], None, [256], [0, 256]).reshape(256).astype(np.int64)

    def get_statistics(self) -> dict[str, np.ndarray]:
        if self.hist is None:
            raise ValueError("no image seen")
        values = np.arange(256, dtype=np.float64)
        n = self.hist.sum(axis=1)
        mean = self.hist @ values / n
        var = self.hist @ (values**2) / n - mean**2
        cum = np.cumsum(self.hist, axis=1)
        nonzero = self.hist > 0
        stats = {
            "min": np.argmax(nonzero, axis=1).astype(np.float64),
            "max": (255 - np.argmax(nonzero[:, ::-1], axis=1)).astype(np.float64),
            "mean": mean,
            "std": np.sqrt(np.maximum(var, 0.0)),
            "count": np.array([int(n[0])]),
        }
        for q in self.quantiles:
            stats[f"q{int(q * 100):02d}"] = np.array([np.searchsorted(cum[c], q * n[c]) for c in range(len(n))], dtype=np.float64)
        return stats


class DownsampledRGB:
    """Decoded frames -> the pixels lerobot's streaming statistics keep, handed on a batch at a time.

    For each frame lerobot keeps `auto_downsample_height_width(frame.to_ndarray(format="rgb24")
    .transpose(2, 0, 1))`: every f-th row and column, h x w pixels. `add(frame)` gathers them;
    every `batch` frames (and at `flush()`) `consume(image)` gets them as one (N*h, w, K) uint8
    image, frames stacked along the rows, R, G, B in channels 0-2 (K is 3 or 6). The image is a
    view of a buffer that the next batch overwrites. One instance per stream.

    Only the kept pixels are converted. For a 4:2:0 frame, kept pixel (f*i, f*k) is made of
    Y[f*i, f*k], U and V[f*i // 2, f*k // 2] (swscale's unscaled YUV -> RGB takes the chroma
    sample of the 2x2 block, no interpolation). So the kept pixels of a whole batch are written
    into one 4:2:2 frame, 2w wide and N*h tall: luma column 2k is Y[f*i, f*k] (2k+1: its right
    neighbour, unused), chroma column k is U, V[f*i // 2, f*k // 2]; the even pixels of its rgb24
    conversion are the kept pixels (read as 6-channel pixel pairs, no copy). One swscale call
    per batch converts 2w*N*h pixels instead of N*H*W. The first frame of each frame kind (size,
    pixel format, colour range and space) is also converted in full and compared; on any
    difference that kind falls back to the full conversion of every frame.
    """

    def __init__(self, consume, batch: int = 32):
        self.consume, self.batch = consume, batch
        self._reformatter = VideoReformatter()
        self._kind: tuple | None = None  # (width, height, pixel format, colour range, colour space)
        self._exact = False  # whether the kept-pixel conversion is taken for this kind
        self._step, self._h, self._w = 1, 0, 0  # lerobot's step and downsampled frame size
        self._held = 0  # frames gathered in the current batch
        self._buffer: np.ndarray | None = None  # (batch*h, w, 3): the full conversion's batch
        self._frame: av.VideoFrame | None = None  # the kept-pixel path's 4:2:2 batch frame
        self._planes: list[np.ndarray] = []  # its planes: Y as (batch*h, w) little-endian pairs, U, V (batch*h, w)
        self._slots: list[list[np.ndarray]] = []  # per plane, the rows of each frame of the batch
        self._units: list[tuple[int, int]] = []  # per plane of the kind: (item read through, 0 if none; step)

    def add(self, frame: av.VideoFrame) -> None:
        kind = (frame.width, frame.height, frame.format.name, frame.color_range, frame.colorspace)
        if kind != self._kind:
            self.flush()
            self._start(kind, frame)
        rows = slice(self._held * self._h, (self._held + 1) * self._h)
        if self._exact:
            self._put_kept(frame, rows)
        else:
            self._buffer[rows] = frame.to_ndarray(format="rgb24")[:: self._step, :: self._step]
        self._held += 1
        if self._held == self.batch:
            self.flush()

    def flush(self) -> None:
        """Hand on the frames gathered so far."""
        if not self._held:
            return
        n, self._held = self._held, 0
        self.consume(self._convert_kept(n) if self._exact else self._buffer[: n * self._h])

    @staticmethod
    def full(frame: av.VideoFrame) -> np.ndarray:
        """lerobot's kept pixels of one frame, (3, h, w): the reference the fast path is checked against."""
        return np.ascontiguousarray(auto_downsample_height_width(frame.to_ndarray(format="rgb24").transpose(2, 0, 1)))

    def _start(self, kind: tuple, frame: av.VideoFrame) -> None:
        self._kind = kind
        first = self.full(frame)  # (3, h, w)
        _, self._h, self._w = first.shape
        self._step = _lerobot_step(frame.height, frame.width)
        self._exact = False
        if frame.format.name in SUBSAMPLED_420 and self._step > 1:  # (at step 1 the full conversion is the smaller one)
            fmt = "yuvj422p" if frame.format.name == "yuvj420p" else "yuv422p"
            self._frame = av.VideoFrame(2 * self._w, self.batch * self._h, fmt)
            self._frame.color_range, self._frame.colorspace = frame.color_range, frame.colorspace
            luma, *chroma = (_plane(p) for p in self._frame.planes)
            self._planes = [luma.view("<u2"), *(c[:, : self._w] for c in chroma)]
            h, steps = self._h, (self._step, self._step // 2, self._step // 2)
            self._slots = [[dst[i * h : (i + 1) * h] for i in range(self.batch)] for dst in self._planes]  # each frame's rows
            self._units = [(_unit(st, p.line_size, dst.itemsize) if k == 0 or self._step % 2 == 0 else 0, st)
                           for k, (p, dst, st) in enumerate(zip(frame.planes, self._planes, steps, strict=True))]
            self._put_kept(frame, slice(0, self._h))
            kept = self._convert_kept(1)  # (h, w, 6)
            self._exact = bool(np.array_equal(kept[:, :, :3], first.transpose(1, 2, 0)))
        if not self._exact:
            self._frame, self._planes = None, []
            self._buffer = np.empty((self.batch * self._h, self._w, 3), np.uint8)

    def _put_kept(self, frame: av.VideoFrame, rows: slice) -> None:
        y, u, v = frame.planes
        step, h, w = self._step, self._h, self._w
        slot = rows.start // h
        for plane, dst, k in ((y, self._planes[0], 0), (u, self._planes[1], 1), (v, self._planes[2], 2)):
            unit, every = self._units[k]
            if unit and plane.line_size % unit == 0:  # the view of the kind's first frame, made in one call: one strided copy
                np.copyto(self._slots[k][slot], _grid(plane, unit, every, h, w), casting="unsafe")
            elif k == 0 or step % 2 == 0:
                _every(plane, step if k == 0 else step // 2, h, w, dst[rows])
            else:  # chroma of the kept rows and columns f*i // 2 is no regular grid
                c = _plane(plane)
                dst[rows] = c[np.arange(h) * step // 2][:, np.arange(w) * step // 2]

    def _convert_kept(self, n: int) -> np.ndarray:
        """(n*h, w, 6): pixel pairs of the batch frame's rgb24 conversion, the first n frames' rows."""
        rgb = self._reformatter.reformat(self._frame, format="rgb24").to_ndarray()  # (batch*h, 2w, 3)
        return rgb[: n * self._h].reshape(n * self._h, self._w, 6)


_UNSIGNED = {1: np.dtype("u1"), 2: np.dtype("<u2"), 4: np.dtype("<u4"), 8: np.dtype("<u8")}


def _unit(step: int, line_size: int, itemsize: int) -> int:
    """The widest unsigned item `_every` reads a plane through (0: none, it gathers bytes)."""
    return next((u for u in (8, 4, 2, 1) if u >= itemsize and step % u == 0 and line_size % u == 0), 0)


def _grid(plane, unit: int, step: int, rows: int, cols: int) -> np.ndarray:
    """(rows, cols) view of the plane's `unit`-byte items at bytes (step*i, step*k), made in one call."""
    return np.ndarray((rows, cols), _UNSIGNED[unit], plane, 0, (step * plane.line_size, step))


def _every(plane, step: int, rows: int, cols: int, out: np.ndarray) -> None:
    """out[i, k] = the plane's bytes at (step*i, step*k), as many as out's item holds (1 or 2).

    Read through the widest little-endian unsigned view whose item divides the step and the line,
    so numpy copies (and truncates) whole items instead of gathering single bytes."""
    unit = _unit(step, plane.line_size, out.itemsize)
    if unit:
        np.copyto(out, _grid(plane, unit, step, rows, cols), casting="unsafe")
        return
    # an odd step into 2-byte items: the low byte is the kept sample, the high one is never read
    np.copyto(out.view(np.uint8)[:, ::2], _lines(plane)[::step, ::step][:rows, :cols])


def _lerobot_step(height: int, width: int) -> int:
    """The row / column step `auto_downsample_height_width` takes for a (height, width) frame: the
    column stride, in bytes, of its view of a uint8 image (so lerobot's own rule decides it)."""
    return auto_downsample_height_width(np.empty((1, height, width), np.uint8)).strides[2]


def _lines(p) -> np.ndarray:
    """A frame plane as a writable (height, line size) uint8 view, line padding included."""
    return np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)


def _plane(p) -> np.ndarray:
    """A frame plane as a writable (height, width) uint8 view (without the line padding)."""
    return _lines(p)[:, : p.width]
