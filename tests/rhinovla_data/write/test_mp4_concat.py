"""Episodes are muxed into a dataset mp4 one at a time as they are added (file_writer.Mp4Concat):
each lands where the one before it ends, by lerobot's duration of each file, frames in order."""

from __future__ import annotations

import av
import numpy as np
import pytest
from lerobot.datasets.video_utils import get_video_duration_in_s

from converters.fixtures.lerobot import write_mp4
from rhinovla_data.write.file_writer import Mp4Concat


def _episode_colors(k: int, n: int) -> list[tuple[int, int, int]]:
    return [(40 * k + 20, 8 * i + 30, 200 - 40 * k) for i in range(n)]


@pytest.mark.parametrize(("codec", "lengths"), [("libx264", (5, 1, 9)), ("libx265", (7, 4)), ("libsvtav1", (3, 6, 2, 5))])
def test_appended_episodes_decode_in_order_at_lerobots_timestamps(tmp_path, codec, lengths):
    fps, (h, w) = 10, (64, 64)  # x265: whole 64-pixel coding units
    files = []
    for k, n in enumerate(lengths):
        files.append(tmp_path / f"ep{k}.mp4")
        write_mp4(files[-1], _episode_colors(k, n), h, w, fps, codec=codec)
    dst = tmp_path / "videos" / "file-000.mp4"
    cat = Mp4Concat(dst)
    starts, at = [], 0.0
    for f in files:
        starts.append(at)
        seconds = cat.append(f)
        assert seconds == get_video_duration_in_s(f)  # lerobot's own reading of the episode file
        at += seconds
    assert not dst.exists()  # only once closed
    cat.close()
    assert not any(p.name.endswith(".partial") for p in dst.parent.iterdir())
    with av.open(str(dst)) as c:
        frames = [(float(fr.pts * fr.time_base), fr.to_ndarray(format="rgb24")[h // 2, w // 2]) for fr in c.decode(video=0)]
    assert len(frames) == sum(lengths)
    i = 0
    for k, n in enumerate(lengths):
        for j, rgb in enumerate(_episode_colors(k, n)):
            t, got = frames[i]
            assert t == pytest.approx(starts[k] + j / fps, abs=1e-6), f"episode {k} frame {j}"
            assert np.abs(got.astype(int) - rgb).max() <= 6, f"episode {k} frame {j}: {got} vs {rgb}"
            i += 1


def test_an_aborted_file_leaves_nothing(tmp_path):
    src = tmp_path / "ep.mp4"
    write_mp4(src, _episode_colors(0, 4), 48, 64, 10)
    dst = tmp_path / "file-000.mp4"
    cat = Mp4Concat(dst)
    cat.append(src)
    cat.abort()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ep.mp4"]
    with pytest.raises(ValueError, match="no file appended"):
        Mp4Concat(dst).close()
