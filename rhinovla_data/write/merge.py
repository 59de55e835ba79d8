"""Finished shards merged into one LeRobot v3.0 dataset in one streaming pass, each file written once.

lerobot 0.6's `aggregate_datasets` appends every shard to the current output data and
meta/episodes file by reading that file into pandas, concatenating and writing it back, so the
output is rewritten about (shards per file) / 2 times and the merge's memory grows with the
output file (up to lerobot's 100 MB file limit); it also holds every shard's metadata at once.
`merge_shards` gives the dataset lerobot's merge gives, written once and with memory bounded by
one shard:

- tasks: every shard's tasks in order of first appearance (lerobot: the unique index of the
  concatenated task tables), gathered shard by shard;
- videos: with lerobot's `concatenate_videos=False`, every source mp4 becomes the next file of its
  key (lerobot's `update_chunk_file_indices`), placed as a hard link (a copy across file systems):
  no video byte is muxed or written again, and episode from/to timestamps stay as they are;
- data: each source file's rows, row group by row group, `episode_index` and `index` shifted and
  `task_index` relabelled (lerobot's `update_data_df`), appended to one open ParquetWriter per
  output file, one row group per episode, keeping the files' arrow schema (lerobot's round trip
  through pandas turns fixed-size lists into lists; values are equal). Shards written without
  lerobot's language columns get them from their sidecar's sub-tasks (write/language.py);
- meta/episodes: each source file's rows with lerobot's `update_meta_data` changes made in
  arrow: indices and data/video file indices remapped, `stats/episode_index` and `stats/index`
  shifted, `stats/task_index` recomputed from the episode's tasks as lerobot does; written in
  row groups of 100 episodes (lerobot's merge: one per file, its writer: one per 10), since an
  open writer holds every row group's footer entry (hundreds of stats columns);
- info.json: lerobot's checks (same fps, robot type and `features_equal_for_merge`) and its
  `merge_video_feature_info_for_aggregate` (over the distinct video infos: the same result);
  meta/stats.json: lerobot's `aggregate_stats` of the shards' statistics, folded shard by shard.

Roll-over follows lerobot's rule per source file (a new output file once output size + source
size >= the limit, sizes as `get_parquet_file_size_in_mb` reads them); the output's size is the
sum of the sources it took (its footer is not written until it is closed). Where lerobot's merge
records the meta/episodes file index from before a roll-over, the rows here name the file they
are in. tests/rhinovla_data/write/test_merge.py compares every value with lerobot's merge.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.write import language
from rhinovla_data.write.file_writer import next_indices
from rhinovla_data.write.frame_columns import with_columns

SHIFTED_STATS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")  # lerobot's update_meta_data
TASK_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
META_ROWS_PER_GROUP = 100


@dataclass
class _Output:
    """One kind of output parquet (data or meta/episodes): the open file, its indices and size so far."""

    root: Path
    path_format: str
    max_mb: float
    chunks_size: int
    rows_per_group: int = 0  # 0: every table written is a row group; else tables are gathered up to this many rows
    at: tuple[int, int] | None = None
    size_mb: float = 0.0
    writer: pq.ParquetWriter | None = None
    schema: pa.Schema | None = None
    pending: list[pa.Table] = field(default_factory=list)

    def target(self, src_mb: float) -> tuple[int, int]:
        """lerobot's append_or_create_parquet_file decision for a source of `src_mb`: where it goes."""
        if self.at is None:
            self.at = (0, 0)
        elif self.size_mb + src_mb >= self.max_mb:
            self.close()
            self.at = next_indices(*self.at, self.chunks_size)
            self.size_mb = 0.0
        self.size_mb += src_mb
        return self.at

    def write(self, table: pa.Table, where: str) -> None:
        if self.schema is None:
            self.schema = table.schema
        elif table.schema != self.schema:
            try:
                table = table.select(self.schema.names).cast(self.schema)
            except (KeyError, ValueError, pa.ArrowInvalid, pa.ArrowNotImplementedError) as err:
                raise RhinoVLAError(f"{where}: its columns differ from the first shard's ({err}); shards of one dataset have one schema") from err
        self.pending.append(table)
        if sum(t.num_rows for t in self.pending) >= self.rows_per_group:
            self._flush()

    def _flush(self) -> None:
        if not self.pending:
            return
        if self.writer is None:
            path = self.root / self.path_format.format(chunk_index=self.at[0], file_index=self.at[1])
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, self.schema, compression="snappy", use_dictionary=True)
        table = pa.concat_tables(self.pending) if len(self.pending) > 1 else self.pending[0]
        self.writer.write_table(table, row_group_size=max(table.num_rows, 1))
        self.pending = []

    def close(self) -> None:
        self._flush()
        if self.writer is not None:
            self.writer.close()
            self.writer = None


