"""Image statistics of decoded video frames, as lerobot's streaming encoder computes them, cheaply.

lerobot's encoder thread takes every frame as (C, H, W) RGB uint8, keeps every f-th row and
column (`auto_downsample_height_width`: f = int(max(H, W) / 150) for frames of 300 px or more)
and accumulates per-channel statistics. For a stream-copied view we decode the frames
ourselves (encoding.CopiedStreamCheck); this module gives those statistics without paying for
what is thrown away:

- `DownsampledRGB(frame)`: the (3, H/f, W/f) pixels lerobot keeps, converted by the same
  swscale routine PyAV's `to_ndarray(format="rgb24")` uses, but only for the kept rows: for
  4:2:0 frames the kept luma rows and their chroma rows form a 4:2:2 frame 1/f as tall, so
  every kept pixel sees the same Y, U and V as in the full conversion. Each stream's first
  frame is also converted in full and compared; on any difference (another pixel format or
  colour handling) that stream falls back to the full conversion. ~0.26 ms instead of ~0.45 ms
  a 480x640 frame.
- `Uint8ChannelStats`: exact statistics from a 256-bin count per channel, counted by OpenCV's
  calcHist (SIMD, GIL released) over batches of frames.
"""

from __future__ import annotations

import av
import cv2
import numpy as np
from av.video.reformatter import VideoReformatter
from lerobot.datasets.compute_stats import DEFAULT_QUANTILES, auto_downsample_height_width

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

    def update(self, chw: np.ndarray) -> None:
        """Add one (C, H, W) uint8 image."""
        self.update_batch(chw[:, None])

    def update_batch(self, cnhw: np.ndarray) -> None:
        """Add N images held channel-first, (C, N, H, W) uint8."""
        if self.hist is None:
            self.hist = np.zeros((cnhw.shape[0], 256), np.int64)
        for c in range(cnhw.shape[0]):
            plane = np.ascontiguousarray(cnhw[c]).reshape(-1, cnhw.shape[-1])  # (N*H, W)
            for rows in range(0, plane.shape[0], 1 << 14):  # float32 counts stay exact below 2^24 per call
                part = plane[rows : rows + (1 << 14)]
                self.hist[c] += cv2.calcHist([part], [0], None, [256], [0, 256]).reshape(256).astype(np.int64)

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
    """frame -> (3, h, w) uint8: `auto_downsample_height_width(frame.to_ndarray(format="rgb24").transpose(2, 0, 1))`.

    One instance per stream (it keeps the conversion context and a frame buffer)."""

    def __init__(self):
        self._reformatter = VideoReformatter()
        self._key: tuple | None = None  # (height, width, pixel format) the buffers below are for
        self._step, self._kept = 1, np.arange(0)  # lerobot's downsampling step; the rows it keeps
        self._rows: av.VideoFrame | None = None  # the kept rows as a 4:2:2 frame
        self._planes: list[np.ndarray] = []
        self._exact: bool | None = None  # None until the first frame was compared with the full conversion

    def __call__(self, frame: av.VideoFrame) -> np.ndarray:
        if self._exact is False or frame.format.name not in SUBSAMPLED_420:
            return self.full(frame)
        small = self._kept_rows(frame)
        if self._exact is None:
            self._exact = bool(np.array_equal(small, full := self.full(frame)))
            return full
        return small

    @staticmethod
    def full(frame: av.VideoFrame) -> np.ndarray:
        return np.ascontiguousarray(auto_downsample_height_width(frame.to_ndarray(format="rgb24").transpose(2, 0, 1)))

    def _kept_rows(self, frame: av.VideoFrame) -> np.ndarray:
        y, u, v = (_plane(p) for p in frame.planes)
        key = (*y.shape, frame.format.name)
        if self._key != key:  # a new frame size: lerobot's step, the kept rows, a 4:2:2 frame of them
            self._key = key
            height, width = y.shape
            self._step = _lerobot_step(height, width)
            self._kept = np.arange(0, height, self._step)
            self._rows = av.VideoFrame(width, len(self._kept), "yuvj422p" if frame.format.name == "yuvj420p" else "yuv422p")
            self._planes = [_plane(p) for p in self._rows.planes]
        self._planes[0][:] = y[self._kept]
        self._planes[1][:] = u[self._kept // 2]
        self._planes[2][:] = v[self._kept // 2]
        self._rows.color_range, self._rows.colorspace = frame.color_range, frame.colorspace
        rgb = self._reformatter.reformat(self._rows, format="rgb24").to_ndarray()  # (h, W, 3)
        return np.ascontiguousarray(rgb[:, :: self._step].transpose(2, 0, 1))


def _lerobot_step(height: int, width: int) -> int:
    """The row / column step `auto_downsample_height_width` takes for a (height, width) frame: the
    column stride, in bytes, of its view of a uint8 image (so lerobot's own rule decides it)."""
    return auto_downsample_height_width(np.empty((1, height, width), np.uint8)).strides[2]


def _plane(p) -> np.ndarray:
    """A frame plane as a writable (height, width) uint8 view (without the line padding)."""
    return np.frombuffer(p, np.uint8).reshape(p.height, p.line_size)[:, : p.width]
