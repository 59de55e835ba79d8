"""write/lerobot_format.py, write/stream_encoder.py and sources/media.py's encoder settings restate
lerobot 0.6 so that a conversion imports none of torch, transformers or datasets: each piece against
lerobot's own on generated inputs (several members of each class), and a conversion checked for the
imports in a fresh interpreter for several families."""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import textwrap

import av
import numpy as np
import pyarrow as pa
import pytest
from lerobot.configs.video import DepthEncoderConfig, RGBEncoderConfig
from lerobot.datasets import aggregate, compute_stats, depth_utils, feature_utils, io_utils, utils, video_utils
from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
from lerobot.utils import constants
from lerobot.utils import utils as lerobot_utils

from rhinovla_data.contract.mapping import get_robot_mapping
from rhinovla_data.sources.frames import Probe
from rhinovla_data.sources.media import DepthEncoderSettings, EncoderSettings, depth_encoder, rgb_encoder
from rhinovla_data.write import language
from rhinovla_data.write import lerobot_format as lf
from rhinovla_data.write.stream_encoder import StreamingEncoder, quantize_depth
from rhinovla_data.write.writer import contract_features

RNG = np.random.default_rng(11)


def features_of(size=(48, 64)):
    probe = Probe(n_frames=3, height=size[0], width=size[1], channels=3, dtype="uint8")
    depth = Probe(n_frames=3, height=size[0], width=size[1], channels=1, dtype="uint16")
    mapping = get_robot_mapping("agibot_g1")
    return contract_features(mapping, {v.key: depth if v.modality == "depth" else probe for v in mapping.views})


def test_constants_and_chunk_indices_are_lerobots():
    for name in ("DEFAULT_CHUNK_SIZE", "DEFAULT_DATA_FILE_SIZE_IN_MB", "DEFAULT_VIDEO_FILE_SIZE_IN_MB", "DEFAULT_DATA_PATH",
                 "DEFAULT_VIDEO_PATH", "DEFAULT_EPISODES_PATH", "DEFAULT_TASKS_PATH", "INFO_PATH", "STATS_PATH"):
        assert getattr(lf, name) == getattr(utils, name), name
    assert lf.DEFAULT_FEATURES == constants.DEFAULT_FEATURES and lf.CODEBASE_VERSION == "v3.0"
    assert lf.DEFAULT_QUANTILES == compute_stats.DEFAULT_QUANTILES
    for chunk, file, size in ((0, 0, 1000), (0, 999, 1000), (3, 1, 2), (2, 1, 2), (0, 0, 1)):
        assert lf.next_indices(chunk, file, size) == utils.update_chunk_file_indices(chunk, file, size)


def nested(depth=0):
    out = {}
    for i in range(3):
        kind = RNG.integers(4)
        if depth < 2 and kind == 0:
            out[f"k{i}"] = nested(depth + 1)
        elif kind == 1:
            out[f"k{i}"] = RNG.normal(size=(2, 3)).astype(RNG.choice([np.float32, np.float64]))
        elif kind == 2:
            out[f"k{i}"] = np.int64(RNG.integers(100))
        else:
            out[f"k{i}"] = [float(x) for x in RNG.normal(size=3)]
    return out


def test_dicts_serialize_as_lerobots():
    for _ in range(10):
        d = nested()
        assert lf.flatten_dict(d).keys() == lerobot_utils.flatten_dict(d).keys()
        assert lf.unflatten_dict(lf.flatten_dict(d)).keys() == lerobot_utils.unflatten_dict(lerobot_utils.flatten_dict(d)).keys()
        assert json.dumps(lf.serialize_dict(d)) == json.dumps(utils.serialize_dict(d))


