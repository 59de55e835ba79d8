"""A source mp4's header is read once for the view's probe and the copy plan, and again only
when the file changes (sources/stream_facts.py)."""

from __future__ import annotations

import os
from fractions import Fraction

import av
import numpy as np
import pytest

from converters.fixtures.lerobot import write_mp4
from rhinovla_data.sources.frame_error import FrameSourceError
from rhinovla_data.sources.frames import VideoFile
from rhinovla_data.write.encoding import RemuxError, stream_signature

COLORS = [(20 * i, 100, 200 - 10 * i) for i in range(10)]


@pytest.fixture
def opens(monkeypatch):
    """The paths PyAV opened for reading (the fixtures' writes are not counted)."""
    seen: list[str] = []
    real = av.open

    def counted(path, mode="r", *args, **kwargs):
        if "r" in mode:
            seen.append(str(path))
        return real(path, mode, *args, **kwargs)

    monkeypatch.setattr(av, "open", counted)
    return seen


@pytest.mark.parametrize(("codec", "fps", "size"), [("libx264", 30, (48, 64)), ("libsvtav1", 15, (64, 96)), ("mpeg4", 10, (32, 48))])
def test_the_probe_and_the_copy_plan_open_a_file_once_and_say_what_pyav_says(tmp_path, opens, codec, fps, size):
    path = tmp_path / f"{codec}.mp4"
    write_mp4(path, COLORS, *size, fps, codec=codec)
    probe = VideoFile(str(path)).probe()
    sig, n = stream_signature(path)
    assert opens == [str(path)]
    with av.open(str(path)) as c:  # after the count: the reference read
        s = c.streams.video[0]
        want_rate = s.average_rate or s.guessed_rate
        assert (probe.n_frames, probe.height, probe.width, probe.fps) == (s.frames, s.codec_context.height, s.codec_context.width, float(want_rate))
        assert (sig.codec, sig.width, sig.height, sig.pix_fmt, sig.fps, n) == (
            s.codec_context.codec.canonical_name, s.codec_context.width, s.codec_context.height, s.codec_context.pix_fmt, Fraction(want_rate), s.frames)


@pytest.mark.parametrize("change", ["fewer frames", "another codec", "touched", "replaced by a copy of another"])
def test_a_changed_file_is_read_again(tmp_path, opens, change):
    path, other = tmp_path / "view.mp4", tmp_path / "other.mp4"
    write_mp4(path, COLORS, 48, 64, 30)
    write_mp4(other, COLORS[:7], 48, 64, 30, codec="mpeg4")
    assert VideoFile(str(path)).probe().n_frames == 10
    before = len(opens)
    if change == "fewer frames":
        write_mp4(path, COLORS[:4], 48, 64, 30)
    elif change == "another codec":
        write_mp4(path, COLORS, 48, 64, 30, codec="mpeg4")
    elif change == "touched":  # the same bytes, a new modification time: read again all the same
        st = path.stat()
        os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000_000))
    else:
        os.replace(other, path)
    sig, n = stream_signature(path)
    assert len(opens) == before + 1
    want = {"fewer frames": ("h264", 4), "another codec": ("mpeg4", 10), "touched": ("h264", 10), "replaced by a copy of another": ("mpeg4", 7)}
    assert (sig.codec, n) == want[change]


def test_a_file_without_a_video_stream_is_named_by_each_rule_and_not_remembered(tmp_path):
    path = tmp_path / "sound.mp4"
    with av.open(str(path), "w") as out:  # an audio-only mp4 where a camera's video belongs
        sound = out.add_stream("aac", rate=16000)
        for start in range(0, 16000, 1024):
            frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp", layout="mono")
            frame.sample_rate, frame.pts = 16000, start
            out.mux(sound.encode(frame))
        out.mux(sound.encode(None))
    with pytest.raises(FrameSourceError, match=r"sound\.mp4: corrupt or unreadable video \(no video stream\)"):
        VideoFile(str(path)).probe()
    with pytest.raises(RemuxError, match=r"sound\.mp4: cannot read the stream \(no video stream\)"):
        stream_signature(path)
    write_mp4(path, COLORS, 48, 64, 30)  # fixed in place: the failure was not remembered
    assert VideoFile(str(path)).probe().n_frames == len(COLORS)
