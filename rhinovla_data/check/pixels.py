"""Image statistics against the pixels they describe (full mode) and meta/stats.json's image entries
against the per-episode ones they aggregate (every mode).

lerobot keeps per episode, per camera, the statistics of every frame's pixels downsampled by
`auto_downsample_height_width` (every f-th row and column): rgb as [0, 1] fractions per channel,
depth in its `depth_unit`. Full validation decodes every frame anyway; `EpisodePixels` gathers the
same pixels (rgb: a 256-bin count per channel; depth: moments of the dequantized millimetres) and
`pixel_problems` compares them with the episode's stored statistics:

- an rgb view: count must agree; mean and std per channel within LOSSY_ATOL. The stored
  statistics were taken before a lossy encode (an encoded view), from these very frames (a
  stream-copied one), or from frames lerobot's edit tools have since re-encoded (they keep the
  statistics and re-encode the videos they cut): an encoder moves a channel's mean by a fraction
  of a level, an inverted, swapped or foreign picture by far more;
- a depth view: encoded lossless but quantized (log-spaced 12-bit levels, ~0.2% of the depth):
  count exact, mean and std within DEPTH_RTOL of the episode's depth scale.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

LOSSY_ATOL = 4 / 255  # of the [0, 1] range
DEPTH_RTOL = 0.01  # of mean + std, the episode's depth scale


def _downsampled(chw: np.ndarray) -> np.ndarray:
    from lerobot.datasets.compute_stats import auto_downsample_height_width  # lerobot's own rule decides what is kept

    return auto_downsample_height_width(chw)


class EpisodePixels:
    """The kept pixels of one episode of one view, accumulated frame by frame (memory: a few KiB)."""

    def __init__(self, depth: dict[str, Any] | None = None):
        """depth: the view's `info` (video.depth_min/max, shift, use_log) for a depth view; None for rgb."""
        self.depth = depth
        self.hist = np.zeros((3, 256), np.int64)
        self.n, self.total, self.sq = 0, 0.0, 0.0

    def add(self, frame) -> None:
        """One decoded av.VideoFrame."""
        if self.depth is None:
            kept = _downsampled(frame.to_ndarray(format="rgb24").transpose(2, 0, 1))  # (3, h, w) uint8
            for c in range(3):
                self.hist[c] += np.bincount(kept[c].ravel(), minlength=256)
            return
        from lerobot.datasets.depth_utils import dequantize_depth

        d = self.depth
        mm = dequantize_depth(frame, depth_min=d.get("video.depth_min", 0.01), depth_max=d.get("video.depth_max", 10.0),
                              shift=d.get("video.shift", 3.5), use_log=d.get("video.use_log", True), output_unit="mm",
                              output_tensor=False)
        kept = _downsampled(np.asarray(mm, np.float64).reshape(1, frame.height, frame.width))
        self.n += kept.size
        self.total += float(kept.sum())
        self.sq += float(np.square(kept).sum())

    def stats(self) -> dict[str, np.ndarray]:
        """{mean, std: (C,), count: int} in the stored units ([0, 1] for rgb, depth units)."""
        if self.depth is not None:
            n = max(self.n, 1)
            mean = self.total / n
            return {"mean": np.array([mean]), "std": np.array([math.sqrt(max(self.sq / n - mean**2, 0.0))]), "count": self.n}
        values = np.arange(256, dtype=np.float64) / 255
        n = self.hist.sum(axis=1)
        safe = np.maximum(n, 1)
        mean = self.hist @ values / safe
        var = self.hist @ (values**2) / safe - mean**2
        return {"mean": mean, "std": np.sqrt(np.maximum(var, 0.0)), "count": int(n[0])}


def pixel_problems(stored: dict[str, Any], got: dict[str, np.ndarray], *, depth: bool) -> list[str]:
    """What differs between an episode's stored image statistics (`stats/<key>/<stat>` of
    meta/episodes, by stat name) and its decoded pixels' (`EpisodePixels.stats`)."""
    out = []
    count = stored.get("count")
    count = count[0] if isinstance(count, list) and count else count
    if count is not None and count != got["count"]:
        out.append(f"count {count}, the decoded frames give {got['count']} kept pixels")
    want = {k: np.asarray(stored.get(k), dtype=np.float64).reshape(-1) for k in ("mean", "std") if stored.get(k) is not None}
    if depth:
        scale = float(np.abs(want.get("mean", got["mean"])).max() + np.abs(want.get("std", got["std"])).max())
        tol = DEPTH_RTOL * max(scale, 1e-9)
    else:
        tol = LOSSY_ATOL
    for k, w in want.items():
        g = got[k]
        if w.shape != g.shape:
            out.append(f"{k} has {w.size} channels, the pixels {g.size}")
            continue
        off = np.abs(w - g)
        if (off > tol).any():
            c = int(np.argmax(off))
            out.append(f"{k}[channel {c}] {w[c]:.6g}, the decoded pixels give {g[c]:.6g} (tolerance {tol:.3g})")
    return out