@dataclass
class _Merged:
    episodes: int = 0
    frames: int = 0
    tasks: dict[str, int] = field(default_factory=dict)
    videos: dict[str, tuple[int, int] | None] = field(default_factory=dict)  # key -> last placed (chunk, file)
    stats: dict | None = None


def merge_shards(
    roots: list[Path], dst: Path, repo_id: str, *, write_stats: bool = True, copied: list[str] = (), data_files_size_in_mb: int | None = None,
) -> dict | None:
    """Merge finished datasets at `roots`, in order, into a new dataset at `dst` (module doc).

    The sources must not change afterwards (their mp4s are hard-linked). Returns meta/stats.json as
    lerobot's write_stats writes it (written unless `write_stats` is False: a caller that rewrites
    it). copied: video keys marked as stream-copied in info.json (encoding.mark_copied_features);
    data_files_size_in_mb: as lerobot's aggregate_datasets takes it (None: lerobot's default)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.io_utils import write_info, write_tasks
    from lerobot.datasets.io_utils import write_stats as write_lerobot_stats
    from lerobot.datasets.utils import (
        DEFAULT_CHUNK_SIZE,
        DEFAULT_DATA_FILE_SIZE_IN_MB,
        DEFAULT_DATA_PATH,
        DEFAULT_EPISODES_PATH,
        serialize_dict,
    )

    from rhinovla_data.write.encoding import mark_copied_features

    roots = [Path(r) for r in roots]
    if not roots:
        raise ValueError("no shard to merge")
    first = _info(roots[0])
    features = _merged_features(roots, first)
    mark_copied_features(features, list(copied))
    meta = LeRobotDatasetMetadata.create(
        repo_id, fps=first["fps"], features=features, robot_type=first["robot_type"], root=dst, use_videos=True,
        data_files_size_in_mb=data_files_size_in_mb,
    )
    merged = _Merged(videos={k: None for k in meta.video_keys})
    data = _Output(Path(dst), DEFAULT_DATA_PATH, meta.data_files_size_in_mb, meta.chunks_size)
    # lerobot's limits for meta/episodes, whatever the data's; rows gathered into row groups of 100 episodes:
    # the open writer holds every row group's footer entry (hundreds of stats columns: ~25 KB on disk, ~0.3 MB
    # in memory), and gathered rows cost ~0.3 MB each until written (measured), so both stay near 30 MB
    episodes = _Output(Path(dst), DEFAULT_EPISODES_PATH, DEFAULT_DATA_FILE_SIZE_IN_MB, DEFAULT_CHUNK_SIZE, rows_per_group=META_ROWS_PER_GROUP)
    try:
        for root in roots:
            _merge_one(root, meta, merged, data, episodes)
    finally:
        data.close()
        episodes.close()

    import pandas as pd

    write_tasks(pd.DataFrame({"task_index": list(merged.tasks.values())}, index=pd.Index(list(merged.tasks), name="task")), meta.root)
    meta.info.total_tasks = len(merged.tasks)
    meta.info.total_episodes = merged.episodes
    meta.info.total_frames = merged.frames
    meta.info.splits = {"train": f"0:{merged.episodes}"}
    write_info(meta.info, meta.root)
    if merged.stats is not None and write_stats:
        write_lerobot_stats(merged.stats, meta.root)
    return None if merged.stats is None else serialize_dict(merged.stats)


def _info(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text(encoding="utf-8"))


def _merged_features(roots: list[Path], first: dict) -> dict:
    """lerobot's validate_all_metadata and merge_video_feature_info_for_aggregate, one shard's
    info.json at a time; the language columns are declared whether or not a shard has them (the
    merge writes them into every file)."""
    from lerobot.datasets.aggregate import merge_video_feature_info_for_aggregate
    from lerobot.datasets.feature_utils import features_equal_for_merge

    base = {k: v for k, v in first["features"].items() if k not in language.FEATURES}
    variants: dict[str, dict] = {}  # the distinct video infos, in order of first appearance
    for root in roots:
        info = _info(root)
        for name in ("fps", "robot_type"):
            if info[name] != first[name]:
                raise RhinoVLAError(f"{root}: {name} {info[name]!r}, the first shard's is {first[name]!r}; shards of one dataset share it")
        own = {k: v for k, v in info["features"].items() if k not in language.FEATURES}
        if not features_equal_for_merge(base, own):
            diff = sorted(set(base) ^ set(own)) or sorted(k for k in base if base[k] != own.get(k))
            raise RhinoVLAError(f"{root}: its features differ from the first shard's ({', '.join(diff)}); shards of one dataset have the same features")
        videos = {k: v.get("info") for k, v in own.items() if v.get("dtype") == "video"}
        variants.setdefault(json.dumps(videos, sort_keys=True), own)
    features = merge_video_feature_info_for_aggregate([SimpleNamespace(features=f) for f in variants.values()])
    features.update(language.FEATURES)
    return features


def _task_names(root: Path) -> list[str]:
    """The shard's tasks by task_index (lerobot's load_tasks index: a task's position is its index)."""
    from lerobot.datasets.utils import DEFAULT_TASKS_PATH

    return pq.read_table(root / DEFAULT_TASKS_PATH, columns=["task"]).column("task").to_pylist()


