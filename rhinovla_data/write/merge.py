"""Finished shards merged into one LeRobot v3.0 dataset, each output file written once, in parallel.

lerobot 0.6's `aggregate_datasets` appends every shard to the current output data and
meta/episodes file by reading that file into pandas, concatenating and writing it back, so the
output is rewritten about (shards per file) / 2 times and the merge's memory grows with the
output file (up to lerobot's 100 MB file limit); it also holds every shard's metadata at once,
and it runs in one process. Here the merge is planned on the driver from a few facts per shard
(`shard_facts`, read where the shard is: by the worker that wrote it) and every output file is
then written by a job of its own (`MergePlan.jobs`), which any worker can run:

- tasks: every shard's tasks in order of first appearance (lerobot: the unique index of the
  concatenated task tables), gathered shard by shard on the driver;
- videos: with lerobot's `concatenate_videos=False`, every source mp4 becomes the next file of its
  key (lerobot's `update_chunk_file_indices`), placed as a hard link (a copy across file systems):
  no video byte is muxed or written again, and episode from/to timestamps stay as they are;
- data (`DataFileJob`, one per output file): each source file's rows, row group by row group,
  `episode_index` and `index` shifted and `task_index` relabelled (lerobot's `update_data_df`),
  one row group per episode, in the arrow schema of the first shard's files (lerobot's round
  trip through pandas turns fixed-size lists into lists; values are equal). Shards written
  without lerobot's language columns get them from their sidecar's sub-tasks (write/language.py).
  The job also returns the pass-1 statistics of the rows it wrote (check/stats.py `Partial`), so
  the sidecar's exact statistics need no serial pass over the merged data;
- meta/episodes (`MetaPartJob` per 64 source files, then `MetaFileJob` per output file): each
  source file's rows with lerobot's `update_meta_data` changes made in arrow: indices and
  data/video file indices remapped, `stats/episode_index` and `stats/index` shifted,
  `stats/task_index` recomputed from the episode's tasks as lerobot does; written in row groups
  of 1,000 episodes (META_ROWS_PER_GROUP);
- `ShardRunJob` (one per RUN consecutive shards): their videos placed, and lerobot's
  `aggregate_stats` of their meta/stats.json at once (as lerobot's merge aggregates all of its
  inputs at once); the driver aggregates the runs' results the same way (one run: nothing more);
- info.json: lerobot's checks (same fps, robot type and `features_equal_for_merge`) and its
  `merge_video_feature_info_for_aggregate` (over the distinct video infos: the same result).

Roll-over follows lerobot's rule per source file (a new output file once output size + source
size >= the limit, sizes as `get_parquet_file_size_in_mb` reads them), so which rows go to which
output file is known from the sources' sizes alone, before any row is read; the output's size is
the sum of the sources it took. Where lerobot's merge records the meta/episodes file index from
before a roll-over, the rows here name the file they are in. Whatever runs the jobs (this
process one by one, a process pool, Ray) and in whatever order, the files are the same.
tests/rhinovla_data/write/test_merge.py compares every value with lerobot's merge, and the
jobs run in parallel with the serial result.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.write import language
from rhinovla_data.write import lerobot_format as lf
from rhinovla_data.write.lerobot_format import next_indices
from rhinovla_data.write.frame_columns import with_columns

SHIFTED_STATS = ("min", "max", "mean", "q01", "q10", "q50", "q90", "q99")  # lerobot's update_meta_data
TASK_QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
# meta/episodes row groups of at least 1,000 episodes (lerobot's merge: one per file, its writer: one per
# 10): ~1.8x faster to write than 100 (hundreds of stats columns, a cost per column chunk), and the open
# writer holds a footer entry per row group. The rows come memory-mapped from the parts, not copied.
META_ROWS_PER_GROUP = 1000
STATS_ROWS = 4096  # rows per statistics batch of a data job (its fixed costs are per batch, not per row)
RUN = 64  # shards per ShardRunJob: ~1,000 jobs for AgiBot World Beta's ~63,000 shards of 16 episodes
# The data files' size limit of a merge whose caller gives none (None: lerobot's 100 MB). Tests and
# bench/merge.py lower it so that a small run has several output files, the unit of the parallel merge.
DATA_FILES_SIZE_IN_MB: float | None = None
META_FILES_SIZE_IN_MB: float | None = None  # the same for meta/episodes (None: lerobot's 100 MB, whatever the data's)

Run = Callable[[Sequence[Callable[[], Any]]], list[Any]]  # runs jobs (callables), returns their results in order


def run_here(jobs: Sequence[Callable[[], Any]]) -> list[Any]:
    """Run the jobs one by one in this process (the serial merge)."""
    return [job() for job in jobs]


# -- facts: what the plan needs from each shard ---------------------------------------------------


@dataclass
class ShardFacts:
    """One finished shard as the merge plan needs it (read by `shard_facts` where the shard is)."""

    root: str
    info: dict  # its meta/info.json
    episodes: int
    frames: int
    tasks: list[str]  # by task_index
    data: list[tuple[int, int, float, bool]]  # (chunk, file, MB as lerobot measures it, has the language columns), as its episodes name them
    meta: list[tuple[str, float]]  # meta/episodes files (path relative to root, MB), sorted
    videos: dict[str, list[tuple[int, int]]]  # video key -> (chunk, file) its episodes name, sorted
    features_digest: str = ""  # sha256 of its features (the plan compares digests, not features)


def shard_facts(root: str | Path) -> ShardFacts:
    """The facts of the finished shard at `root` (a few small reads: info.json, tasks, meta/episodes refs, footers)."""
    get_parquet_file_size_in_mb, DEFAULT_DATA_PATH = lf.parquet_size_mb, lf.DEFAULT_DATA_PATH

    root = Path(root)
    info = _info(root)
    video_keys = [k for k, ft in info["features"].items() if ft.get("dtype") == "video"]
    meta_files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not meta_files:
        raise RhinoVLAError(f"{root}: no meta/episodes file; a finished shard has one")
    refs = pa.concat_tables([pq.read_table(f, columns=_ref_columns(f, pq.read_schema(f).names, video_keys)) for f in meta_files])
    data = []
    for chunk, file in _pairs(refs, "data"):
        path = root / DEFAULT_DATA_PATH.format(chunk_index=chunk, file_index=file)
        has = set(language.FEATURES) <= set(pq.read_schema(path).names)
        data.append((chunk, file, get_parquet_file_size_in_mb(path), has))
    return ShardFacts(
        root=str(root), info=info, episodes=refs.num_rows, frames=int(pc.sum(refs.column("length")).as_py() or 0),
        tasks=_task_names(root), data=data,
        meta=[(str(f.relative_to(root)), get_parquet_file_size_in_mb(f)) for f in meta_files],
        videos={k: _pairs(refs, f"videos/{k}") for k in video_keys},
        features_digest=hashlib.sha256(json.dumps(info["features"], sort_keys=True).encode()).hexdigest(),
    )


def _info(root: Path) -> dict:
    return json.loads((Path(root) / "meta" / "info.json").read_text(encoding="utf-8"))


def _task_names(root: Path) -> list[str]:
    """The shard's tasks by task_index (lerobot's load_tasks index: a task's position is its index)."""
    return pq.read_table(Path(root) / lf.DEFAULT_TASKS_PATH, columns=["task"]).column("task").to_pylist()