def test_info_json_of_a_new_dataset_is_lerobots(tmp_path):
    for n, size_mb in enumerate((None, 0.5, 7)):
        feats = features_of((48 + n, 64))
        ours = lf.DatasetMeta.create(tmp_path / f"ours{n}", 30, feats, "agibot_g1", data_files_size_in_mb=size_mb)
        theirs = LeRobotDatasetMetadata.create("x/y", fps=30, features=feats, robot_type="agibot_g1", root=tmp_path / f"theirs{n}",
                                               use_videos=True, data_files_size_in_mb=size_mb)
        assert (tmp_path / f"ours{n}/meta/info.json").read_bytes() == (tmp_path / f"theirs{n}/meta/info.json").read_bytes()
        assert ours.video_keys == theirs.video_keys and ours.depth_keys == theirs.depth_keys
        for name in ("fps", "chunks_size", "data_path", "video_path", "data_files_size_in_mb", "video_files_size_in_mb"):
            assert getattr(ours, name) == getattr(theirs, name), name
    with pytest.raises(ValueError, match="should not contain '/'"):
        lf.DatasetMeta.create(tmp_path / "bad", 30, {"a/b": {"dtype": "float32", "shape": (1,), "names": None}})


def test_the_parquet_schema_and_its_datasets_metadata_are_lerobots():
    for extra in ({}, {"x": {"dtype": "int32", "shape": (1,), "names": None}, "y": {"dtype": "float64", "shape": (5,), "names": None},
                       "z": {"dtype": "uint8", "shape": (2,), "names": None}, "s": {"dtype": "string", "shape": (1,), "names": None}}):
        feats = {**features_of(), **extra, **constants.DEFAULT_FEATURES}
        want = feature_utils.get_hf_features_from_features(feats).arrow_schema
        got = lf.hf_schema(feats)
        assert got == want and got.metadata == want.metadata
    assert lf.hf_schema({"img": {"dtype": "float32", "shape": (2, 3), "names": None}}) is None  # 2-D: left to lerobot
    import datasets

    types = [*language.arrow_types().values(), pa.list_(pa.float32(), 3), pa.list_(pa.int64()), pa.bool_(), pa.float64(),
             pa.struct([pa.field("a", pa.int16()), pa.field("b", pa.list_(pa.string()))])]
    schema = pa.schema([pa.field(f"c{i}", t) for i, t in enumerate(types)])
    assert {f"c{i}": lf.hf_feature(t) for i, t in enumerate(types)} == datasets.Features.from_arrow_schema(schema).to_dict()


def random_stats(shape):
    s = {k: RNG.normal(size=shape) for k in ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")}
    s["std"] = np.abs(RNG.normal(size=shape))
    s["count"] = np.array([int(RNG.integers(1, 500))])
    return s


def test_stats_files_and_their_aggregation_are_lerobots(tmp_path):
    for n in (1, 2, 5, 17):
        stats = [{"observation.state": random_stats((72,)), "observation.images.head_rgb": random_stats((3, 1, 1)),
                  **({"index": random_stats((1,))} if i % 2 else {})} for i in range(n)]
        ours, theirs = lf.aggregate_stats(stats), compute_stats.aggregate_stats(stats)
        assert ours.keys() == theirs.keys()
        for k in ours:
            assert ours[k].keys() == theirs[k].keys()
            for s in ours[k]:
                np.testing.assert_array_equal(ours[k][s], theirs[k][s], err_msg=f"{n} {k} {s}")
        lf.write_stats(ours, tmp_path / f"a{n}")
        io_utils.write_stats(ours, tmp_path / f"b{n}")
        assert (tmp_path / f"a{n}/meta/stats.json").read_bytes() == (tmp_path / f"b{n}/meta/stats.json").read_bytes()
        back, want = lf.load_stats(tmp_path / f"a{n}"), io_utils.load_stats(tmp_path / f"a{n}")
        for k in want:
            for s in want[k]:
                assert back[k][s].dtype == want[k][s].dtype
                np.testing.assert_array_equal(back[k][s], want[k][s])
    assert lf.load_stats(tmp_path / "none") is None
    with pytest.raises(ValueError, match="Shape of 'count'"):
        lf.aggregate_stats([{"a": {**random_stats((2,)), "count": np.array([1, 2])}}])


def test_tasks_parquet_and_parquet_size_are_lerobots(tmp_path):
    import pandas as pd

    for tasks in (["pick"], ["pick", "place", "fold the towel", "ünïcode task"]):
        lf.write_tasks(tasks, tmp_path / "a")
        io_utils.write_tasks(pd.DataFrame({"task_index": list(range(len(tasks)))}, index=pd.Index(tasks, name="task")), tmp_path / "b")
        assert (tmp_path / "a" / lf.DEFAULT_TASKS_PATH).read_bytes() == (tmp_path / "b" / lf.DEFAULT_TASKS_PATH).read_bytes()
        path = tmp_path / "a" / lf.DEFAULT_TASKS_PATH
        assert lf.parquet_size_mb(path) == io_utils.get_parquet_file_size_in_mb(path)


def test_running_quantile_stats_are_lerobots():
    for dim, batches in ((3, 1), (3, 4), (1, 3), (7, 2)):
        ours, theirs = lf.RunningQuantileStats(), compute_stats.RunningQuantileStats()
        for b in range(batches):
            x = RNG.normal(size=(50 + b, dim)) * (1 + 3 * b)  # the range grows: histograms re-binned
            if b == 2:
                x = x.astype(np.uint8)
            ours.update(x)
            theirs.update(x)
        a, w = ours.get_statistics(), theirs.get_statistics()
        assert a.keys() == w.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], w[k], err_msg=k)
    for shape in ((3, 299, 400), (3, 300, 200), (1, 480, 640), (3, 1080, 1920), (3, 100, 100)):
        img = np.zeros(shape, np.uint8)
        assert lf.auto_downsample_height_width(img).shape == compute_stats.auto_downsample_height_width(img).shape