def _merge_one(root: Path, meta, merged: _Merged, data: _Output, episodes: _Output) -> None:
    """Append one shard: its videos placed, its data streamed, its meta/episodes rows remapped."""
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.io_utils import get_parquet_file_size_in_mb, load_stats
    from lerobot.datasets.utils import DEFAULT_DATA_PATH, DEFAULT_VIDEO_PATH

    meta_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not meta_files:
        raise RhinoVLAError(f"{root}: no meta/episodes file; a finished shard has one")
    metas = [(f, pq.read_table(f)) for f in meta_files]  # a shard's rows: a few, read once (hundreds of stats columns)
    refs = pa.concat_tables([t.select(_ref_columns(f, t, meta.video_keys)) for f, t in metas])
    tasks = _task_names(root)
    for task in tasks:  # the union in first-appearance order (a shard's relabelling needs only the shards before it)
        merged.tasks.setdefault(task, len(merged.tasks))
    relabel = np.array([merged.tasks[t] for t in tasks], dtype=np.int64)

    video_dst: dict[str, dict[tuple[int, int], tuple[int, int]]] = {}
    for key in meta.video_keys:
        video_dst[key] = {}
        for src in _pairs(refs, f"videos/{key}"):
            at = merged.videos[key]
            at = (0, 0) if at is None else next_indices(*at, meta.chunks_size)
            merged.videos[key] = at
            _place(root / DEFAULT_VIDEO_PATH.format(video_key=key, chunk_index=src[0], file_index=src[1]),
                   meta.root / DEFAULT_VIDEO_PATH.format(video_key=key, chunk_index=at[0], file_index=at[1]))
            video_dst[key][src] = at

    subtasks = None
    data_dst: dict[tuple[int, int], tuple[int, int]] = {}
    for src in _pairs(refs, "data"):
        path = root / DEFAULT_DATA_PATH.format(chunk_index=src[0], file_index=src[1])
        data_dst[src] = data.target(get_parquet_file_size_in_mb(path))
        pf = pq.ParquetFile(path)
        if subtasks is None and not set(language.FEATURES) <= set(pf.schema_arrow.names):
            subtasks = _subtasks(root)  # a shard of lerobot's writer: no language columns yet
        for g in range(pf.num_row_groups):
            table = _shift_data(pf.read_row_group(g), merged, relabel, subtasks, meta.fps)
            for part in _by_episode(table):
                data.write(part, f"{path} row group {g}")

    for path, table in metas:
        at = episodes.target(get_parquet_file_size_in_mb(path))
        episodes.write(_shift_meta(table, merged, at, data_dst, video_dst), str(path))

    stats = load_stats(root)
    if stats is not None:
        merged.stats = stats if merged.stats is None else aggregate_stats([merged.stats, stats])
    merged.episodes += refs.num_rows
    merged.frames += int(pc.sum(refs.column("length")).as_py() or 0)


