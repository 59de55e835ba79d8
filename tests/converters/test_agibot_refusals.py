"""Runs that used to do the wrong thing quietly are refused or named (issue 17 item 10).

Raw inputs: the AgiBot World Beta layout of converters/fixtures/agibot.py (its docstring names
the public sources of that layout).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from converters.agibot import convert as convert_tree
from converters.fixtures.agibot import expected_rgb, small_episode, write_raw_tree
from converters.fixtures.lerobot import write_mp4
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

QUIET = RunOptions(progress=False)


def test_out_inside_the_input_is_refused_before_writing(tmp_path, capsys):
    raw = write_raw_tree(tmp_path / "raw", [small_episode(8001)])
    before = sorted(p.relative_to(raw) for p in raw.rglob("*"))
    assert convert_main(["agibot", str(raw), "--out", str(raw / "observations" / "out"), "--quiet"]) == 2
    assert f"--out {raw / 'observations' / 'out'}: inside the input {raw}" in capsys.readouterr().err
    assert sorted(p.relative_to(raw) for p in raw.rglob("*")) == before  # nothing created in the input


def test_overwrite_never_deletes_something_that_is_not_a_dataset_or_the_input(tmp_path, capsys):
    raw = write_raw_tree(tmp_path / "work" / "raw", [small_episode(8002)])
    notes = tmp_path / "notes"
    notes.mkdir()
    (notes / "thesis.tex").write_text("months of work")
    assert convert_main(["agibot", str(raw), "--out", str(notes), "--overwrite", "--quiet"]) == 2
    assert "not a LeRobot dataset (no meta/info.json) and not empty; --overwrite replaces only a dataset" in capsys.readouterr().err
    assert (notes / "thesis.tex").read_text() == "months of work"
    assert convert_main(["agibot", str(raw), "--out", str(tmp_path / "work"), "--overwrite", "--quiet"]) == 2
    assert "the input" in capsys.readouterr().err and raw.is_dir()
    (tmp_path / "file").write_text("x")
    assert convert_main(["agibot", str(raw), "--out", str(tmp_path / "file"), "--overwrite", "--quiet"]) == 2
    assert "exists and is not a directory" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()  # an empty directory (e.g. made by a job script) may be written over
    assert convert_main(["agibot", str(raw), "--out", str(empty), "--overwrite", "--quiet", "--no-validate"]) == 0
    assert validate_dataset(empty).ok


def test_reencode_refuses_a_video_at_another_frame_rate(tmp_path):
    """A 15 fps camera file with the episode's frame count was re-encoded as 30 fps (re-timed silently)."""
    eps = [small_episode(8003), small_episode(8004)]
    raw = write_raw_tree(tmp_path / "raw", eps)
    ep = eps[1]
    cam = raw / f"observations/327/{ep.episode_id}/videos/head_color.mp4"
    write_mp4(cam, [expected_rgb(ep, "head_color", i) for i in range(ep.n_frames)], ep.height, ep.width, 15)
    for options in (RunOptions(progress=False, reencode=True), QUIET):
        out = tmp_path / f"out_{options.reencode}"
        summary = convert_tree(raw, out, options=options)
        assert summary.episodes == 1
        [q] = summary.quarantined
        assert q.episode == f"task_327/episode_{ep.episode_id}"
        assert "head_color.mp4: video runs at 15 fps, the dataset is 30 fps" in " ".join(q.reasons)


def test_a_mid_file_resolution_change_is_not_rescaled_silently(tmp_path):
    from rhinovla_data.sources.frames import FrameSourceError, VideoFile

    path = _two_size_stream(tmp_path / "changes.ts")
    src = VideoFile(str(path))
    with pytest.raises(FrameSourceError, match=r"changes.ts: frame 6 is 48x96, the stream began at 64x80 \(rule: one frame size per video"):
        list(src.frames())


def _two_size_stream(path: Path) -> Path:
    """One H.264 stream (MPEG-TS, in-band headers) whose frames change from 64x80 to 48x96 after 6 frames."""
    from fractions import Fraction

    import av
    import numpy as np

    with av.open(str(path), "w", format="mpegts") as out:
        stream, t = None, 0
        for h, w in ((64, 80), (48, 96)):
            cc = av.CodecContext.create("libx264", "w")
            cc.width, cc.height, cc.pix_fmt = w, h, "yuv420p"
            cc.time_base, cc.framerate = Fraction(1, 30), Fraction(30)
            cc.options = {"preset": "ultrafast", "x264-params": "repeat-headers=1"}
            if stream is None:
                stream = out.add_stream("h264", rate=30)
                stream.width, stream.height, stream.time_base = w, h, Fraction(1, 30)
            packets = []
            for i in range(6):
                frame = av.VideoFrame.from_ndarray(np.full((h, w, 3), 100, np.uint8), format="rgb24")
                frame.pts = i
                packets += cc.encode(frame)
            packets += cc.encode(None)
            for p in packets:
                p.pts, p.dts = p.pts + t, p.dts + t
                p.stream, p.time_base = stream, Fraction(1, 30)
                out.mux(p)
            t += 6
    return path


def test_an_episode_with_no_active_slot_is_quarantined(tmp_path):
    """A mapping whose fields this episode lacks entirely (all optional) wrote an all-masked episode
    that converted, validated and trained with loss 0."""
    from rhinovla_data.contract.schema import schema_dir

    src = (schema_dir() / "robots" / "agibot_g1.yaml").read_text()
    robot = tmp_path / "agibot_g1.yaml"  # every entry optional: nothing stops an empty episode but the rule
    robot.write_text(src.replace("    required: false\n", "").replace("    unit:", "    required: false\n    unit:"))
    raw = write_raw_tree(tmp_path / "raw", [small_episode(8005), small_episode(8006, drop_keys=(
        "state/joint/position", "state/effector/position", "action/joint/position", "action/effector/position",
        "state/head/position", "state/waist/position", "action/head/position", "action/waist/position", "action/robot/velocity",
    ))])
    summary = convert_tree(raw, tmp_path / "out", str(robot), options=QUIET)
    assert summary.episodes == 1
    [q] = summary.quarantined
    assert q.episode == "task_327/episode_8006"
    assert "no active slot: the mapping wrote no state and no action value on any frame" in " ".join(q.reasons)
