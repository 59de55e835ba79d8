"""LeRobotSource on the variations real releases publish (issue 26 section 1), each class on
generated fixtures in that shape (converters/fixtures/lerobot.py: v2.1 and v3.0 written by hand in
lerobot 0.6.1's layouts), several members per class:

- v3.0 frames addressed as lerobot addresses them (from_timestamp + the row's timestamp, lerobot's
  tolerance): to_timestamp after the last frame, AT the last frame, from_timestamp slightly off
  within tolerance (all read every frame, as LeRobotDataset does), and off beyond it (named);
- path templates with every placeholder lerobot's readers fill, for v2.1 and v3.0, and unknown ones;
- video features described by `video_info`, channel-first shapes;
- Git LFS pointers anywhere in the tree (or the archive itself) refused before any file is parsed;
- one-episode v3.0 mp4s handed out as whole files (stream-copyable).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from converters.fixtures import lerobot as fx
from rhinovla_data.sources import lerobot as lr
from rhinovla_data.sources.frames import FrameSourceError, VideoFile
from rhinovla_data.sources.lerobot import LeRobotSource, LeRobotSourceError, VideoSegment, fill_template

CAM = "observation.images.cam"
FEATS = {
    "observation.state": {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]},
    "action": {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]},
}
LENGTHS = (7, 9, 6)
POINTER = "version https://git-lfs.github.com/spec/v1\noid sha256:{h}\nsize 12345\n"


def _episodes(lengths=LENGTHS, **kw) -> list[fx.FixtureEpisode]:
    rng = np.random.default_rng(0)
    return [fx.FixtureEpisode(i, {k: rng.normal(size=(n, 3)) for k in FEATS}, "stack the cups", **kw) for i, n in enumerate(lengths)]


def _green(frame: np.ndarray) -> int:
    return int(np.median(frame[..., 1]))


def _expected_green(ep: int, row: int) -> int:
    return fx.default_color(CAM, [CAM], ep, row)[1]


# -- v3.0 frame addressing ------------------------------------------------------------------


@pytest.mark.parametrize(("to_timestamp", "from_offset"), [("next", 0.0), ("last", 0.0), ("last", 4e-5), ("next", -4e-5)])
def test_v30_segments_read_every_row_whatever_to_timestamp_says(tmp_path, to_timestamp, from_offset):
    """Issue 26 1.1: to_timestamp at the last frame (not last + 1/fps) lost the last frame and
    quarantined every episode; the frame of each row is now lerobot's (nearest within 1e-4 s)."""
    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10,
                                to_timestamp=to_timestamp, from_offset=from_offset)
    with LeRobotSource(root) as src:
        for ep in src.episodes:
            seg = src.video(ep, CAM)
            assert isinstance(seg, VideoSegment)
            assert seg.probe().n_frames == ep.length
            greens = [_green(f) for f in seg.frames()]
            assert len(greens) == ep.length
            assert all(abs(g - _expected_green(ep.index, i)) <= 4 for i, g in enumerate(greens)), greens


def test_v30_last_row_is_the_frame_lerobot_reads(tmp_path):
    """The last row of each episode (the one the interval rule lost) is pixel-identical to what
    LeRobotDataset (PyAV backend) returns for it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10, to_timestamp="last")
    ds = LeRobotDataset("t/t", root=root, video_backend="pyav")
    with LeRobotSource(root) as src:
        end = 0
        for ep in src.episodes:
            end += ep.length
            ours = list(src.video(ep, CAM).frames())[-1]
            theirs = (ds[end - 1][CAM].numpy() * 255).round().astype(np.uint8).transpose(1, 2, 0)
            np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("offset", [0.02, -0.03])
def test_v30_rows_without_a_frame_in_tolerance_are_named(tmp_path, offset):
    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10, from_offset=offset)
    with LeRobotSource(root) as src:
        seg = src.video(src.episodes[1], CAM)
        with pytest.raises(FrameSourceError, match=r"rows have no frame within 0.0001 s .*first: row 0.*LeRobotDataset refuses"):
            seg.probe()


def test_v30_recorded_timestamps_off_the_grid_take_frames_by_row(tmp_path):
    """Rows whose timestamps are recorded times (off the fps grid): lerobot's writer still put
    frame i at from_timestamp + i / fps, so that is where row i's frame is taken."""
    eps = _episodes()
    eps = [fx.FixtureEpisode(e.index, e.arrays, e.task, timestamps=np.arange(e.length) * 0.108) for e in eps]
    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=eps, cameras=[CAM], fps=10)
    with LeRobotSource(root) as src:
        ep = src.episodes[2]
        greens = [_green(f) for f in src.video(ep, CAM).frames()]
        assert [abs(g - _expected_green(2, i)) <= 4 for i, g in enumerate(greens)] == [True] * ep.length