def _ref_columns(path: Path, have: list[str], video_keys: list[str]) -> list[str]:
    names = ["episode_index", "length", "data/chunk_index", "data/file_index"]
    names += [f"videos/{k}/{c}" for k in video_keys for c in ("chunk_index", "file_index")]
    missing = [n for n in names if n not in have]
    if missing:
        raise RhinoVLAError(f"{path}: no column {missing[0]} (rule: LeRobot v3.0 meta/episodes names every episode's files)")
    return names


def _pairs(refs: pa.Table, prefix: str) -> list[tuple[int, int]]:
    """The (chunk, file) pairs the shard's episodes name under `prefix`, sorted (as lerobot walks them)."""
    chunks, files = refs.column(f"{prefix}/chunk_index").to_pylist(), refs.column(f"{prefix}/file_index").to_pylist()
    return sorted(set(zip(chunks, files, strict=True)))


# -- the plan ---------------------------------------------------------------------------------------


@dataclass
class _Roll:
    """lerobot's append_or_create_parquet_file decision, from sizes alone: where each source goes."""

    max_mb: float
    chunks_size: int
    at: tuple[int, int] | None = None
    size_mb: float = 0.0

    def target(self, src_mb: float) -> tuple[tuple[int, int], bool]:
        """(output file of a source of `src_mb`, True when it starts a new output file)."""
        new = self.at is None or self.size_mb + src_mb >= self.max_mb
        if self.at is None:
            self.at = (0, 0)
        elif new:
            self.at = next_indices(*self.at, self.chunks_size)
            self.size_mb = 0.0
        self.size_mb += src_mb
        return self.at, new


