"""Recorded frame times against a declared frame rate: measure, describe, resample by nearest frame.

A dataset declares one fps, but its rows may carry the times they were recorded at (a LeRobot
`timestamp` column written from the clock, e.g. WangzyNicole/Bimanual-Cloth-Manipulation's v2.1
export: 20 fps declared, rows 50-63 ms apart, 1.36 s behind frame_index / 20 by the end). Written
as they are, the rows are re-timed to frame_index / fps; that is allowed only with a warning that
says so (`RecordedTiming.describe`). `grid_rows` instead picks, for each time of the declared
grid, the nearest recorded row, the same nearest-message rule the ROS path aligns topics with
(rhinovla_data.sources.ros.match).

Times are float seconds; the tolerance of "on the grid" is lerobot's frame tolerance (1e-4 s).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rhinovla_data.contract.tolerance import TOLERANCE_S
from rhinovla_data.sources.ros import NS, match, time_grid


@dataclass(frozen=True)
class RecordedTiming:
    """How an episode's recorded row times compare with its declared frame rate."""

    n: int
    fps: float  # declared
    measured_fps: float  # (n - 1) / (last - first time); nan for fewer than 2 rows
    dt_min: float  # s, between consecutive rows
    dt_max: float
    drift_s: float  # max |t_i - t_0 - i / fps|: how far the rows are from the declared grid
    end_drift_s: float  # (t_last - t_0) - (n - 1) / fps: > 0 when recorded slower than declared

    @property
    def on_grid(self) -> bool:
        return self.drift_s < TOLERANCE_S  # rows closer than this to i / fps are on the grid

    def describe(self) -> str:
        return (
            f"recorded at {self.measured_fps:.2f} Hz (row spacing {self.dt_min * 1e3:.1f}-{self.dt_max * 1e3:.1f} ms, "
            f"{self.end_drift_s:+.2f} s against frame_index / {self.fps:g} by the last of {self.n} rows, at most "
            f"{self.drift_s:.3f} s off the grid) but the dataset declares {self.fps:g} fps"
        )


def recorded_timing(times: np.ndarray, fps: float) -> RecordedTiming:
    """Measure (T,) recorded times in seconds against `fps`."""
    t = np.asarray(times, np.float64).reshape(-1)
    n = int(t.size)
    if n < 2:
        return RecordedTiming(n, float(fps), float("nan"), 0.0, 0.0, 0.0, 0.0)
    grid = np.arange(n) / fps
    dt = np.diff(t)
    span = float(t[-1] - t[0])
    return RecordedTiming(
        n=n,
        fps=float(fps),
        measured_fps=(n - 1) / span if span > 0 else float("inf"),
        dt_min=float(dt.min()),
        dt_max=float(dt.max()),
        drift_s=float(np.abs(t - t[0] - grid).max()),
        end_drift_s=span - (n - 1) / fps,
    )


@dataclass(frozen=True)
class Resampling:
    """Rows chosen for the frames of the declared grid (`rows[k]` is frame k's source row)."""

    rows: np.ndarray  # (K,) int64 into the recorded rows, non-decreasing
    max_offset_s: float  # largest |grid time - chosen row's time|
    repeated: int  # grid frames that reuse the previous frame's row
    skipped: int  # recorded rows no grid frame uses

    def describe(self, n_rows: int, fps: float) -> str:
        return (
            f"resampled onto the {fps:g} fps grid by nearest recorded row: {n_rows} rows -> {self.rows.size} frames "
            f"({self.repeated} repeated, {self.skipped} skipped, nearest row at most {self.max_offset_s * 1e3:.1f} ms away)"
        )


def grid_rows(times: np.ndarray, fps: float) -> Resampling:
    """The nearest recorded row for each frame of the grid at `fps` from the first to the last time.

    Raises ValueError when times decrease, or when a grid frame has no row within one frame
    period (a gap: resampling would invent a still frame over it; it is refused instead).
    """
    t = np.asarray(times, np.float64).reshape(-1)
    if t.size and (bad := np.flatnonzero(np.diff(t) < 0)).size:
        raise ValueError(f"recorded times decrease at row {int(bad[0]) + 1}")
    ns = np.round((t - (t[0] if t.size else 0.0)) * NS).astype(np.int64)
    grid = time_grid({"rows": ns}, fps)
    period = int(round(NS / fps))
    index, ok = match(ns, grid, "nearest", period)
    if not ok.all():
        k = int(np.flatnonzero(~ok)[0])
        raise ValueError(
            f"no recorded row within one frame ({1e3 / fps:.1f} ms) of grid frame {k} at {grid[k] / NS:.3f} s (a gap in the recording)"
        )
    off = np.abs(grid - ns[index]) / NS
    repeated = int((np.diff(index) == 0).sum())
    return Resampling(index.astype(np.int64), float(off.max()) if off.size else 0.0, repeated, int(t.size - np.unique(index).size))