def _ref_columns(path: Path, table: pa.Table, video_keys: list[str]) -> list[str]:
    names = ["episode_index", "length", "data/chunk_index", "data/file_index"]
    names += [f"videos/{k}/{c}" for k in video_keys for c in ("chunk_index", "file_index")]
    missing = [n for n in names if n not in table.column_names]
    if missing:
        raise RhinoVLAError(f"{path}: no column {missing[0]} (rule: LeRobot v3.0 meta/episodes names every episode's files)")
    return names


def _pairs(refs: pa.Table, prefix: str) -> list[tuple[int, int]]:
    """The (chunk, file) pairs the shard's episodes name under `prefix`, sorted (as lerobot walks them)."""
    chunks, files = refs.column(f"{prefix}/chunk_index").to_pylist(), refs.column(f"{prefix}/file_index").to_pylist()
    return sorted(set(zip(chunks, files, strict=True)))


def _place(src: Path, dst: Path) -> None:
    """The shard's mp4 as a file of the merged dataset: a hard link, a copy across file systems."""
    if not src.is_file():
        raise RhinoVLAError(f"{src}: missing; the shard's meta/episodes names it")
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def _subtasks(root: Path) -> dict[int, list[dict]]:
    from rhinovla_data.contract.sidecar import iter_episodes

    return {int(e["episode_index"]): e.get("subtasks") or [] for e in iter_episodes(root)}


def _shift_data(table: pa.Table, merged: _Merged, relabel: np.ndarray, subtasks: dict[int, list] | None, fps: int) -> pa.Table:
    """lerobot's update_data_df on a row group: episode and frame indices shifted, tasks relabelled."""
    if subtasks is not None:  # a shard without language columns: its sidecar's sub-tasks, per frame
        table = with_columns(table, language.table_columns(table, subtasks, fps))
    replace = {
        "episode_index": pc.add(table.column("episode_index"), merged.episodes),
        "index": pc.add(table.column("index"), merged.frames),
        "task_index": pa.array(relabel[table.column("task_index").to_numpy()], type=table.schema.field("task_index").type),
    }
    for name, column in replace.items():
        i = table.column_names.index(name)
        table = table.set_column(i, table.schema.field(i), column.cast(table.schema.field(i).type))
    return table