@dataclass
class _Shift:
    """How one shard's rows change in the merge (lerobot's update_data_df / update_meta_data)."""

    episodes: int  # episodes before this shard
    frames: int  # frames before this shard
    relabel: np.ndarray  # the shard's task_index -> the merged one
    task_index: dict[str, int]  # the shard's task names -> the merged index


@dataclass
class DataFileJob:
    """Write one output data file from its source files (module doc); returns the rows' stats Partial."""

    dst: str
    schema: bytes  # the arrow schema, serialized: every job rebuilds it the same way (the file's footer keeps its bytes)
    fps: int
    sources: list[tuple[str, int, int, _Shift, bool]] = field(default_factory=list)  # (shard root, chunk, file, shift, has language)

    def __call__(self):
        from rhinovla_data.check.stats import Partial
        from rhinovla_data.contract.files import flat_vectors
        from rhinovla_data.contract.norm_stats import KINDS

        partial = Partial()
        vectors = [c for pair in KINDS.values() for c in pair]
        schema = pa.ipc.read_schema(pa.py_buffer(self.schema))
        path = Path(self.dst)
        path.parent.mkdir(parents=True, exist_ok=True)
        subtasks: dict[str, dict] = {}
        with pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=True) as writer:
            for root, chunk, file, shift, has_language in self.sources:
                src = f"{root}/{lf.DEFAULT_DATA_PATH.format(chunk_index=chunk, file_index=file)}"
                if not has_language and root not in subtasks:
                    subtasks[root] = _subtasks(Path(root))  # a shard of lerobot's writer: no language columns yet
                pf, row, pending = pq.ParquetFile(src), 0, []
                for g in range(pf.num_row_groups):
                    table = _shift_data(pf.read_row_group(g), shift, None if has_language else subtasks[root], self.fps)
                    table = _conform(table, schema, f"{src} row group {g}")
                    pending.append(table.select(vectors))
                    if sum(t.num_rows for t in pending) >= STATS_ROWS or g == pf.num_row_groups - 1:  # a few episodes per stats batch
                        batch = pa.concat_tables(pending)
                        cols = flat_vectors(batch, vectors)
                        partial.add({kind: (cols[v], cols[m].astype(bool)) for kind, (v, m) in KINDS.items()}, src, row)
                        row, pending = row + batch.num_rows, []
                    for part in _by_episode(table):
                        writer.write_table(part, row_group_size=max(part.num_rows, 1))
        return partial


@dataclass
class MetaPartJob:
    """lerobot's update_meta_data on up to RUN source meta/episodes files of one output file, into one
    Arrow IPC part (`part`, in the merge's scratch directory); returns each source's row count. Reading
    a source file costs ~15 ms (hundreds of columns), so this runs beside the data jobs, 64 sources each."""

    part: str
    at: tuple[int, int]
    schema: bytes  # serialized, as DataFileJob's
    sources: list[tuple[str, _Shift, dict, dict]] = field(default_factory=list)  # (file, shift, data_dst, video_dst)

    def __call__(self) -> list[int]:
        schema = pa.ipc.read_schema(pa.py_buffer(self.schema))
        tables = [_conform(_shift_meta(pq.read_table(src), shift, self.at, data_dst, video_dst), schema, src)
                  for src, shift, data_dst, video_dst in self.sources]
        Path(self.part).parent.mkdir(parents=True, exist_ok=True)
        with pa.OSFile(self.part, "wb") as sink, pa.ipc.new_file(sink, schema) as writer:
            for table in tables:
                writer.write_table(table)
        return [t.num_rows for t in tables]