@pytest.mark.parametrize(("per_file", "extra", "whole"), [(1, 0, True), (None, 0, False), (2, 0, False)])
def test_v30_one_episode_files_are_whole_video_files(tmp_path, per_file, extra, whole):
    """Issue 26 1.7: an mp4 holding one episode is handed out as a VideoFile (stream-copied by the writer)."""
    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10, episodes_per_file=per_file)
    with LeRobotSource(root) as src:
        kinds = [type(src.video(ep, CAM)) for ep in src.episodes]
    if whole:
        assert kinds == [VideoFile] * 3
    else:
        assert VideoSegment in kinds
        assert (VideoFile in kinds) == (per_file == 2)  # the third episode is alone in the second file


# -- path templates -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("data_path", "video_path"),
    [
        (fx.V21_DATA_PATH, fx.V21_VIDEO_PATH),  # lerobot's own v2.1 templates
        ("data/chunk-{chunk_index:03d}/episode_{episode_index:06d}.parquet",  # WangzyNicole/Bimanual-Cloth-Manipulation's
         "videos/chunk-{chunk_index:03d}/{video_key}/episode_{episode_index:06d}.mp4"),
        ("data/{episode_chunk}/{chunk_index:02d}_{file_index:06d}.parquet", "videos/{video_key}/c{episode_chunk:03d}/ep{episode_index}.mp4"),
    ],
)
def test_v21_templates_with_any_known_placeholder(tmp_path, data_path, video_path):
    """Issue 26 1.2: a v2.1 info.json using {chunk_index} crashed with KeyError; every placeholder
    lerobot's readers fill is filled, whatever the version."""
    eps = _episodes((4, 5, 3))
    root = fx.write_v21_dataset(tmp_path / "d", features=FEATS, episodes=eps, cameras=[CAM], fps=10,
                                data_path=data_path, video_path=video_path, chunks_size=2)
    with LeRobotSource(root) as src:
        for ep in src.episodes:
            assert src.data_file(ep).is_file() and src.video_path(ep, CAM).is_file()
            assert src.episode_columns(ep)["observation.state"].shape == (ep.length, 3)
            assert src.video(ep, CAM).probe().n_frames == ep.length
        assert src.data_file(2).parent.name in ("chunk-001", "1")  # episode 2 of chunks of 2


def test_v30_templates_with_any_known_placeholder(tmp_path):
    root = fx.write_v30_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10, episodes_per_file=1)
    info = json.loads((root / "meta/info.json").read_text())
    info["video_path"] = "videos/{video_key}/chunk-{episode_chunk:03d}/file-{file_index:03d}.mp4"  # episode_chunk = chunk_index in v3.0
    (root / "meta/info.json").write_text(json.dumps(info))
    with LeRobotSource(root) as src:
        assert [src.video_path(e, CAM).name for e in src.episodes] == ["file-000.mp4", "file-001.mp4", "file-002.mp4"]
        assert src.data_file(1).name == "file-001.parquet"


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
@pytest.mark.parametrize(("key", "template", "named"), [
    ("data_path", "data/{chunk_idx:03d}/episode_{episode_index:06d}.parquet", "{chunk_idx:03d}"),
    ("video_path", "videos/{camera}/episode_{episode_index:06d}.mp4", "{camera}"),
    ("data_path", "data/{}/x.parquet", "{}"),
])
def test_an_unknown_placeholder_is_a_named_error(tmp_path, version, key, template, named):
    write = fx.write_v21_dataset if version == "v2.1" else fx.write_v30_dataset
    root = write(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10)
    info = json.loads((root / "meta/info.json").read_text())
    info[key] = template
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(LeRobotSourceError) as err:
        LeRobotSource(root)
    msg = str(err.value)
    assert "meta/info.json" in msg and key in msg and named.split(":")[0].rstrip("}") in msg
    assert "not one lerobot's readers fill (known: chunk_index, episode_chunk, episode_index, file_index, video_key)" in msg


