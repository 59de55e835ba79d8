"""The file-level writer (write/file_writer.py) against lerobot's own writer on the same episodes.

Episodes of 10, 1, 5, 2 and 12 frames (the 1- and 2-frame ones are issue 17 item 3: they used to
crash lerobot's concatenation and its episode-stats table), three stream-copied colour views and
one encoded depth view.
"""

from __future__ import annotations

import json
import shutil

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.check.validate import validate_dataset
from rhinovla_data.write.shards import RunOptions

LENGTHS = [10, 1, 5, 2, 12]
EPISODES = [small_episode(8100 + i, n_frames=n) for i, n in enumerate(LENGTHS)]


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("writers")
    raw = write_raw_tree(base / "raw", EPISODES)
    out = {}
    for writer in ("lerobot", "file"):
        summary = convert(raw, base / writer, options=RunOptions(progress=False, writer=writer))
        assert summary.episodes == len(EPISODES) and not summary.quarantined, (writer, summary.quarantined)
        out[writer] = base / writer
    return raw, out["lerobot"], out["file"]


def files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def decode_all(path):
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        fmt = "gray16le" if "gray" in s.codec_context.pix_fmt or s.codec_context.pix_fmt.startswith("yuv420p12") else "rgb24"
        return [(f.time, f.to_ndarray()) for f in c.decode(s)], fmt


def test_both_writers_give_the_same_files_info_parquet_columns_and_stats(pair):
    _, ref, ours = pair
    assert files(ours) == files(ref)
    assert json.loads((ours / "meta/info.json").read_text()) == json.loads((ref / "meta/info.json").read_text())
    for rel in files(ref):
        if not rel.endswith(".parquet"):
            continue
        a, b = pq.read_table(ref / rel), pq.read_table(ours / rel)
        assert a.schema == b.schema and a.schema.metadata == b.schema.metadata, rel
        for name in a.column_names:  # data: every column; meta/episodes: from/to timestamps, chunk/file indices, stats
            assert a.column(name).to_pylist() == b.column(name).to_pylist(), f"{rel}: column {name}"
    sa, sb = (json.loads((r / "meta/stats.json").read_text()) for r in (ref, ours))
    assert sa.keys() == sb.keys()
    for feature, block in sa.items():
        for stat, value in block.items():
            np.testing.assert_allclose(np.asarray(sb[feature][stat], float), np.asarray(value, float), rtol=1e-12, err_msg=f"{feature} {stat}")


def test_every_decoded_frame_and_timestamp_is_the_same(pair):
    _, ref, ours = pair
    for rel in (r for r in files(ref) if r.endswith(".mp4")):
        (a, _), (b, _) = decode_all(ref / rel), decode_all(ours / rel)
        assert len(a) == len(b) == sum(LENGTHS), rel
        for k, ((ta, fa), (tb, fb)) in enumerate(zip(a, b, strict=True)):
            assert ta == tb, f"{rel} frame {k}"
            np.testing.assert_array_equal(fa, fb, err_msg=f"{rel} frame {k}")