def test_one_frame_columns_get_lerobots_basic_stats():
    feats = {"a": {"dtype": "float32", "shape": (72,)}, "b": {"dtype": "bool", "shape": (72,)}, "c": {"dtype": "int64", "shape": (1,)},
             "d": {"dtype": "float64", "shape": (1,)}}
    data = {"a": RNG.normal(size=(1, 72)).astype(np.float32), "b": RNG.random((1, 72)) < 0.5, "c": np.array([7]), "d": np.array([0.25])}
    want = compute_stats.compute_episode_stats(data, feats)
    for k, v in data.items():
        got = lf.basic_stats(v)
        assert got.keys() == want[k].keys()
        for s in got:
            assert got[s].dtype == want[k][s].dtype and got[s].shape == want[k][s].shape, (k, s)
            np.testing.assert_array_equal(got[s], want[k][s])


def test_merging_video_infos_is_lerobots():
    from types import SimpleNamespace

    base = features_of()
    other = json.loads(json.dumps(base))
    key = "observation.images.head_rgb"
    for variant in ({"video.crf": 30, "video.g": 2}, {"video.crf": 28}, {"video.extra_options": {"x": 1}}, {"rhinovla.stream_copied": True}):
        a, b = json.loads(json.dumps(base)), json.loads(json.dumps(other))
        a[key]["info"] = {"video.codec": "av1", "video.crf": 30}
        b[key]["info"] = {"video.codec": "av1", **variant}
        assert lf.features_equal_for_merge(a, b) == feature_utils.features_equal_for_merge(a, b)
        merged = aggregate.merge_video_feature_info_for_aggregate([SimpleNamespace(features=a), SimpleNamespace(features=b)])
        assert lf.merge_video_feature_info([a, b]) == merged
    b = json.loads(json.dumps(base))
    b["observation.state"]["shape"] = [71]
    assert lf.features_equal_for_merge(base, b) is feature_utils.features_equal_for_merge(base, b) is False


def test_encoder_settings_are_lerobots_configs():
    for ours, theirs in ((rgb_encoder(), RGBEncoderConfig()), (depth_encoder(), DepthEncoderConfig(preset="ultrafast",
                          extra_options=depth_encoder().extra_options)), (DepthEncoderSettings(), DepthEncoderConfig()),
                         (EncoderSettings(vcodec="h264", crf=18, preset="veryfast", fast_decode=1), RGBEncoderConfig(vcodec="h264", crf=18, preset="veryfast", fast_decode=1))):
        assert dataclasses.asdict(ours) == dataclasses.asdict(theirs)
        assert list(dataclasses.asdict(ours)) == list(dataclasses.asdict(theirs))  # info.json's key order
        for threads in (None, 1, 4):
            for strings in (False, True):
                assert ours.get_codec_options(threads, as_strings=strings) == theirs.get_codec_options(threads, as_strings=strings)
        assert dataclasses.asdict(ours.to_lerobot()) == dataclasses.asdict(theirs)


