"""frames.Checked: every frame of a source as its probe says (issue 29: a depth frame of another
size than the view's was converted and VALID)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from rhinovla_data.sources.frames import Checked, FrameSourceError, Probe


@dataclass
class Frames:
    path: str
    images: list

    def probe(self) -> Probe:
        h, w, c = self.images[0].shape
        return Probe(len(self.images), h, w, c, str(self.images[0].dtype))

    def frames(self):
        yield from self.images


def _depth(h, w, dtype=np.uint16):
    return np.full((h, w, 1), 70, dtype)


@pytest.mark.parametrize("odd, at, what", [
    (_depth(24, 32), 3, "frame 3 is 24x32x1 uint16, the episode's frames are 48x64x1 uint16"),
    (_depth(48, 64, np.uint8), 1, "frame 1 is 48x64x1 uint8, the episode's frames are 48x64x1 uint16"),
    (np.zeros((48, 64, 3), np.uint16), 5, "frame 5 is 48x64x3 uint16"),
])
def test_a_frame_unlike_the_probe_is_refused_by_index(odd, at, what):
    images = [_depth(48, 64) for _ in range(6)]
    images[at] = odd
    src = Frames("cam", images)
    checked = Checked(src, src.probe())
    got = []
    with pytest.raises(FrameSourceError, match=what):
        for f in checked.frames():
            got.append(f)
    assert len(got) == at  # every frame before it came through unchanged
    assert Checked(Frames("cam", [_depth(48, 64)] * 4), src.probe()).probe() == src.probe()
    assert len(list(Checked(Frames("cam", [_depth(48, 64)] * 4), src.probe()).frames())) == 4