@dataclass
class MetaFileJob:
    """Write one output meta/episodes file from its parts (MetaPartJob), the rows of successive source
    files gathered into row groups of at least META_ROWS_PER_GROUP episodes (a group ends where a source file does)."""

    dst: str
    schema: bytes
    parts: list[tuple[str, list[int]]]  # (part, rows of each of its source files)

    def __call__(self) -> None:
        path = Path(self.dst)
        path.parent.mkdir(parents=True, exist_ok=True)
        schema = pa.ipc.read_schema(pa.py_buffer(self.schema))
        pending: list[pa.Table] = []
        with pq.ParquetWriter(path, schema, compression="snappy", use_dictionary=True) as writer:
            for part, rows in self.parts:
                with pa.memory_map(part) as source:
                    table = pa.ipc.open_file(source).read_all()
                at = 0
                for n in rows:
                    pending.append(table.slice(at, n))
                    at += n
                    if sum(t.num_rows for t in pending) >= META_ROWS_PER_GROUP:
                        _write_gathered(writer, pending)
                        pending = []
            _write_gathered(writer, pending)


@dataclass
class ShardRunJob:
    """Place a run of shards' videos (hard links) and aggregate their meta/stats.json (lerobot's
    aggregate_stats, all at once); returns the aggregate (None when no shard has stats)."""

    roots: list[str]
    dst: str
    links: list[tuple[int, str, int, int, int, int]] = field(default_factory=list)  # (shard of roots, key, chunk, file, output chunk, file)

    def __call__(self) -> dict | None:
        video = lf.DEFAULT_VIDEO_PATH.format
        for shard, key, chunk, file, out_chunk, out_file in self.links:
            _place(Path(self.roots[shard]) / video(video_key=key, chunk_index=chunk, file_index=file),
                   Path(self.dst) / video(video_key=key, chunk_index=out_chunk, file_index=out_file))
        stats = [s for s in (lf.load_stats(Path(r)) for r in self.roots) if s is not None]
        return lf.aggregate_stats(stats) if len(stats) > 1 else (stats[0] if stats else None)


@dataclass
class MergePlan:
    """The merged dataset's metadata and the jobs that write its files (`plan_merge`)."""

    dst: Path
    info: Any  # lerobot_format.Info of the merged dataset (written by `finish`)
    tasks: dict[str, int]
    episodes: int
    frames: int
    data: list[DataFileJob]
    meta: list[MetaPartJob]
    runs: list[ShardRunJob]
    shifts: list[_Shift]  # per shard, in order
    scratch: Path  # the meta/episodes parts (removed by `close`)
    meta_files: list[tuple[str, list[int]]] = field(default_factory=list)  # output file -> its parts (indices into meta)

    @property
    def jobs(self) -> list[Callable[[], Any]]:
        """The first wave of jobs, independent of each other (they write different files)."""
        return [*self.meta, *self.data, *self.runs]

    def writers(self, results: list[Any]) -> list[MetaFileJob]:
        """The second wave: one job per output meta/episodes file, from the first wave's `results`."""
        rows = results[: len(self.meta)]
        return [MetaFileJob(dst, self.meta[parts[0]].schema, [(self.meta[k].part, rows[k]) for k in parts]) for dst, parts in self.meta_files]

    def finish(self, results: list[Any], *, write_stats: bool = True) -> tuple[dict | None, Any]:
        """Write tasks, info.json (and meta/stats.json unless `write_stats` is False) from the jobs'
        results (in `jobs` order). Returns (meta/stats.json as lerobot's write_stats writes it,
        the pass-1 statistics Partial of every row written)."""
        from rhinovla_data.check.stats import Partial

        partial = Partial()
        for p in results[len(self.meta): len(self.meta) + len(self.data)]:
            partial.merge(p)
        runs = [s for s in results[len(self.meta) + len(self.data):] if s is not None]
        stats = lf.aggregate_stats(runs) if len(runs) > 1 else (runs[0] if runs else None)
        if stats is not None:  # lerobot's order is a set's (it changes with the process); here: the features' order
            order = [k for k in self.info.features if k in stats]
            stats = {k: stats[k] for k in order + sorted(set(stats) - set(order))}
        lf.write_tasks(list(self.tasks), self.dst)  # insertion order: the task_index values 0, 1, ...
        self.info.total_tasks = len(self.tasks)
        self.info.total_episodes = self.episodes
        self.info.total_frames = self.frames
        self.info.splits = {"train": f"0:{self.episodes}"}
        lf.write_info(self.info, self.dst)
        if stats is not None and write_stats:
            lf.write_stats(stats, self.dst)
        return (None if stats is None else lf.serialize_dict(stats)), partial

    def close(self) -> None:
        """Remove the scratch parts (after the writers ran)."""
        shutil.rmtree(self.scratch, ignore_errors=True)