def _by_episode(table: pa.Table) -> list[pa.Table]:
    """One table per episode (lerobot writes one row group per episode)."""
    ep = table.column("episode_index").to_numpy()
    cuts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1], True])
    return [table.slice(a, b - a) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def _shift_meta(table: pa.Table, merged: _Merged, at: tuple[int, int], data_dst: dict, video_dst: dict) -> pa.Table:
    """lerobot's update_meta_data on one source meta/episodes file, in arrow."""
    n = table.num_rows
    cols: dict[str, pa.Array | pa.ChunkedArray] = {
        "episode_index": pc.add(table.column("episode_index"), merged.episodes),
        "dataset_from_index": pc.add(table.column("dataset_from_index"), merged.frames),
        "dataset_to_index": pc.add(table.column("dataset_to_index"), merged.frames),
        "meta/episodes/chunk_index": pa.array(np.full(n, at[0], dtype=np.int64)),
        "meta/episodes/file_index": pa.array(np.full(n, at[1], dtype=np.int64)),
    }
    cols.update(_remapped(table, "data", data_dst))
    for key, mapping in video_dst.items():
        cols.update(_remapped(table, f"videos/{key}", mapping))
    for name, offset in (("episode_index", merged.episodes), ("index", merged.frames)):
        for stat in SHIFTED_STATS:
            col = f"stats/{name}/{stat}"
            if col in table.column_names:
                cols[col] = _map_lists(table.column(col), lambda flat, _lengths, o=offset: flat + o)
    if any(c.startswith("stats/task_index/") for c in table.column_names):
        ids = [np.array([merged.tasks[t] for t in tasks], dtype=np.float64) for tasks in table.column("tasks").to_pylist()]
        for stat in ("min", "max", "mean", "std", *TASK_QUANTILES):
            col = f"stats/task_index/{stat}"
            if col in table.column_names:
                values = np.array([_task_stat(i, stat) for i in ids])
                cols[col] = _map_lists(table.column(col), lambda _flat, lengths, x=values: np.repeat(x, lengths))  # np.full_like per cell
    for name, column in cols.items():
        i = table.column_names.index(name)
        typ = table.schema.field(i).type
        table = table.set_column(i, table.schema.field(i), column if column.type == typ else column.cast(typ, safe=False))
    return table


def _remapped(table: pa.Table, prefix: str, mapping: dict[tuple[int, int], tuple[int, int]]) -> dict[str, pa.Array]:
    pairs = zip(table.column(f"{prefix}/chunk_index").to_pylist(), table.column(f"{prefix}/file_index").to_pylist(), strict=True)
    dst = np.array([mapping[p] for p in pairs], dtype=np.int64).reshape(-1, 2)
    return {f"{prefix}/chunk_index": pa.array(dst[:, 0]), f"{prefix}/file_index": pa.array(dst[:, 1])}


def _map_lists(column: pa.ChunkedArray, fn) -> pa.Array:
    """A list column (one statistics vector per episode) with its flat values replaced by
    `fn(flat values, length of every list)`, in the column's value type (as numpy casts them)."""
    arr = column.combine_chunks()
    if not isinstance(arr, pa.ListArray) or arr.null_count:
        raise RhinoVLAError(f"statistics column of type {arr.type} with {arr.null_count} nulls; meta/episodes holds one list per episode")
    offsets = arr.offsets.to_numpy()
    flat = arr.values.slice(offsets[0], offsets[-1] - offsets[0]).to_numpy(zero_copy_only=False)
    out = np.asarray(fn(flat, np.diff(offsets))).astype(flat.dtype, copy=False)
    return pa.ListArray.from_arrays(pa.array(offsets - offsets[0], type=pa.int32()), pa.array(out, type=arr.type.value_type))


def _task_stat(ids: np.ndarray, stat: str) -> float:
    """lerobot's _task_stat: a statistic of the episode's task indices (one per task it lists)."""
    if stat == "min":
        return ids.min()
    if stat == "max":
        return ids.max()
    if stat == "std":
        return ids.std()
    if stat in TASK_QUANTILES:
        return np.quantile(ids, TASK_QUANTILES[stat])
    return ids.mean()
