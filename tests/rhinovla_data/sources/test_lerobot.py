"""LeRobotSource: LeRobot v2.1 (hand-written fixtures) and v3.0 (the real so101 dataset) read as sources."""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import numpy as np
import pytest

from converters.fixtures.lerobot import FixtureEpisode, default_color, pack_tar_gz, write_v21_dataset
from rhinovla_data.sources.frames import VideoFile
from rhinovla_data.sources.lerobot import LeRobotSource, LeRobotSourceError, VideoSegment

REAL = Path(__file__).resolve().parents[4] / "shared" / "data" / "real"
SO101 = REAL / "lerobot_v30_so101"


# -- the real v3.0 dataset ----------------------------------------------------------------


@pytest.fixture(scope="module")
def so101():
    if not (SO101 / "meta" / "info.json").is_file():
        pytest.skip(f"{SO101} not present")
    with LeRobotSource(SO101) as src:
        yield src


def test_real_v30_metadata(so101):
    assert so101.version == "v3.0" and so101.fps == 30 and so101.robot_type == "so101_follower"
    assert [e.index for e in so101.episodes] == list(range(6))
    assert sum(e.length for e in so101.episodes) == 1782
    assert all(e.tasks == ("pick and place",) for e in so101.episodes)
    assert so101.video_keys == ["observation.images.wrist"]
    # names given as {"motors": [...]}
    assert so101.column_names("observation.state") == [f"j{i}" for i in range(6)]
    assert so101.column_names("observation.images.wrist") is None
    assert so101.subfield_columns("observation.state", "arm") is None  # no field_descriptions


def test_real_v30_episode_columns(so101):
    total = 0
    for ep in so101.episodes:
        cols = so101.episode_columns(ep)
        assert cols["observation.state"].shape == (ep.length, 6) and cols["observation.state"].dtype == np.float32
        assert cols["action"].shape == (ep.length, 6)
        np.testing.assert_array_equal(cols["frame_index"], np.arange(ep.length))
        assert (cols["episode_index"] == ep.index).all()
        np.testing.assert_array_equal(cols["index"], np.arange(total, total + ep.length))
        total += ep.length
    assert total == 1782


def test_real_v30_video_segments_decode_exactly_each_episode(so101):
    counts, firsts = [], []
    for ep in so101.episodes:
        seg = so101.video(ep, "observation.images.wrist")
        assert isinstance(seg, VideoSegment)
        p = seg.probe()
        assert (p.n_frames, p.height, p.width, p.channels) == (ep.length, 360, 640, 3)
        frames = seg.frames()
        first = next(frames)
        counts.append(1 + sum(1 for _ in frames))
        firsts.append(first)
    assert counts == [e.length for e in so101.episodes]
    # the segment of episode 1 starts at the shared file's frame 383 (seeking lands on it exactly)
    whole = VideoFile(str(so101.video_path(1, "observation.images.wrist"))).frames()
    for _ in range(so101.episode(0).length):
        next(whole)
    np.testing.assert_array_equal(next(whole), firsts[1])


# -- v2.1 fixtures ------------------------------------------------------------------------


def _robocoin_like(tmp: Path) -> tuple[Path, list[FixtureEpisode]]:
    """A Galbot RoboCOIN-like tree (21-D state, 16-D action, one camera): the generator is generic."""
    rng = np.random.default_rng(0)
    names = [f"s{i}" for i in range(21)]
    features = {
        "observation.state": {"dtype": "float32", "shape": [21], "names": names},
        "action": {"dtype": "float32", "shape": [16], "names": {"motors": [f"a{i}" for i in range(16)]}},
    }
    eps = [
        FixtureEpisode(i, {"observation.state": rng.normal(size=(n, 21)), "action": rng.normal(size=(n, 16))}, task)
        for i, (n, task) in enumerate([(7, "fold the towel"), (5, "open the drawer"), (6, "fold the towel")])
    ]
    root = write_v21_dataset(tmp / "robocoin", features=features, episodes=eps, cameras=["observation.images.cam_front_head_rgb"], robot_type="galbot_g1")
    return root, eps


def test_v21_layout_columns_tasks_and_videos(tmp_path):
    root, eps = _robocoin_like(tmp_path)
    assert (root / "data/chunk-000/episode_000001.parquet").is_file()
    assert (root / "videos/chunk-000/observation.images.cam_front_head_rgb/episode_000002.mp4").is_file()
    for f in ("episodes.jsonl", "tasks.jsonl", "episodes_stats.jsonl"):
        assert (root / "meta" / f).is_file()
    with LeRobotSource(root) as src:
        assert src.version == "v2.1" and src.robot_type == "galbot_g1" and src.fps == 30
        assert src.tasks == {0: "fold the towel", 1: "open the drawer"}
        assert [(e.index, e.length, e.tasks) for e in src.episodes] == [(0, 7, ("fold the towel",)), (1, 5, ("open the drawer",)), (2, 6, ("fold the towel",))]
        assert src.column_names("observation.state") == [f"s{i}" for i in range(21)]
        assert src.column_names("action") == [f"a{i}" for i in range(16)]
        cols = src.episode_columns(1)
        np.testing.assert_array_equal(cols["observation.state"], eps[1].arrays["observation.state"].astype(np.float32))
        np.testing.assert_array_equal(cols["action"], eps[1].arrays["action"].astype(np.float32))
        assert cols["task_index"].tolist() == [1] * 5 and cols["index"].tolist() == list(range(7, 12))
        key = "observation.images.cam_front_head_rgb"
        video = src.video(2, key)
        assert isinstance(video, VideoFile) and video.probe().n_frames == 6
        frames = list(video.frames())
        assert len(frames) == 6
        want = np.array(default_color(key, [key], 2, 4), dtype=np.float64)
        assert np.abs(frames[4].reshape(-1, 3).mean(0) - want).max() < 4