def test_depth_codes_are_lerobots():
    mm = RNG.integers(0, 12000, size=(30, 40)).astype(np.uint16)
    mm[0, :5] = 0  # no reading
    m = RNG.uniform(-0.5, 12.0, size=(1, 30, 40)).astype(np.float32)
    for depth in (mm, mm[..., None], m, m[0].astype(np.float64)):
        for use_log in (True, False):
            want = depth_utils.quantize_depth(depth, use_log=use_log, video_backend=None)
            got = quantize_depth(depth, 0.01, 10.0, 3.5, use_log)
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)


def decode(path):
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return (s.codec_context.name, s.width, s.height, s.codec_context.pix_fmt, int(s.base_rate)), [
            f.to_ndarray() for f in c.decode(s)]


def test_the_streaming_encoder_is_lerobots(tmp_path):
    keys, depth = ["observation.images.a", "observation.images.b", "observation.images.d"], ["observation.images.d"]
    rgb = [RNG.integers(0, 255, size=(48, 64, 3), dtype=np.uint8) for _ in range(5)]
    dep = [RNG.integers(0, 6000, size=(48, 64, 1)).astype(np.uint16) for _ in range(5)]
    results = {}
    for name, enc in (("ours", StreamingEncoder(30, depth_encoder=depth_encoder())),
                      ("theirs", video_utils.StreamingVideoEncoder(30, depth_encoder=depth_encoder().to_lerobot()))):
        (tmp_path / name).mkdir()
        enc.start_episode(keys, tmp_path / name, depth)
        for i in range(5):
            enc.feed_frame(keys[0], rgb[i])
            enc.feed_frame(keys[1], rgb[4 - i].transpose(2, 0, 1))  # CHW is accepted too
            enc.feed_frame(keys[2], dep[i])
        results[name] = enc.finish_episode()
    for k in keys:
        (pa_, sa), (pb, sb) = results["ours"][k], results["theirs"][k]
        (ha, fa), (hb, fb) = decode(pa_), decode(pb)
        assert ha == hb and len(fa) == len(fb) == 5
        for x, y in zip(fa, fb, strict=True):
            np.testing.assert_array_equal(x, y)
        assert sa.keys() == sb.keys()
        for s in sa:
            np.testing.assert_array_equal(sa[s], sb[s], err_msg=f"{k} {s}")
        theirs_info = video_utils.get_video_info(pb, video_encoder=depth_encoder().to_lerobot() if k in depth else RGBEncoderConfig())
        assert lf.video_info(pa_, depth_encoder() if k in depth else rgb_encoder()) == theirs_info
        assert lf.video_duration_s(pa_) == video_utils.get_video_duration_in_s(pb)


SLOW = pytest.mark.slow  # a whole demo conversion each, in a new interpreter


@pytest.mark.parametrize("family", [
    ["agibot", "--demo"], ["lerobot", "--demo"], pytest.param(["rosbag", "--demo"], marks=SLOW),
    pytest.param(["oxe", "--demo", "--dataset", "viola"], marks=SLOW), pytest.param(["galbot", "--demo", "mcap"], marks=SLOW),
])
def test_a_conversion_without_validation_imports_no_torch_transformers_or_datasets(family, tmp_path):
    """A fresh interpreter runs the command; the heavy libraries must not be in sys.modules at its end."""
    code = textwrap.dedent("""
        import sys
        from rhinovla_cli.convert import main
        rc = main(sys.argv[1:])
        heavy = sorted({m.split(".")[0] for m in sys.modules} & {"torch", "transformers", "datasets", "lerobot"})
        print("RESULT", rc, ",".join(heavy))
    """)
    out = subprocess.run([sys.executable, "-c", code, *family, "--out", str(tmp_path / "out"), "--quiet", "--no-validate"],
                         capture_output=True, text=True, timeout=900)
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT")]
    assert line, out.stdout[-2000:] + out.stderr[-3000:]
    assert line[0] == "RESULT 0 ", (line[0], out.stderr[-2000:])
    assert (tmp_path / "out" / "meta" / "info.json").is_file()