def plan_merge(
    facts: list[ShardFacts], dst: Path, repo_id: str, *, copied: Sequence[str] = (), data_files_size_in_mb: float | None = None,
    scratch: Path | None = None,
) -> MergePlan:
    """The merge of the shards of `facts`, in order, into a new dataset at `dst` (created, with its
    info.json; nothing else is written until the jobs run). Costs a few dict operations per shard.
    scratch: where the meta/episodes parts go (default: `.DST.merge-parts` beside `dst`)."""
    from rhinovla_data.write.encoding import mark_copied_features

    if not facts:
        raise ValueError("no shard to merge")
    first = facts[0].info
    features = _merged_features(facts)
    mark_copied_features(features, list(copied))
    if data_files_size_in_mb is None:
        data_files_size_in_mb = DATA_FILES_SIZE_IN_MB
    dst = Path(dst)
    meta = lf.DatasetMeta.create(dst, first["fps"], features, first["robot_type"], data_files_size_in_mb=data_files_size_in_mb)
    data_roll = _Roll(meta.data_files_size_in_mb, meta.chunks_size)
    # lerobot's limits for meta/episodes, whatever the data's
    meta_roll = _Roll(META_FILES_SIZE_IN_MB or lf.DEFAULT_DATA_FILE_SIZE_IN_MB, lf.DEFAULT_CHUNK_SIZE)
    data_schema = _data_schema(facts[0]).serialize().to_pybytes()
    meta_schema = pq.read_schema(Path(facts[0].root) / facts[0].meta[0][0]).serialize().to_pybytes()
    tasks: dict[str, int] = {}
    videos: dict[str, tuple[int, int] | None] = {k: None for k in meta.video_keys}
    data_jobs: list[DataFileJob] = []
    meta_jobs: list[MetaPartJob] = []
    meta_files: list[tuple[str, list[int]]] = []
    scratch = Path(scratch) if scratch is not None else dst.parent / f".{dst.name}.merge-parts"
    shutil.rmtree(scratch, ignore_errors=True)  # a killed merge's
    runs: list[ShardRunJob] = []
    shifts: list[_Shift] = []
    episodes = frames = 0
    out = str(dst)
    data_path, meta_path = lf.DEFAULT_DATA_PATH.format, lf.DEFAULT_EPISODES_PATH.format
    video_keys = list(meta.video_keys)
    for n, f in enumerate(facts):  # strings, not Paths: this loop runs once per shard on the driver (63,000 for AgiBot World Beta)
        root = f.root
        for task in f.tasks:  # the union in first-appearance order (a shard's relabelling needs only the shards before it)
            tasks.setdefault(task, len(tasks))
        shift = _Shift(episodes, frames, np.array([tasks[t] for t in f.tasks], dtype=np.int64), {t: tasks[t] for t in f.tasks})
        shifts.append(shift)
        if n % RUN == 0:
            runs.append(ShardRunJob([], out))
        run = runs[-1]
        run.roots.append(root)
        video_dst: dict[str, dict[tuple[int, int], tuple[int, int]]] = {}
        for key in video_keys:
            video_dst[key] = {}
            for src in f.videos.get(key, []):
                at = videos[key]
                at = (0, 0) if at is None else next_indices(*at, meta.chunks_size)
                videos[key] = at
                run.links.append((len(run.roots) - 1, key, *src, *at))
                video_dst[key][src] = at
        data_dst: dict[tuple[int, int], tuple[int, int]] = {}
        for chunk, file, size_mb, has_language in f.data:
            at, new = data_roll.target(size_mb)
            if new:
                data_jobs.append(DataFileJob(f"{out}/{data_path(chunk_index=at[0], file_index=at[1])}", data_schema, first["fps"]))
            data_jobs[-1].sources.append((root, chunk, file, shift, has_language))
            data_dst[(chunk, file)] = at
        for rel, size_mb in f.meta:
            at, new = meta_roll.target(size_mb)
            if new:
                meta_files.append((f"{out}/{meta_path(chunk_index=at[0], file_index=at[1])}", []))
            if new or len(meta_jobs[-1].sources) == RUN:
                meta_files[-1][1].append(len(meta_jobs))
                meta_jobs.append(MetaPartJob(str(scratch / f"part-{len(meta_jobs):06d}.arrow"), at, meta_schema))
            meta_jobs[-1].sources.append((f"{root}/{rel}", shift, data_dst, video_dst))
        episodes += f.episodes
        frames += f.frames
    return MergePlan(dst, meta.info, tasks, episodes, frames, data_jobs, meta_jobs, runs, shifts, scratch, meta_files)


