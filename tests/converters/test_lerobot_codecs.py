"""LeRobot views in the stream formats real releases hold: h264 / hevc / AV1 / VP9 / mpeg4, pixel
formats yuv420p / yuv444p / gray, with or without an audio track (`has_audio: true`). Each
converts: v2.1 one-mp4-per-episode views are stream-copied (video stream only: the audio track is
not carried), v3.0 shared mp4s are cut and re-encoded; the frames shown are the source rows'.
Layout: wangpengyu-123/so101-round4-dataset@8130d5d (converters/fixtures/lerobot_layouts.py)
with the stream written in each format.
"""

from __future__ import annotations

import dataclasses
import json

import av
import numpy as np
import pytest
import yaml

from converters.fixtures.lerobot_layouts import SO101, V30_DATA, V30_VIDEO, _color, layout, write_layout
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.sources.frames import VideoFile

BASE = layout("so101_v21_12fps")
CAMS = ("observation.images.global", "observation.images.wrist")


def _mapping(tmp_path) -> str:
    arm = {"sources": [{"field": "observation.state", "names": SO101[:5]}], "slots": [f"arm0_joint{i}" for i in range(5)],
           "unit": "norm_m100_100", "conversion": {"kind": "range_to_rad", "at_min": -1.5, "at_max": 1.5}}
    doc = {"robot": "so101_codecs", "instance_id": 952, "converter": "lerobot", "slot_schema_version": 1, "fps": 12,
           "state": [{"name": "arm", **arm}], "action": [{"name": "arm", **arm, "sources": [{"field": "action", "names": SO101[:5]}]}],
           "views": [{"camera": "global", "source": CAMS[0], "role": "front", "modality": "rgb"},
                     {"camera": "wrist", "source": CAMS[1], "role": "wrist", "modality": "rgb"}]}
    path = tmp_path / "so101_codecs.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return str(path)


@pytest.mark.parametrize(("codec", "pix_fmt", "audio", "version"), [
    ("h264", "yuv444p", False, "v2.1"),
    ("hevc", "yuv420p", True, "v2.1"),
    ("hevc", "gray", False, "v2.1"),
    ("vp9", "yuv444p", True, "v2.1"),
    ("av1", "yuv420p", True, "v2.1"),
    ("mpeg4", "yuv420p", True, "v2.1"),
    ("vp9", "yuv420p", False, "v3.0"),
    ("hevc", "yuv444p", True, "v3.0"),
])
def test_views_in_every_stream_format_convert_with_their_frames(tmp_path, codec, pix_fmt, audio, version):
    lay = dataclasses.replace(BASE, codec=codec, pix_fmt=pix_fmt, audio=audio)
    if version == "v3.0":
        lay = dataclasses.replace(lay, info={**lay.info, "codebase_version": "v3.0", "data_path": V30_DATA, "video_path": V30_VIDEO})
    w = write_layout(tmp_path / "src", lay, n_episodes=2, lengths=[10, 8])
    out = tmp_path / "out"
    assert convert_main(["lerobot", str(w.root), "--robot", _mapping(tmp_path), "--out", str(out), "--quiet"]) == 0
    assert validate_dataset(out).ok
    feats = json.loads((out / "meta" / "info.json").read_text())["features"]
    copied = version == "v2.1"
    for cam, role in enumerate(("front", "wrist")):
        info = feats[f"observation.images.{role}_rgb"]["info"]
        assert bool(info.get("rhinovla.stream_copied")) is copied
        assert info["video.codec"] == (codec if copied else "av1")
        for mp4 in sorted((out / "videos" / f"observation.images.{role}_rgb").glob("*/*.mp4")):
            with av.open(str(mp4)) as c:
                assert not c.streams.audio  # the audio track is not carried into the dataset
        mp4 = sorted((out / "videos" / f"observation.images.{role}_rgb").glob("*/*.mp4"))[0]
        shown = np.array([np.median(f.reshape(-1, 3), axis=0) for f in VideoFile(str(mp4)).frames()])
        want = np.array([_color(cam, e, f) for e, n in enumerate((10, 8)) for f in range(n)], float)
        assert shown.shape == want.shape
        if pix_fmt == "gray":  # a grey stream shows the luma of the colour in every channel
            want = np.repeat((0.299 * want[:, :1] + 0.587 * want[:, 1:2] + 0.114 * want[:, 2:]), 3, axis=1)
        assert np.abs(shown - want).max() <= 10, np.abs(shown - want).max()