def test_stream_copied_frames_are_the_source_frames_pixel_for_pixel(pair):
    raw, _, ours = pair
    ds = LeRobotDataset("rhinovla/file", root=ours, video_backend="pyav")
    assert ds.num_episodes == len(EPISODES) and ds.num_frames == sum(LENGTHS)
    for i, ep in enumerate(EPISODES):
        src, _ = decode_all(raw / f"observations/327/{ep.episode_id}/videos/hand_left_color.mp4")
        meta = ds.meta.episodes[i]
        for k in sorted({0, ep.n_frames // 2, ep.n_frames - 1}):
            item = ds[meta["dataset_from_index"] + k]
            got = (item["observation.images.left_wrist_rgb"] * 255).round().byte().permute(1, 2, 0).numpy()
            with av.open(str(raw / f"observations/327/{ep.episode_id}/videos/hand_left_color.mp4")) as c:
                want = [f.to_ndarray(format="rgb24") for f in c.decode(c.streams.video[0])][k]
            np.testing.assert_array_equal(got, want, err_msg=f"episode {i} frame {k}")
            assert int(item["episode_index"]) == i and int(item["frame_index"]) == k


def test_the_output_validates_and_lerobots_edit_tools_work_on_it(pair, tmp_path):
    from lerobot.datasets.dataset_tools import delete_episodes, split_dataset

    _, _, ours = pair
    report = validate_dataset(ours)
    assert report.ok, report.format()
    ds = LeRobotDataset("rhinovla/file", root=ours, video_backend="pyav")
    cut = delete_episodes(ds, [1, 3], output_dir=tmp_path / "cut", repo_id="rhinovla/cut")
    assert cut.num_episodes == 3 and cut.num_frames == 10 + 5 + 12
    parts = split_dataset(ds, {"a": [0, 1], "b": [2, 3, 4]}, output_dir=tmp_path / "split")
    assert parts["a"].num_frames == 11 and parts["b"].num_frames == 19
    last = parts["b"][parts["b"].num_frames - 1]
    assert int(last["frame_index"]) == 11


def test_the_lerobot_writer_stays_selectable_and_unknown_writers_are_refused(tmp_path):
    from rhinovla_data.contract.errors import RhinoVLAError
    from rhinovla_data.contract.mapping import get_robot_mapping
    from rhinovla_data.write.writer import SlotDatasetWriter

    with pytest.raises(RhinoVLAError, match="unknown writer 'fast'; known: file, lerobot"):
        SlotDatasetWriter(tmp_path / "x", get_robot_mapping("agibot_g1"), engine="fast")


def test_shards_merge_with_their_videos_placed_not_rewritten(pair, tmp_path, monkeypatch):
    import av as pyav

    from rhinovla_data.write.merge import merge_shards

    raw, _, ours = pair

    def no_mux(path, mode="r", *args, **kwargs):
        assert "w" not in mode, f"the merge wrote {path}"
        return opened(path, mode, *args, **kwargs)

    opened = pyav.open
    # placed: the merged file is the shard's file itself (a hard link), episode timestamps unchanged
    shard = tmp_path / "shard"
    shutil.copytree(ours, shard)
    with monkeypatch.context() as mp:
        mp.setattr(pyav, "open", no_mux)
        merge_shards([ours, shard], tmp_path / "placed", "rhinovla/placed")
    key = "observation.images.head_rgb"
    assert (tmp_path / "placed" / f"videos/{key}/chunk-000/file-001.mp4").stat().st_ino == (shard / f"videos/{key}/chunk-000/file-000.mp4").stat().st_ino
    # a sharded run (3 shards) gives the single run's frames and columns
    convert(raw, tmp_path / "sharded", options=RunOptions(progress=False, shard_size=2))
    a, b = (LeRobotDataset(f"rhinovla/{r.name}", root=r, video_backend="pyav") for r in (ours, tmp_path / "sharded"))
    assert b.num_episodes == a.num_episodes and b.num_frames == a.num_frames
    for i in range(a.num_frames):
        x, y = a[i], b[i]
        for k in x:
            if hasattr(x[k], "shape"):
                assert (x[k] == y[k]).all(), f"frame {i} {k}"
    assert validate_dataset(tmp_path / "sharded").ok


def test_copied_view_image_stats_are_exact_and_agree_with_lerobots_running_estimate():
    from lerobot.datasets.compute_stats import RunningQuantileStats

    from rhinovla_data.write.image_stats import Uint8ChannelStats

    rng = np.random.default_rng(0)
    frames = [np.clip(rng.normal([40, 120, 200], [3, 50, 20], (30, 40, 3)), 0, 255).astype(np.uint8) for _ in range(6)]
    ours, theirs = Uint8ChannelStats(), RunningQuantileStats()
    for f in frames:
        ours.update(f)
        theirs.update(f.reshape(-1, 3))
    got, approx = ours.get_statistics(), theirs.get_statistics()
    pixels = np.concatenate([f.reshape(-1, 3) for f in frames]).astype(np.float64)
    np.testing.assert_array_equal(got["min"], pixels.min(0))
    np.testing.assert_array_equal(got["max"], pixels.max(0))
    np.testing.assert_allclose(got["mean"], pixels.mean(0), rtol=1e-12)
    np.testing.assert_allclose(got["std"], pixels.std(0), rtol=1e-9)
    assert got["count"].tolist() == approx["count"].tolist() == [len(pixels)]
    for q in (0.01, 0.10, 0.50, 0.90, 0.99):
        key = f"q{int(q * 100):02d}"
        np.testing.assert_array_equal(got[key], np.quantile(pixels, q, axis=0, method="inverted_cdf"), err_msg=key)
        np.testing.assert_allclose(got[key], approx[key], atol=1.0, err_msg=key)


def test_small_file_limits_roll_over_to_new_files_and_chunks_as_lerobot_does(pair, tmp_path, monkeypatch):
    from rhinovla_data.write import lerobot_format  # the file-level writer's copy of lerobot's defaults

    raw, _, ours = pair
    monkeypatch.setattr(lerobot_format, "DEFAULT_CHUNK_SIZE", 2)
    monkeypatch.setattr(lerobot_format, "DEFAULT_DATA_FILE_SIZE_IN_MB", 0.01)
    monkeypatch.setattr(lerobot_format, "DEFAULT_VIDEO_FILE_SIZE_IN_MB", 0.001)
    out = tmp_path / "small_files"
    convert(raw, out, options=RunOptions(progress=False, shard_size=100))
    info = json.loads((out / "meta/info.json").read_text())
    assert (info["chunks_size"], info["data_files_size_in_mb"], info["video_files_size_in_mb"]) == (2, 0.01, 0.001)
    key = "observation.images.head_rgb"
    videos = sorted((out / "videos" / key).glob("chunk-*/file-*.mp4"))
    data = sorted((out / "data").glob("chunk-*/file-*.parquet"))
    assert len(videos) > 2 and len(data) > 1 and (out / f"videos/{key}/chunk-001").is_dir()  # files rolled over, chunks too
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    for e in eps:  # an mp4 holds more than one episode only while under the size limit
        same = [x for x in eps if (x[f"videos/{key}/chunk_index"], x[f"videos/{key}/file_index"]) == (e[f"videos/{key}/chunk_index"], e[f"videos/{key}/file_index"])]
        path = out / f"videos/{key}/chunk-{e[f'videos/{key}/chunk_index']:03d}/file-{e[f'videos/{key}/file_index']:03d}.mp4"
        assert len(same) == 1 or path.stat().st_size < 0.001 * 1024**2
    a, b = (LeRobotDataset(f"rhinovla/{r.name}", root=r, video_backend="pyav") for r in (ours, out))
    assert b.num_frames == a.num_frames
    for i in range(a.num_frames):
        x, y = a[i], b[i]
        for k in x:
            if hasattr(x[k], "shape"):
                assert (x[k] == y[k]).all(), f"frame {i} {k}"
    assert validate_dataset(out).ok


def _video(path, size, pix_fmt="yuv420p", n=6, seed=1):
    height, width = size
    rng = np.random.default_rng(seed)
    with av.open(str(path), "w") as out:
        s = out.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = width - width % 2, height - height % 2, pix_fmt
        for i in range(n):
            img = np.clip(rng.normal(128, 60, (s.height, s.width, 3)) + i * 10, 0, 255).astype(np.uint8)
            for p in s.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
                out.mux(p)
        for p in s.encode():
            out.mux(p)
    return path


@pytest.mark.parametrize("size", [(480, 640), (481, 646), (320, 240), (96, 128), (720, 1280), (540, 960), (400, 750), (1080, 1920)])
def test_the_kept_pixel_conversion_equals_lerobots_full_decode_pixel_for_pixel(tmp_path, size):
    """DownsampledRGB converts only the pixels lerobot keeps, batches of frames at once; every kept
    pixel equals PyAV's full rgb24 conversion, downsampled as lerobot does, in frame order."""
    from rhinovla_data.write.image_stats import DownsampledRGB

    path = _video(tmp_path / "v.mp4", size, n=11)
    with av.open(str(path)) as c:
        frames = list(c.decode(c.streams.video[0]))
    want = np.stack([DownsampledRGB.full(f).transpose(1, 2, 0) for f in frames])  # (N, h, w, 3)
    got: list[np.ndarray] = []
    sample = DownsampledRGB(lambda image: got.append(image[..., :3].copy()), batch=4)  # 11 frames: batches of 4, 4 and 3
    for frame in frames:
        sample.add(frame)
    sample.flush()
    h = want.shape[1]
    assert [g.shape[0] // h for g in got] == [4, 4, 3]
    np.testing.assert_array_equal(np.concatenate(got).reshape(want.shape), want)
    assert sample._exact is (max(size) >= 300)  # the kept-pixel path is taken wherever lerobot downsamples


def test_the_kept_pixel_conversion_follows_a_change_of_frame_kind(tmp_path):
    """Frames of another size or pixel format start a new batch: each batch holds one kind, in order,
    and a pixel format other than 4:2:0 takes the full conversion."""
    from rhinovla_data.write.image_stats import DownsampledRGB

    kinds = [((480, 640), "yuv420p"), ((360, 480), "yuv420p"), ((480, 640), "yuv444p")]
    frames = []
    for i, (size, fmt) in enumerate(kinds):
        with av.open(str(_video(tmp_path / f"v{i}.mp4", size, fmt, n=3, seed=i))) as c:
            frames += [f for f in c.decode(c.streams.video[0])]
    got: list[np.ndarray] = []
    sample = DownsampledRGB(lambda image: got.append(image[..., :3].copy()), batch=8)
    for frame in frames:
        sample.add(frame)
    sample.flush()
    assert len(got) == 3
    for k, batch in enumerate(got):
        want = np.concatenate([DownsampledRGB.full(f).transpose(1, 2, 0) for f in frames[3 * k : 3 * k + 3]])
        np.testing.assert_array_equal(batch, want)
    assert sample._exact is False  # the last kind, 4:4:4, was converted in full


@pytest.mark.parametrize("held", [True, False], ids=["held", "past-the-cap"])
def test_the_sidecar_statistics_fed_while_writing_equal_those_of_the_written_files(pair, tmp_path, monkeypatch, held):
    """The writer's masked statistics (pass 1 per episode as it is added; the order statistics from
    the episodes it holds, or past HELD_BYTES from passes over its files) are, to the bit, what
    dataset_norm_stats computes from the finished files: the sidecar and meta/stats.json."""
    import rhinovla_data.check.stats as stats

    raw, _, ours = pair
    if not held:
        monkeypatch.setattr(stats, "HELD_BYTES", 10_000)  # 720 bytes a frame: the first 3 episodes fit, the 4th does not
        finished = []
        monkeypatch.setattr(stats.WrittenStats, "stats", lambda self, root, _f=stats.WrittenStats.stats: finished.append(self.held) or _f(self, root))
        ours = tmp_path / "past_cap"
        convert(raw, ours, options=RunOptions(progress=False))
        assert finished == [None]
    full = stats.dataset_norm_stats(ours)
    side = json.loads((ours / "meta/rhinovla.json").read_text())
    assert side["norm_stats"][str(side["instance_id"])] == json.loads(json.dumps(stats.sidecar_stats(full)))
    lerobot = json.loads((ours / "meta/stats.json").read_text())
    for kind, (values, _) in stats.KINDS.items():
        assert lerobot[values] == json.loads(json.dumps(stats.lerobot_entry(full[kind], sum(LENGTHS))))


def test_the_packets_a_copy_check_read_are_muxed_to_the_same_bytes(pair, tmp_path, monkeypatch):
    """The copy checks hand their packets to the muxer (the file is not opened and demuxed again);
    with none handed over (past KEEP_PACKETS_BYTES) every video file is the same byte for byte."""
    import rhinovla_data.write.encoding as encoding
    from rhinovla_data.write.file_writer import Mp4Concat

    raw, _, ours = pair
    handed = []
    append = Mp4Concat.append
    monkeypatch.setattr(Mp4Concat, "append", lambda self, path, demuxed=None: handed.append(demuxed is not None) or append(self, path, demuxed))
    convert(raw, tmp_path / "again", options=RunOptions(progress=False))
    assert len(handed) == 4 * len(EPISODES) and handed.count(True) == 3 * len(EPISODES)  # the 3 copied views of every episode (depth is encoded)
    monkeypatch.setattr(encoding, "KEEP_PACKETS_BYTES", -1)
    handed.clear()
    convert(raw, tmp_path / "reread", options=RunOptions(progress=False))
    assert len(handed) == 4 * len(EPISODES) and not any(handed)
    videos = [p.relative_to(ours) for p in sorted((ours / "videos").rglob("*.mp4"))]
    assert videos
    for rel in videos:
        assert (tmp_path / "again" / rel).read_bytes() == (tmp_path / "reread" / rel).read_bytes() == (ours / rel).read_bytes(), rel


def _lerobots_table(rows):
    """lerobot's DatasetMetadata._flush_metadata_buffer: .tolist() of every array, pa.Table.from_pydict."""
    import pyarrow as pa

    combined: dict[str, list] = {}
    for r in rows:
        for k, v in r.items():
            combined.setdefault(k, []).append(v.tolist() if isinstance(v, np.ndarray) else v)
    return pa.Table.from_pydict(combined)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_meta_episodes_table_is_the_one_lerobots_from_pydict_builds(tmp_path, seed):
    """Every kind of column a row can hold, same-shape numeric arrays (the fast path) and the rest
    (python values, mixed shapes or dtypes, empty dimensions, uint64, 0-d arrays; NaN and infinities): the same table,
    schema and written bytes as lerobot's from_pydict of .tolist()'ed values."""
    from rhinovla_data.write.file_writer import rows_table

    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 6))
    special = np.array([np.nan, np.inf, -np.inf, -0.0, 1e300, 5e-324])

    def row(i: int) -> dict:
        mean = rng.normal(size=72)
        mean[:3] = special[[(i + seed + k) % len(special) for k in range(3)]]
        return {
            "episode_index": i, "tasks": ["pick", "place"][: 1 + i % 2], "length": int(rng.integers(1, 500)), "from_timestamp": i / 3,
            "stats/a/mean": mean, "stats/a/count": np.array([150 + i]), "stats/img/std": rng.normal(size=(3, 1, 1)).astype(np.float32),
            "stats/m/max": rng.random(7) > 0.5, "stats/u8": rng.integers(0, 255, 4, dtype=np.uint8),
            "stats/i32": rng.integers(-9, 9, (2, 3), dtype=np.int32), "stats/f16": rng.normal(size=2).astype(np.float16),
            "stats/u64": np.array([2**62 + i], dtype=np.uint64), "stats/empty": np.zeros((0,)), "stats/scalar": np.array(1.5 * i),
            "stats/ragged": np.zeros(1 + i % 2), "stats/mixed": np.zeros(2, dtype=np.float32 if i % 2 else np.float64),
        }

    rows = [row(i) for i in range(n)]
    got, want = rows_table(rows), _lerobots_table(rows)
    assert got.schema == want.schema
    assert str(got.to_pylist()) == str(want.to_pylist())  # (equals() is False on NaN; the reprs of the values are equal)
    for name, table in (("got", got), ("want", want)):
        pq.write_table(table, tmp_path / f"{name}.parquet", compression="snappy", use_dictionary=True)
    assert (tmp_path / "got.parquet").read_bytes() == (tmp_path / "want.parquet").read_bytes()