def merge_shards(
    roots: list[Path], dst: Path, repo_id: str, *, write_stats: bool = True, copied: list[str] = (), data_files_size_in_mb: float | None = None,
    run: Run = run_here,
) -> dict | None:
    """Merge finished datasets at `roots`, in order, into a new dataset at `dst` (module doc).

    The sources must not change afterwards (their mp4s are hard-linked). Returns meta/stats.json as
    lerobot's write_stats writes it (written unless `write_stats` is False: a caller that rewrites
    it). copied: video keys marked as stream-copied in info.json (encoding.mark_copied_features);
    data_files_size_in_mb: as lerobot's aggregate_datasets takes it (None: lerobot's default);
    run: what runs the jobs (default: this process, one by one)."""
    facts = run([_FactsJob(str(r)) for r in roots])
    plan = plan_merge(facts, Path(dst), repo_id, copied=copied, data_files_size_in_mb=data_files_size_in_mb)
    results = run(plan.jobs)
    run(plan.writers(results))
    stats, _ = plan.finish(results, write_stats=write_stats)
    plan.close()
    return stats


@dataclass
class _FactsJob:
    root: str

    def __call__(self) -> ShardFacts:
        return shard_facts(self.root)


def _merged_features(facts: list[ShardFacts]) -> dict:
    """lerobot's validate_all_metadata and merge_video_feature_info_for_aggregate, over the distinct
    shard infos; the language columns are declared whether or not a shard has them (the merge
    writes them into every file)."""
    first = facts[0].info
    base = {k: v for k, v in first["features"].items() if k not in language.FEATURES}
    variants: dict[str, dict] = {}  # the distinct video infos, in order of first appearance
    seen: set[str] = set()
    for f in facts:
        info = f.info
        for name in ("fps", "robot_type"):
            if info[name] != first[name]:
                raise RhinoVLAError(f"{f.root}: {name} {info[name]!r}, the first shard's is {first[name]!r}; shards of one dataset share it")
        digest = f.features_digest
        if digest in seen:
            continue
        seen.add(digest)
        own = {k: v for k, v in info["features"].items() if k not in language.FEATURES}
        if not lf.features_equal_for_merge(base, own):
            diff = sorted(set(base) ^ set(own)) or sorted(k for k in base if base[k] != own.get(k))
            raise RhinoVLAError(f"{f.root}: its features differ from the first shard's ({', '.join(diff)}); shards of one dataset have the same features")
        videos = {k: v.get("info") for k, v in own.items() if v.get("dtype") == "video"}
        variants.setdefault(json.dumps(videos, sort_keys=True), own)
    features = lf.merge_video_feature_info(list(variants.values()))
    features.update(language.FEATURES)
    return features


def _data_schema(first: ShardFacts) -> pa.Schema:
    """The arrow schema of every output data file: the first shard's, with the language columns when
    it has none (what shifting its first row group gives)."""
    chunk, file, _, has_language = first.data[0]
    schema = pq.read_schema(Path(first.root) / lf.DEFAULT_DATA_PATH.format(chunk_index=chunk, file_index=file))
    if has_language:
        return schema
    empty = schema.empty_table()
    return with_columns(empty, language.table_columns(empty, {}, first.info["fps"])).schema


def _conform(table: pa.Table, schema: pa.Schema, where: str) -> pa.Table:
    if table.schema == schema:
        return table
    try:
        return table.select(schema.names).cast(schema)
    except (KeyError, ValueError, pa.ArrowInvalid, pa.ArrowNotImplementedError) as err:
        raise RhinoVLAError(f"{where}: its columns differ from the first shard's ({err}); shards of one dataset have one schema") from err