def test_fill_template_names_a_bad_format_spec():
    with pytest.raises(LeRobotSourceError, match=r"x: data_path 'd/\{chunk_index:zz\}': cannot be filled"):
        fill_template("d/{chunk_index:zz}", {"chunk_index": 1}, "x: data_path")


# -- feature metadata variants ----------------------------------------------------------------


@pytest.mark.parametrize("layout", [fx.VideoLayout(), fx.VideoLayout(info_key="video_info"), fx.VideoLayout("video_info", channel_first=True),
                                    fx.VideoLayout(channel_first=True)])
def test_video_feature_descriptions_in_every_form(tmp_path, layout):
    root = fx.write_v21_dataset(tmp_path / "d", features=FEATS, episodes=_episodes((3,)), cameras=[CAM], fps=10, video_size=(24, 40),
                                layout=layout, codec="mpeg4")
    with LeRobotSource(root) as src:
        assert src.video_shape(CAM) == (24, 40, 3)
        assert src.video_info(CAM)["video.codec"] == "mpeg4" and src.video_info(CAM)["video.fps"] == 10
        assert src.column_names(CAM) is None and src.video_keys == [CAM]
        p = src.video(0, CAM).probe()
        assert (p.n_frames, p.height, p.width) == (3, 24, 40)


# -- Git LFS pointers -------------------------------------------------------------------------


@pytest.mark.parametrize("where", [
    ["meta/tasks.jsonl"],
    ["data/chunk-000/episode_000001.parquet"],
    ["videos/chunk-000/observation.images.cam/episode_000002.mp4"],
    ["meta/info.json"],
    ["meta/episodes.jsonl", "meta/episodes_stats.jsonl", "data/chunk-000/episode_000000.parquet",
     "data/chunk-000/episode_000001.parquet", "videos/chunk-000/observation.images.cam/episode_000000.mp4"],
])
def test_lfs_pointers_anywhere_are_refused_before_anything_is_parsed(tmp_path, monkeypatch, where):
    """Issue 26 1.5: a clone without git-lfs failed ~50 s in with "invalid JSON"; any pointer file
    is found first (no parquet, JSON or mp4 is opened) and named with the fix."""
    root = fx.write_v21_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10)
    for i, rel in enumerate(where):
        (root / rel).write_text(POINTER.format(h=f"{i:064x}"))

    def parsed(*a, **k):
        raise AssertionError("a dataset file was parsed before the LFS check")

    monkeypatch.setattr(lr.pq, "read_table", parsed)
    monkeypatch.setattr(lr.json, "loads", parsed)
    with pytest.raises(LeRobotSourceError) as err:
        LeRobotSource(root)
    msg = str(err.value)
    assert f"{len(where)} file(s) are Git LFS pointer files" in msg and "git lfs install && git lfs pull" in msg
    assert Path(where[0]).name in msg


def test_lfs_pointers_in_an_archive_and_an_archive_that_is_one(tmp_path):
    root = fx.write_v21_dataset(tmp_path / "d", features=FEATS, episodes=_episodes(), cameras=[CAM], fps=10)
    (root / "data/chunk-000/episode_000002.parquet").write_text(POINTER.format(h="a" * 64))
    arc = fx.pack_tar_gz(root, tmp_path / "a.tar.gz")
    with pytest.raises(LeRobotSourceError, match=r"a\.tar\.gz:d: 1 file\(s\) are Git LFS pointer files, .*a\.tar\.gz:d/data/chunk-000/episode_000002\.parquet.*pack it again"):
        LeRobotSource(arc)
    pointer = tmp_path / "b.tar.gz"
    pointer.write_text(POINTER.format(h="b" * 64))
    with pytest.raises(LeRobotSourceError, match=r"b\.tar\.gz: 1 file\(s\) are Git LFS pointer files.*git lfs pull"):
        LeRobotSource(pointer)


def test_small_real_files_are_not_pointers(tmp_path):
    """A tasks.jsonl of a few bytes, an empty file or a text file mentioning git-lfs is content."""
    from rhinovla_data.sources.lfs import is_pointer

    (tmp_path / "a.jsonl").write_text('{"task_index": 0, "task": "x"}\n')
    (tmp_path / "b.json").write_text("")
    (tmp_path / "c.json").write_text('{"note": "version https://git-lfs.github.com/spec/v1"}')
    (tmp_path / "d.json").write_text(POINTER.format(h="c" * 64))
    assert [is_pointer(tmp_path / n) for n in ("a.jsonl", "b.json", "c.json", "d.json")] == [False, False, False, True]
