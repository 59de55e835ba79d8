"""`rhinovla-convert lerobot` on the variations real LeRobot releases publish (issue 26 section 1),
end to end on generated fixtures in each shape (converters/fixtures/lerobot.py):

- v3.0 episodes whose to_timestamp is the last frame's time convert whole (not quarantined);
- a v2.1 info.json with v3.0 placeholders, `video_info` and channel-first shapes, mpeg4 streams;
- features named `state` / `actions` / `image` (a mapping names any column and any video key);
- optional views whose mp4s are absent from every episode: left out with one warning; from some:
  those episodes quarantined naming the file; a required one absent everywhere: refused;
- rows recorded at another rate than declared: warned with the measured rate, or resampled;
- v3.0 mpeg4 / h264 views stored one episode per file: stream-copied like v2.1 views;
- a clone without git-lfs: refused with the fix, before anything is written.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from converters.fixtures import lerobot as fx
from rhinovla_cli.convert import main as convert_main
from rhinovla_data.contract.sidecar import read_sidecar
from rhinovla_data.sources.frames import VideoFile
from rhinovla_data.check.validate import validate_dataset

CAMS = ("observation.images.wrist", "observation.images.top")


def _mapping(tmp: Path, *, state="observation.state", action="action", views=CAMS, fps=10, required=(True, True), names=("a", "b", "c")) -> Path:
    doc = {
        "robot": "fixture_arm", "instance_id": 901, "converter": "lerobot", "slot_schema_version": 1, "fps": fps,
        "state": [{"name": "arm", "sources": [{"field": state, "names": list(names)}], "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"}],
        "action": [{"name": "arm", "sources": [{"field": action, "names": list(names)}], "slots": ["arm0_joint0", "arm0_joint1", "arm0_joint2"], "unit": "rad"}],
        "views": [{"camera": v.rsplit(".", 1)[-1], "source": v, "role": role, "modality": "rgb", "required": r}
                  for v, role, r in zip(views, ("wrist", "overhead"), required, strict=False)],
    }
    path = tmp / "fixture_arm.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def _feats(state="observation.state", action="action") -> dict:
    return {k: {"dtype": "float32", "shape": [3], "names": ["a", "b", "c"]} for k in (state, action)}


def _episodes(lengths, state="observation.state", action="action", **kw) -> list[fx.FixtureEpisode]:
    rng = np.random.default_rng(3)
    return [fx.FixtureEpisode(i, {state: rng.uniform(-1, 1, (n, 3)), action: rng.uniform(-1, 1, (n, 3))}, "fold it", **kw)
            for i, n in enumerate(lengths)]


def _convert(src: Path, mapping: Path, out: Path, *extra: str) -> int:
    return convert_main(["lerobot", str(src), "--robot", str(mapping), "--out", str(out), "--quiet", *extra])


def _state(out: Path) -> np.ndarray:
    t = pq.read_table(sorted((out / "data").glob("*/*.parquet"))[0]).to_pandas()
    return np.stack(t["observation.state"].to_numpy())


def _features(out: Path) -> dict:
    return json.loads((out / "meta/info.json").read_text())["features"]


@pytest.mark.parametrize("to_timestamp", ["last", "next"])
def test_v30_to_timestamp_at_the_last_frame_converts_every_episode(tmp_path, to_timestamp):
    eps = _episodes((12, 9, 14))
    src = fx.write_v30_dataset(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS, fps=10, to_timestamp=to_timestamp)
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path), out) == 0
    side = read_sidecar(out, episodes=True)
    assert [e["length"] for e in side["episodes"]] == [12, 9, 14]
    assert not (out / "meta" / "quarantine.json").exists() or json.loads((out / "meta" / "quarantine.json").read_text())["count"] == 0
    np.testing.assert_allclose(_state(out)[:, :3], np.concatenate([e.arrays["observation.state"] for e in eps]), atol=1e-6)
    assert validate_dataset(out).ok


def test_v21_with_v30_placeholders_video_info_and_channel_first_mpeg4(tmp_path):
    """The shape of bi_so101_cloth_v21 (WangzyNicole/Bimanual-Cloth-Manipulation@4c2af68): {chunk_index}
    in v2.1 templates, `video_info`, [3, H, W], mpeg4; its views are stream-copied."""
    eps = _episodes((8, 6))
    src = fx.write_v21_dataset(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS, fps=10, codec="mpeg4", chunks_size=25,
                               data_path="data/chunk-{chunk_index:03d}/episode_{episode_index:06d}.parquet",
                               video_path="videos/chunk-{chunk_index:03d}/{video_key}/episode_{episode_index:06d}.mp4",
                               layout=fx.VideoLayout("video_info", channel_first=True))
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path), out) == 0
    feats = _features(out)
    for key in ("observation.images.wrist_rgb", "observation.images.overhead_rgb"):
        assert feats[key]["shape"] == [48, 64, 3]
        assert feats[key]["info"]["video.codec"] == "mpeg4" and feats[key]["info"]["rhinovla.stream_copied"] is True
    assert validate_dataset(out).ok


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_features_named_state_actions_and_image(tmp_path, version):
    """Issue 26 1.3: a mapping names any column (`state`, `actions`) and any video key (`image`)."""
    eps = _episodes((7, 5), state="state", action="actions")
    write = fx.write_v21_dataset if version == "v2.1" else fx.write_v30_dataset
    src = write(tmp_path / "src", features=_feats("state", "actions"), episodes=eps, cameras=["image"], fps=10)
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, state="state", action="actions", views=("image",)), out) == 0
    np.testing.assert_allclose(_state(out)[:, :3], np.concatenate([e.arrays["state"] for e in eps]), atol=1e-6)
    assert "observation.images.wrist_rgb" in _features(out)


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_an_optional_view_absent_from_every_episode_is_left_out_with_one_warning(tmp_path, capsys, version):
    """Issue 26 1.4: a `required: false` view whose mp4s are in no episode (piper_act_v30's two AV1
    views) is left out with one warning; every episode converts."""
    eps = _episodes((6, 7, 5))
    if version == "v2.1":
        src = fx.write_v21_dataset(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS, fps=10, missing_videos={CAMS[1]: [0, 1, 2]})
    else:
        src = fx.write_v30_dataset(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS, fps=10, missing_videos=[CAMS[1]])
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, required=(True, False)), out) == 0
    err = capsys.readouterr().err
    dropped = [line for line in err.splitlines() if "observation.images.overhead_rgb" in line]
    assert len(dropped) == 1 and "is in none of the 3 episode(s): left out of the dataset" in dropped[0]
    assert read_sidecar(out, episodes=True)["episodes"][2]["length"] == 5
    assert [k for k in _features(out) if k.startswith("observation.images.")] == ["observation.images.wrist_rgb"]


def test_an_optional_view_absent_from_some_episodes_quarantines_those(tmp_path):
    eps = _episodes((6, 7, 5))
    src = fx.write_v21_dataset(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS, fps=10, missing_videos={CAMS[1]: [1]})
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, required=(True, False)), out) == 0
    q = json.loads((out / "meta" / "quarantine.json").read_text())
    assert q["count"] == 1 and q["episodes"][0]["episode"].endswith("episode_000001")
    assert "observation.images.top/episode_000001.mp4: file not found: observation.images.top of episode 1 (optional view, but other episodes" in q["episodes"][0]["reasons"][0]


def test_a_required_view_absent_from_every_episode_is_refused_before_writing(tmp_path, capsys):
    src = fx.write_v30_dataset(tmp_path / "src", features=_feats(), episodes=_episodes((6, 5)), cameras=CAMS, fps=10, missing_videos=[CAMS[1]])
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path), out) == 2
    err = capsys.readouterr().err
    assert "view observation.images.overhead_rgb (camera top) is required by fixture_arm.yaml, but none of the 2 episode(s) has its video file" in err
    assert "mark the view `required: false`" in err and not out.exists()


RECORDED = 18.6  # Hz, while 20 fps is declared: bi_so101_cloth_v21's rate


def _recorded_episodes(lengths=(30, 24)) -> list[fx.FixtureEpisode]:
    eps = _episodes(lengths)
    return [fx.FixtureEpisode(e.index, e.arrays, e.task, timestamps=np.arange(e.length) / RECORDED) for e in eps]


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_recorded_timing_is_warned_never_silently_re_timed(tmp_path, version):
    """Issue 26 1.6: every row is written (re-timed to frame_index / fps) with a warning giving the
    measured rate; the sidecar records it."""
    eps = _recorded_episodes()
    write = fx.write_v21_dataset if version == "v2.1" else fx.write_v30_dataset
    src = write(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS[:1], fps=20)
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, views=CAMS[:1], fps=20), out) == 0
    side = read_sidecar(out, episodes=True)
    ep = side["episodes"][0]
    assert ep["length"] == 30
    assert any("recorded at 18.60 Hz" in w and "declares 20 fps" in w and "re-timed" in w and "--resample" in w for w in ep["warnings"])
    timing = ep["metadata"]["recorded_timing"]
    assert timing["resampled"] is False and timing["measured_fps"] == pytest.approx(RECORDED, abs=0.01)
    np.testing.assert_allclose(_state(out)[:30, :3], eps[0].arrays["observation.state"], atol=1e-6)


def _row_color(key, cameras, episode, row):  # far apart per row: the re-encoded output still names its source row
    return (90, 10 + 16 * (row % 15), 40 + 60 * (row // 15))


@pytest.mark.parametrize("version", ["v2.1", "v3.0"])
def test_resample_puts_recorded_rows_on_the_declared_grid_by_nearest_row(tmp_path, version):
    eps = _recorded_episodes()
    write = fx.write_v21_dataset if version == "v2.1" else fx.write_v30_dataset
    src = write(tmp_path / "src", features=_feats(), episodes=eps, cameras=CAMS[:1], fps=20, color=_row_color)
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, views=CAMS[:1], fps=20), out, "--resample") == 0
    side = read_sidecar(out, episodes=True)
    t = np.arange(30) / RECORDED
    n = int(np.floor(t[-1] * 20 + 1e-9)) + 1
    rows = np.abs(np.arange(n)[:, None] / 20 - t[None, :]).argmin(1)
    assert side["episodes"][0]["length"] == n > 30
    assert side["episodes"][0]["metadata"]["recorded_timing"]["resampled"] is True
    assert any("resampled onto the 20 fps grid by nearest recorded row: 30 rows -> " in w for w in side["episodes"][0]["warnings"])
    np.testing.assert_allclose(_state(out)[:n, :3], eps[0].arrays["observation.state"][rows], atol=1e-6)
    # the video follows the same rows: output frame k shows source frame rows[k]
    path = sorted((out / "videos" / "observation.images.wrist_rgb").glob("*/*.mp4"))[0]
    shown = [np.median(f.reshape(-1, 3), axis=0)[1:] for f in VideoFile(str(path)).frames()][:n]
    palette = np.array([_row_color(None, None, 0, r)[1:] for r in range(30)], float)
    named = [int(np.abs(palette - c).sum(1).argmin()) for c in shown]
    assert named == rows.tolist()
    assert validate_dataset(out).ok


@pytest.mark.parametrize("codec", ["libx264", "mpeg4"])
def test_v30_views_stored_one_episode_per_file_are_stream_copied(tmp_path, codec):
    """Issue 26 1.7: a v3.0 mpeg4 / h264 view whose mp4 holds one episode is copied, not re-encoded
    to AV1; a shared mp4 is cut (encoded)."""
    eps = _episodes((8, 6, 7))
    one = fx.write_v30_dataset(tmp_path / "one", features=_feats(), episodes=eps, cameras=CAMS[:1], fps=10, codec=codec, episodes_per_file=1)
    shared = fx.write_v30_dataset(tmp_path / "shared", features=_feats(), episodes=eps, cameras=CAMS[:1], fps=10, codec=codec)
    for src, copied in ((one, True), (shared, False)):
        out = tmp_path / f"out_{src.name}"
        assert _convert(src, _mapping(tmp_path, views=CAMS[:1]), out) == 0
        info = _features(out)["observation.images.wrist_rgb"]["info"]
        assert bool(info.get("rhinovla.stream_copied")) is copied
        assert info["video.codec"] == (fx.CODEC_NAMES[codec] if copied else "av1")
        assert validate_dataset(out).ok


def test_a_clone_without_git_lfs_is_refused_with_the_fix(tmp_path, capsys):
    src = fx.write_v21_dataset(tmp_path / "src", features=_feats(), episodes=_episodes((5, 6)), cameras=CAMS[:1], fps=10)
    for rel in ("meta/tasks.jsonl", "meta/episodes.jsonl", "data/chunk-000/episode_000000.parquet"):
        (src / rel).write_text("version https://git-lfs.github.com/spec/v1\noid sha256:" + "0" * 64 + "\nsize 582\n")
    out = tmp_path / "out"
    assert _convert(src, _mapping(tmp_path, views=CAMS[:1]), out) == 2
    err = capsys.readouterr().err
    assert "cannot be read, so nothing was written" in err and "3 file(s) are Git LFS pointer files" in err and "git lfs pull" in err
    assert not out.exists()


@pytest.mark.parametrize(("resample", "hint"), [(None, False), (False, True)])
def test_the_timing_warning_names_resample_only_where_a_family_offers_it(tmp_path, resample, hint):
    """agibot-g2 (cut recordings, no --resample) gets the warning without the flag; lerobot / galbot name it."""
    import contextlib

    from rhinovla_data.contract.mapping import get_robot_mapping
    from rhinovla_data.write.lerobot_ingest import load_episode, open_archives

    src = fx.write_v21_dataset(tmp_path / "src", features=_feats(), episodes=_recorded_episodes((20,)), fps=20)
    mapping = get_robot_mapping(str(_mapping(tmp_path, views=(), fps=20)))
    with contextlib.ExitStack() as stack:
        archives, refs, _ = open_archives(src, mapping, stack)
        ep = load_episode(archives[0], refs[0], mapping, resample=resample)
    [w] = [w for w in ep.warnings if "recorded at" in w]
    assert ("--resample" in w) is hint and ep.n_frames == 20
