"""A camera that changes frame size mid-file is quarantined also when its stream is copied (issue 29 section 3).

With every episode in H.264 (so the view is stream-copied), a 64x48 -> 32x24 change after 6
frames was copied as is and validated, also under `--full`. The copy check decodes every frame:
each must have the size the stream declares, for every codec a view may be copied in (H.264,
HEVC, AV1, VP9, MPEG-4), for a shrink and a growth, and for a change late in the file. The mp4s
are written by converters/fixtures/lerobot.write_size_change_mp4 (one stream, a new encoder
with its own sequence header per size).
"""

from __future__ import annotations

import pytest

from converters.agibot import convert
from converters.fixtures.agibot import COLOR_CAMERAS, expected_rgb, small_episode, write_raw_tree
from converters.fixtures.lerobot import SIZE_CHANGE_ENCODERS, write_mp4, write_size_change_mp4
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.encoding import CopiedStreamCheck
from rhinovla_data.write.shards import RunOptions

COLORS = [(30 + 10 * i, 90, 160) for i in range(12)]


SEGMENTS = {
    "shrink": [(48, 64, 6), (24, 32, 6)],  # the 64x48 -> 32x24 after 6 frames
    "grow": [(24, 32, 6), (48, 64, 6)],
    "late": [(48, 64, 10), (32, 48, 2)],
}
# libx265 corrupts its heap on frames smaller than its 64-pixel coding tree unit: whole units for HEVC
HEVC_SEGMENTS = {"shrink": [(128, 128, 6), (64, 64, 6)], "grow": [(64, 64, 6), (128, 128, 6)], "late": [(128, 64, 10), (64, 128, 2)]}


@pytest.mark.parametrize("codec", list(SIZE_CHANGE_ENCODERS))
@pytest.mark.parametrize("change", list(SEGMENTS))
def test_the_copy_check_refuses_a_frame_of_another_size(tmp_path, codec, change):
    segments = (HEVC_SEGMENTS if codec == "hevc" else SEGMENTS)[change]
    path = tmp_path / f"{codec}.mp4"
    write_size_change_mp4(path, COLORS, segments, 30, codec)
    check = CopiedStreamCheck(str(path), len(COLORS))
    check.run()
    (h0, w0, first), (h, w, _) = segments
    assert check.error == (f"{path}: frame {first} is {h}x{w}, the stream declares {h0}x{w0} "
                           "(rule: one frame size per video; a mid-file change is never copied or rescaled silently)")
    assert check.stats is None


@pytest.mark.parametrize("codec", ["libx264", "libsvtav1"])
def test_a_stream_of_one_size_passes_and_gets_statistics(tmp_path, codec):
    path = tmp_path / "ok.mp4"
    write_mp4(path, COLORS, 48, 64, 30, codec=codec)
    check = CopiedStreamCheck(str(path), len(COLORS))
    check.run()
    assert check.error is None and check.stats is not None


def test_every_episode_h264_with_a_mid_file_change_is_quarantined_not_copied(tmp_path):
    eps = [small_episode(9601), small_episode(9602), small_episode(9603)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    for ep in eps:
        for cam in COLOR_CAMERAS:  # every camera of every episode H.264: the views are stream-copied
            frames = [expected_rgb(ep, cam, i) for i in range(ep.n_frames)]
            path = raw / f"observations/327/{ep.episode_id}/videos/{cam}.mp4"
            if ep.episode_id == 9602 and cam == "head_color":
                write_size_change_mp4(path, frames, [(48, 64, 6), (24, 32, 6)], 30, "h264")
            else:
                write_mp4(path, frames, 48, 64, 30)
    summary = convert(raw, tmp_path / "out", options=RunOptions(progress=False))
    [q] = summary.quarantined
    assert q.episode == "task_327/episode_9602"
    assert "head_color.mp4: frame 6 is 24x32, the stream declares 48x64" in " ".join(q.reasons)
    assert summary.episodes == 2 and validate_dataset(tmp_path / "out", full=True).ok
