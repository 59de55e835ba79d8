"""Recorded row times against a declared fps (issue 26 1.6): measured, described, resampled by nearest row."""

from __future__ import annotations

import numpy as np
import pytest

from rhinovla_data.sources.frames import FramePick, FrameSourceError
from rhinovla_data.sources.timing import grid_rows, recorded_timing


@pytest.mark.parametrize("fps", [10, 20, 30])
def test_rows_on_the_grid_are_on_the_grid(fps):
    t = (np.arange(200) / fps).astype(np.float32)  # float32 as LeRobot writes timestamps
    timing = recorded_timing(t, fps)
    assert timing.on_grid and abs(timing.measured_fps - fps) < 1e-3


@pytest.mark.parametrize(("fps", "rate"), [(20, 18.6), (30, 29.0), (15, 16.0)])
def test_a_slower_or_faster_recording_is_measured(fps, rate):
    rng = np.random.default_rng(1)
    dt = 1 / rate + rng.uniform(-0.002, 0.002, 299)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    timing = recorded_timing(t, fps)
    assert not timing.on_grid
    assert abs(timing.measured_fps - rate) < 0.05
    assert np.sign(timing.end_drift_s) == np.sign(fps - rate)
    assert f"recorded at {timing.measured_fps:.2f} Hz" in timing.describe() and f"declares {fps} fps" in timing.describe()


def test_jitter_on_a_right_rate_is_still_reported():
    t = np.arange(100) / 30 + np.r_[0, 0.004, np.zeros(98)]
    assert not recorded_timing(t, 30).on_grid and recorded_timing(t, 30).drift_s == pytest.approx(0.004, abs=1e-9)


@pytest.mark.parametrize("rate", [18.6, 25.0, 40.0])
def test_grid_rows_pick_the_nearest_recorded_row(rate):
    fps = 20
    t = np.arange(120) / rate
    plan = grid_rows(t, fps)
    grid = np.arange(plan.rows.size) / fps
    assert plan.rows.size == int(np.floor(t[-1] * fps + 1e-9)) + 1
    best = np.abs(grid[:, None] - t[None, :]).min(1)  # the nearest row (a tie may go either way)
    np.testing.assert_allclose(np.abs(grid - t[plan.rows]), best, atol=1e-9)
    assert plan.max_offset_s <= 0.5 / min(fps, rate) + 1e-9
    assert (np.diff(plan.rows) >= 0).all()
    assert plan.repeated == int((np.diff(plan.rows) == 0).sum()) and plan.skipped == 120 - np.unique(plan.rows).size


def test_a_gap_is_refused_not_filled():
    t = np.r_[np.arange(10) / 20, 2.0 + np.arange(10) / 20]
    with pytest.raises(ValueError, match=r"no recorded row within one frame \(50.0 ms\) of grid frame \d+ .*a gap"):
        grid_rows(t, 20)
    with pytest.raises(ValueError, match="decrease at row 3"):
        grid_rows(np.array([0.0, 0.05, 0.1, 0.07]), 20)


class _Counting:
    path = "n"

    def __init__(self, n):
        self.n = n

    def probe(self):
        from rhinovla_data.sources.frames import Probe

        return Probe(self.n, 1, 1, 3, "uint8")

    def frames(self):
        for i in range(self.n):
            yield np.full((1, 1, 3), i, np.uint8)


def test_frame_pick_repeats_and_skips_rows():
    pick = FramePick(_Counting(6), (0, 0, 1, 3, 3, 5))
    assert pick.probe().n_frames == 6
    assert [int(f[0, 0, 0]) for f in pick.frames()] == [0, 0, 1, 3, 3, 5]
    with pytest.raises(FrameSourceError, match="uses frame 6"):
        FramePick(_Counting(6), (0, 6)).probe()
