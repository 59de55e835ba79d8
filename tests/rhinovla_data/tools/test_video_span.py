"""An episode's span of a shared mp4, stream-copied (tools/video_span.py), decodes to the same frames.

Generated shared files: libx264 with B-frames (frames reordered: decode order != display order)
and libsvtav1 (lerobot's codec), long GOPs, spans that start on and off a keyframe, at the file's
start and end. Each span's copy, decoded by PyAV, shows exactly the source's frames of the span
after its `lead` frames.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import io
import numpy as np
import pytest

from rhinovla_data.tools.video_span import episode_span

FPS, N = 30, 60


def shared_mp4(path: Path, codec: str, gop: int) -> Path:
    with av.open(str(path), "w") as out:
        s = out.add_stream(codec, rate=FPS)
        s.width, s.height, s.pix_fmt = 64, 48, "yuv420p"
        s.codec_context.gop_size = gop
        if codec == "libx264":
            s.codec_context.max_b_frames = 2
            s.codec_context.options = {"bf": "2", "keyint": str(gop), "min-keyint": str(gop), "scenecut": "0"}
        else:
            s.codec_context.options = {"g": str(gop)}
        s.time_base = Fraction(1, FPS)
        rng = np.random.default_rng(0)
        for i in range(N):
            img = np.full((48, 64, 3), (i * 4) % 256, np.uint8)
            img[:, : (i % 64)] = rng.integers(0, 255, 3, dtype=np.uint8)  # content differs per frame
            f = av.VideoFrame.from_ndarray(img, format="rgb24")
            f.pts = i
            for p in s.encode(f):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


def decoded(src) -> list[np.ndarray]:
    with av.open(src) as c:
        return [f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])]


@pytest.mark.parametrize("codec,gop", [("libx264", 12), ("libsvtav1", 16)])
@pytest.mark.parametrize("span", [(0, 20), (7, 23), (12, 37), (41, 60), (59, 60)])
def test_the_copy_shows_the_spans_frames_after_its_lead(tmp_path, codec, gop, span):
    src = shared_mp4(tmp_path / f"{codec}.mp4", codec, gop)
    with av.open(str(src)) as c:
        s = c.streams.video[0]
        raw = [(p.pts, p.dts, p.is_keyframe) for p in c.demux(s) if p.dts is not None]
        packets = [(round(pts * s.time_base * FPS), dts, key) for pts, dts, key in raw]  # (frame number, dts, keyframe)
    reordered = any(pts != dts for pts, dts, _ in raw)
    if codec == "libx264":
        assert reordered  # decode order != display order
    lo, hi = span
    seg = episode_span(src, lo / FPS, hi / FPS)
    assert seg.frames == hi - lo
    frames = decoded(io.BytesIO(seg.data))
    want = decoded(str(src))[lo:hi]
    got = frames[seg.lead:seg.lead + len(want)]
    assert len(got) == len(want)
    for k, (a, b) in enumerate(zip(got, want, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"frame {lo + k}")
    keys = sorted(pts for pts, _, key in packets if key)
    assert seg.lead == lo - max(k for k in keys if k <= lo)  # it starts at the keyframe at or before the span
    assert len(seg.data) < src.stat().st_size or (lo, hi) == (0, N)


def test_no_frame_in_the_span_is_an_error(tmp_path):
    from rhinovla_data.contract.errors import RhinoVLAError

    src = shared_mp4(tmp_path / "a.mp4", "libx264", 12)
    with pytest.raises(RhinoVLAError, match=r"no frame in \[3.000, 4.000\) s"):
        episode_span(src, 3.0, 4.0)