# Sub-field layouts: (name, width) in column order; names per column where a style carries them.
PARTS = (("state/head/position", 3), ("state/joint/position", 14), ("state/left_effector/position", 1), ("state/waist/position", 5))


def _described(tmp_path, descriptions, *, place: str = "feature", names=None) -> Path:
    width = sum(k for _, k in PARTS)
    ft = {"dtype": "float32", "shape": [width], "names": names}
    info_extra = None
    if place == "feature":
        ft["field_descriptions"] = descriptions
    else:
        info_extra = {"field_descriptions": {"observation.state": descriptions}}
    ep = FixtureEpisode(0, {"observation.state": np.zeros((3, width), np.float32)}, "t")
    return write_v21_dataset(tmp_path / "ds", features={"observation.state": ft}, episodes=[ep], info_extra=info_extra)


def _positions() -> dict[str, list[int]]:
    out, at = {}, 0
    for name, k in PARTS:
        out[name] = list(range(at, at + k))
        at += k
    return out


COLUMN_NAMES = {name: [f"{name.split('/')[1]}_{j}" for j in range(k)] for name, k in PARTS}
STYLES = {
    # the release's form (AgibotTech/genie_sim@10e391a7:scripts/convert_agibot_to_lerobot.py)
    "release": lambda: {n: {"description": "", "dimensions": len(i), "indices": i} for n, i in _positions().items()},
    "start_end": lambda: {n: {"start": i[0], "end": i[-1] + 1} for n, i in _positions().items()},
    "bare_list": lambda: dict(_positions()),
    "list_of_entries": lambda: [{"name": n, "indices": i, "names": COLUMN_NAMES[n]} for n, i in _positions().items()],
}


@pytest.mark.parametrize("place", ["feature", "top_level"])
@pytest.mark.parametrize("style", sorted(STYLES))
def test_field_descriptions_forms_give_the_same_sub_fields(tmp_path, style, place):
    root = _described(tmp_path, STYLES[style](), place=place)
    with LeRobotSource(root) as src:
        assert set(src.field_descriptions("observation.state")) == {n for n, _ in PARTS}
        for name, idx in _positions().items():
            assert src.subfield_columns("observation.state", name) == idx
        assert src.subfield_columns("observation.state", "state/robot/position") is None
        if style == "list_of_entries":
            assert src.subfield_column_names("observation.state", "state/joint/position") == COLUMN_NAMES["state/joint/position"]


def test_release_parts_with_zero_dimensions_count_as_absent(tmp_path):
    fd = STYLES["release"]()
    fd["state/robot/position"] = {"description": "", "dimensions": 0, "indices": []}
    with LeRobotSource(_described(tmp_path, fd)) as src:
        assert src.subfield_columns("observation.state", "state/robot/position") is None
        assert src.subfield_columns("observation.state", "state/joint/position") == list(range(3, 17))


@pytest.mark.parametrize(
    "names",
    [
        [[f"c{i}" for i in range(23)]],  # Unitree's v2.1 info.json: names nested in a list
        {"motors": [f"c{i}" for i in range(23)]},  # lerobot's v1 -> v2 conversion (ALOHA)
        [f"c{i}" for i in range(23)],  # lerobot 0.6 hw_to_dataset_features
    ],
    ids=["nested", "motors", "flat"],
)
def test_column_names_in_every_form_releases_write(tmp_path, names):
    with LeRobotSource(_described(tmp_path, STYLES["release"](), names=names)) as src:
        assert src.column_names("observation.state") == [f"c{i}" for i in range(23)]
        assert src.subfield_column_names("observation.state", "state/head/position") == ["c0", "c1", "c2"]


def test_malformed_field_descriptions_name_info_json(tmp_path):
    fd = STYLES["release"]()
    fd["state/head/position"] = {"indices": [0, 1, 99]}
    with LeRobotSource(_described(tmp_path, fd)) as src:
        with pytest.raises(LeRobotSourceError, match=r"ds/meta/info.json: field_descriptions of observation.state\['state/head/position'\]: index 99 outside"):
            src.field_descriptions("observation.state")
    fd = STYLES["release"]()
    fd["state/head/position"] = {"dimensions": 2, "indices": [0, 1, 2]}
    with LeRobotSource(_described(tmp_path / "b", fd)) as src:
        with pytest.raises(LeRobotSourceError, match=r"dimensions 2 but 3 indices"):
            src.field_descriptions("observation.state")


