"""The streaming merge of shards (write/merge.py) against lerobot's own `aggregate_datasets`.

Three shards whose task tables disagree in order (so every shard's task indices are relabelled),
converted by the file-level writer; lerobot merges the same shards with `concatenate_videos=False`
(what our merge does with videos). Every file, every value and decoded frames must agree.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from converters.agibot import convert
from converters.fixtures.agibot import small_episode, write_raw_tree
from rhinovla_data.write.merge import merge_shards
from rhinovla_data.write.shards import RunOptions

TASKS = ["pick the cup", "open the drawer", "pick the cup", "fold the towel", "open the drawer"]
EPISODES = [small_episode(8300 + i, n_frames=6 + 3 * i, task_name=t) for i, t in enumerate(TASKS)]
SHARDS = [[0, 1], [2, 3], [4]]  # shards of 2 episodes; task orders: (cup, drawer), (cup, towel), (drawer)


def shards_of(base, writer: str):
    """The finished shards of a real sharded run (copied aside when the run merges them)."""
    import shutil

    from rhinovla_data.write import shards as sharding

    raw, kept = write_raw_tree(base / "raw", EPISODES), []
    real = sharding._merge

    def keep(out, work, summaries, shards, *args):
        for i, shard in enumerate(shards):
            kept.append(shutil.copytree(shard, base / f"{writer}-{i}"))
        return real(out, work, summaries, shards, *args)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sharding, "_merge", keep)
        summary = convert(raw, base / f"{writer}-run", options=RunOptions(progress=False, writer=writer, shard_size=2))
    assert summary.shards == len(SHARDS) and summary.episodes == len(EPISODES) and not summary.quarantined
    return kept


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    return shards_of(tmp_path_factory.mktemp("merge"), "file")


def lerobot_merge(parts, dst, **kwargs):
    from lerobot.datasets.aggregate import aggregate_datasets

    aggregate_datasets([f"rhinovla/{p.name}" for p in parts], "rhinovla/merged", roots=parts, aggr_root=dst, concatenate_videos=False, **kwargs)


def files(root):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def assert_same_dataset(ours, theirs):
    assert files(ours) == files(theirs)
    for rel in files(theirs):
        a, b = ours / rel, theirs / rel
        if rel == "meta/stats.json":  # lerobot aggregates the shards' stats at once, we fold them: float rounding
            sa, sb = json.loads(a.read_text()), json.loads(b.read_text())
            assert sa.keys() == sb.keys()
            for key in sa:
                for stat in sa[key]:
                    np.testing.assert_allclose(sa[key][stat], sb[key][stat], rtol=1e-12, atol=1e-12, err_msg=f"{key} {stat}")
        elif rel.endswith(".parquet"):
            ta, tb = pq.read_table(a), pq.read_table(b)
            assert ta.column_names == tb.column_names, rel
            for name in tb.column_names:  # lerobot's pandas round trip makes fixed-size lists lists: values compared
                assert ta.column(name).to_pylist() == tb.column(name).to_pylist(), f"{rel}: {name}"
            if rel.startswith("data/"):
                assert pq.ParquetFile(a).num_row_groups == pq.ParquetFile(b).num_row_groups, rel
        elif rel.endswith(".json"):
            assert json.loads(a.read_text()) == json.loads(b.read_text()), rel
        else:
            assert a.read_bytes() == b.read_bytes(), rel


def test_the_streaming_merge_gives_lerobots_merge_value_for_value(shards, tmp_path):
    merge_shards(shards, tmp_path / "ours", "rhinovla/merged")
    lerobot_merge(shards, tmp_path / "theirs")
    assert_same_dataset(tmp_path / "ours", tmp_path / "theirs")
    tasks = pq.read_table(tmp_path / "ours/meta/tasks.parquet").to_pandas()
    assert [t.split(".")[0] for t in tasks.index] == ["pick the cup", "open the drawer", "fold the towel"]  # shards 2 and 3 relabelled
    ours = LeRobotDataset("rhinovla/ours", root=tmp_path / "ours", video_backend="pyav")
    theirs = LeRobotDataset("rhinovla/theirs", root=tmp_path / "theirs", video_backend="pyav")
    assert ours.num_episodes == len(EPISODES) and ours.num_frames == sum(e.n_frames for e in EPISODES)
    for i in (0, 7, ours.num_frames - 1):
        a, b = ours[i], theirs[i]
        assert a["task"] == b["task"]
        for k in a:
            if hasattr(a[k], "shape"):
                assert (a[k] == b[k]).all(), f"frame {i} {k}"
    key = "observation.images.head_rgb"  # every shard's mp4 is a file of the merge, the same inode
    placed = tmp_path / f"ours/videos/{key}/chunk-000/file-002.mp4"
    assert placed.stat().st_ino == (shards[2] / f"videos/{key}/chunk-000/file-000.mp4").stat().st_ino


def test_data_files_roll_over_where_lerobots_do(shards, tmp_path):
    merge_shards(shards, tmp_path / "ours", "rhinovla/merged", data_files_size_in_mb=0.001)
    lerobot_merge(shards, tmp_path / "theirs", data_files_size_in_mb=0.001)
    assert len(list((tmp_path / "ours/data").glob("chunk-*/file-*.parquet"))) == len(SHARDS)
    assert_same_dataset(tmp_path / "ours", tmp_path / "theirs")


def test_every_output_file_is_written_once_and_never_read_back(shards, tmp_path, monkeypatch):
    import pandas
    import pyarrow.parquet

    out, opened = tmp_path / "ours", []

    def guard(read):
        def reading(path, *args, **kwargs):
            name = getattr(path, "name", path)  # a path, or a file object pandas opened
            assert out not in Path(str(name)).parents, f"the merge read {name} back"
            return read(path, *args, **kwargs)
        return reading

    class Counting(pyarrow.parquet.ParquetWriter):
        def __init__(self, where, *args, **kwargs):
            opened.append(str(where))
            super().__init__(where, *args, **kwargs)

    monkeypatch.setattr(pyarrow.parquet, "ParquetWriter", Counting)
    for module, name in ((pyarrow.parquet, "read_table"), (pyarrow.parquet, "ParquetFile"), (pandas, "read_parquet")):
        monkeypatch.setattr(module, name, guard(getattr(module, name)))
    merge_shards(shards, out, "rhinovla/merged")
    assert len(opened) == len(set(opened)) and any("/data/" in p for p in opened) and any("/meta/episodes/" in p for p in opened)


def test_shards_without_language_columns_get_them_from_their_sidecars(tmp_path):
    from rhinovla_data.contract.sidecar import iter_episodes
    from rhinovla_data.write.language import has_language_columns, read_subtasks, write_language_columns

    parts = shards_of(tmp_path, "lerobot")
    assert not any(has_language_columns(p) for p in parts)
    merge_shards(parts, tmp_path / "ours", "rhinovla/merged")
    lerobot_merge(parts, tmp_path / "theirs")
    episodes = [dict(e, episode_index=i) for i, e in enumerate(e for p in parts for e in iter_episodes(p))]
    write_language_columns(tmp_path / "theirs", episodes, 30)  # what the merge did after lerobot's aggregate
    assert has_language_columns(tmp_path / "ours")
    assert_same_dataset(tmp_path / "ours", tmp_path / "theirs")
    lengths = {e["episode_index"]: e["length"] for e in episodes}
    unskilled = {e["episode_index"]: [dict(s, skill=None) for s in e["subtasks"]] for e in episodes}  # lerobot's rows have no skill
    assert read_subtasks(tmp_path / "ours", 30, lengths) == unskilled and any(unskilled.values())