def _write_gathered(writer: pq.ParquetWriter, tables: list[pa.Table]) -> None:
    if tables:
        table = pa.concat_tables(tables) if len(tables) > 1 else tables[0]
        writer.write_table(table, row_group_size=max(table.num_rows, 1))


def _place(src: Path, dst: Path) -> None:
    """The shard's mp4 as a file of the merged dataset: a hard link, a copy across file systems."""
    if not src.is_file():
        raise RhinoVLAError(f"{src}: missing; the shard's meta/episodes names it")
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except FileExistsError:  # a job run again (its worker died after linking)
        if not os.path.samefile(src, dst):
            raise
    except OSError:
        shutil.copyfile(src, dst)


def _subtasks(root: Path) -> dict[int, list[dict]]:
    from rhinovla_data.contract.sidecar import iter_episodes

    return {int(e["episode_index"]): e.get("subtasks") or [] for e in iter_episodes(root)}


def _shift_data(table: pa.Table, shift: _Shift, subtasks: dict[int, list] | None, fps: int) -> pa.Table:
    """lerobot's update_data_df on a row group: episode and frame indices shifted, tasks relabelled."""
    if subtasks is not None:  # a shard without language columns: its sidecar's sub-tasks, per frame
        table = with_columns(table, language.table_columns(table, subtasks, fps))
    replace = {
        "episode_index": pc.add(table.column("episode_index"), shift.episodes),
        "index": pc.add(table.column("index"), shift.frames),
        "task_index": pa.array(shift.relabel[table.column("task_index").to_numpy()], type=table.schema.field("task_index").type),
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


def _shift_meta(table: pa.Table, shift: _Shift, at: tuple[int, int], data_dst: dict, video_dst: dict) -> pa.Table:
    """lerobot's update_meta_data on one source meta/episodes file, in arrow."""
    n = table.num_rows
    position = {name: i for i, name in enumerate(table.column_names)}  # once: hundreds of stats columns
    cols: dict[str, pa.Array | pa.ChunkedArray] = {
        "episode_index": pc.add(table.column("episode_index"), shift.episodes),
        "dataset_from_index": pc.add(table.column("dataset_from_index"), shift.frames),
        "dataset_to_index": pc.add(table.column("dataset_to_index"), shift.frames),
        "meta/episodes/chunk_index": pa.array(np.full(n, at[0], dtype=np.int64)),
        "meta/episodes/file_index": pa.array(np.full(n, at[1], dtype=np.int64)),
    }
    cols.update(_remapped(table, "data", data_dst))
    for key, mapping in video_dst.items():
        cols.update(_remapped(table, f"videos/{key}", mapping))
    for name, offset in (("episode_index", shift.episodes), ("index", shift.frames)):
        for stat in SHIFTED_STATS:
            col = f"stats/{name}/{stat}"
            if col in position:
                cols[col] = _map_lists(table.column(col), lambda flat, _lengths, o=offset: flat + o)
    if any(c.startswith("stats/task_index/") for c in position):
        ids = [np.array([shift.task_index[t] for t in tasks], dtype=np.float64) for tasks in table.column("tasks").to_pylist()]
        for stat in ("min", "max", "mean", "std", *TASK_QUANTILES):
            col = f"stats/task_index/{stat}"
            if col in position:
                values = np.array([_task_stat(i, stat) for i in ids])
                cols[col] = _map_lists(table.column(col), lambda _flat, lengths, x=values: np.repeat(x, lengths))  # np.full_like per cell
    columns = list(table.columns)  # one new table, not one per replaced column
    for name, column in cols.items():
        i = position[name]
        typ = table.schema.field(i).type
        columns[i] = column if column.type == typ else column.cast(typ, safe=False)
    return pa.Table.from_arrays(columns, schema=table.schema)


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
    if len(ids) == 1:  # the usual episode: one task; every statistic is its index (std 0), as numpy's are
        return 0.0 if stat == "std" else ids[0]
    if stat == "min":
        return ids.min()
    if stat == "max":
        return ids.max()
    if stat == "std":
        return ids.std()
    if stat in TASK_QUANTILES:
        return np.quantile(ids, TASK_QUANTILES[stat])
    return ids.mean()