def test_tar_gz_archive_is_extracted_and_cleaned_up(tmp_path):
    root, eps = _robocoin_like(tmp_path)
    archive = pack_tar_gz(root, tmp_path / "robocoin_part1.tar.gz")
    src = LeRobotSource(archive)
    assert src.name == "robocoin_part1" and src.version == "v2.1" and len(src.episodes) == 3
    assert src.info_path == f"{archive}:robocoin/meta/info.json"
    np.testing.assert_array_equal(src.episode_columns(0)["action"], eps[0].arrays["action"].astype(np.float32))
    assert src.video(0, "observation.images.cam_front_head_rgb").probe().n_frames == 7
    extracted = src.root
    assert extracted.is_dir()
    src.close()
    assert not extracted.exists()


def _tar_with(path: Path, member: tarfile.TarInfo, data: bytes = b"") -> Path:
    with tarfile.open(path, "w:gz") as tar:
        tar.addfile(member, io.BytesIO(data) if data else None)
    return path


def test_unsafe_archive_members_are_refused(tmp_path):
    evil = tarfile.TarInfo("../evil.txt")
    evil.size = 3
    with pytest.raises(LeRobotSourceError, match="unsafe member '../evil.txt'"):
        LeRobotSource(_tar_with(tmp_path / "a.tar.gz", evil, b"bad"))
    link = tarfile.TarInfo("ds/meta/info.json")
    link.type, link.linkname = tarfile.SYMTYPE, "/etc/passwd"
    with pytest.raises(LeRobotSourceError, match="links and device files are refused"):
        LeRobotSource(_tar_with(tmp_path / "b.tar.gz", link))
    assert not (tmp_path / "evil.txt").exists()
    (tmp_path / "c.tar.gz").write_bytes(b"not a tar")
    with pytest.raises(LeRobotSourceError, match="unreadable archive"):
        LeRobotSource(tmp_path / "c.tar.gz")


def test_a_file_given_twice_in_an_archive_is_refused(tmp_path):
    """Issue 17 item 7: tar keeps both copies and extraction silently uses the second."""
    root, _ = _robocoin_like(tmp_path)
    archive = tmp_path / "dup.tar.gz"
    with tarfile.open(archive, "w:gz") as tar:
        tar.add(root, arcname="robocoin")
        tar.add(root / "data/chunk-000/episode_000001.parquet", arcname="robocoin/data/chunk-000/episode_000000.parquet")
    with pytest.raises(LeRobotSourceError, match=r"dup.tar.gz: member 'robocoin/data/chunk-000/episode_000000.parquet' appears twice"):
        LeRobotSource(archive)


def test_archive_extraction_is_capped_and_only_takes_dataset_files(tmp_path, monkeypatch):
    """Issue 17 item 8: a small tar.gz declaring a huge member is refused before a byte is written;
    members a dataset never reads stay packed."""
    import rhinovla_data.sources.lerobot as lr

    root, _ = _robocoin_like(tmp_path)
    (root / "README.txt").write_text("not read")
    ok = pack_tar_gz(root, tmp_path / "ok.tar.gz")
    with LeRobotSource(ok) as src:
        assert not (src.root / "README.txt").exists() and (src.root / "meta/info.json").is_file()
    bomb = tmp_path / "bomb.tar.gz"
    with tarfile.open(bomb, "w:gz") as tar:
        tar.add(root, arcname="robocoin")
        zeros = tarfile.TarInfo("robocoin/data/chunk-000/episode_000009.parquet")
        zeros.size = 8 << 20
        tar.addfile(zeros, io.BytesIO(bytes(zeros.size)))
    monkeypatch.setattr(lr, "MIN_EXTRACT_CAP", 1 << 20)  # the real floor is 256 MiB; the rule is the same
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    with pytest.raises(LeRobotSourceError, match=r"bomb.tar.gz: members declare 8 MiB, over the cap of \d+ MiB \(100x the 0.\d MiB archive"):
        lr.safe_extract(bomb, scratch)
    assert not any(scratch.iterdir())


def test_a_v21_data_file_holding_another_episode_is_refused(tmp_path):
    """Issue 17 item 7: a copy of episode 0's parquet under episode 1's name would hold episode 0 twice."""
    root, _ = _robocoin_like(tmp_path)
    data = root / "data/chunk-000"
    (data / "episode_000001.parquet").write_bytes((data / "episode_000000.parquet").read_bytes())
    with LeRobotSource(root) as src:
        src.episode_columns(0)
        with pytest.raises(LeRobotSourceError, match=r"episode_000001.parquet: episode_index column holds 0, the file is episode 1's"):
            src.episode_columns(1)


def test_unsupported_version_is_refused(tmp_path):
    (tmp_path / "ds/meta").mkdir(parents=True)
    (tmp_path / "ds/meta/info.json").write_text(json.dumps({"codebase_version": "v1.6", "fps": 30, "features": {}, "data_path": "x"}))
    with pytest.raises(LeRobotSourceError, match="codebase_version 'v1.6' not supported"):
        LeRobotSource(tmp_path / "ds")
