"""LeRobot v3.0 dataset files written once each: the file-level writer behind SlotDatasetWriter.

lerobot 0.6's `save_episode` appends every episode to the current mp4 by concatenating the
whole file so far with the new episode into a temp file (and a faststart pass), so each video
byte is rewritten about (episodes per file) / 2 times; meta/episodes, info.json and stats.json
are rewritten per episode too. `FileLevelDataset` keeps lerobot's layout and decisions and
writes each file once:

- data/chunk-XXX/file-YYY.parquet: one ParquetWriter per file, one row group per episode
  (as lerobot writes them), the same arrow schema (the `datasets` features of lerobot's
  `get_hf_features_from_features`, with their `huggingface` metadata) and the same roll-over
  rule (current file size + average bytes per frame x episode frames >= data_files_size_in_mb);
- videos/KEY/chunk-XXX/file-YYY.mp4: each episode's mp4 (a stream-copied view: its source mp4;
  an encoded view: the encoder's per-episode temp file) is muxed into the file once, when the
  episode is added: its packets appended, timestamps rebased so episode k starts where episode
  k-1 ends (what lerobot's concat demuxer does); the file is closed when full or at the end,
  with lerobot's roll-over rule (size so far + episode size >= video_files_size_in_mb) and its
  from/to timestamps (the running sum of each episode mp4's stream duration);
- meta/episodes/chunk-XXX/file-YYY.parquet: lerobot's rows (the same columns and table as
  `pa.Table.from_pydict` builds for lerobot: `rows_table`) written once per file;
- meta/tasks.parquet, meta/info.json (lerobot's own `create_empty_dataset_info` and
  `update_video_info`) and meta/stats.json (lerobot's `aggregate_stats`, folded per episode
  in the same order as lerobot) once, at `finalize`.

Documented differences from lerobot's writer (they change no value a reader gets): mp4s are
not faststart (moov at the end, as lerobot's first file of every key is too), row groups of
meta/episodes are one per file instead of one per 10 episodes, and the video roll-over uses
the sum of the episodes' mp4 sizes (lerobot: the size of the concatenated file, a few hundred
bytes of container headers less). tests/rhinovla_data/write/test_file_writer.py converts the
same episodes with both writers and compares everything else.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.check.stats import WrittenStats
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.norm_stats import KINDS
from rhinovla_data.write import lerobot_format as lf
from rhinovla_data.write.episode_stats import episode_stats, slot_masks

MB = 1024**2  # lerobot's get_file_size_in_mb


@dataclass
class PreparedEpisode:
    """An episode's columns and numeric statistics (FileLevelDataset.prepare), for the position `at`."""

    length: int
    tasks: list[str]
    data: dict[str, np.ndarray]
    stats: dict[str, dict]
    at: tuple[int, int, int]  # (episodes, frames, tasks) of the dataset when it was prepared


@dataclass
class _VideoFile:
    chunk: int
    file: int
    mux: Mp4Concat | None = None  # the file's episodes so far, muxed as they came
    size: int = 0  # bytes of the episodes' mp4s so far
    duration: float = 0.0  # seconds so far (lerobot's from_timestamp of the next episode)


next_indices = lf.next_indices  # lerobot's `update_chunk_file_indices`: the next (chunk, file)


class Mp4Concat:
    """Mux the first video stream of mp4 files into `dst`, one file at a time, as they come.

        cat = Mp4Concat(dst); seconds = cat.append(episode_mp4); ...; cat.close()

    Episode k's packets are shifted so that its first packet lands where episode k-1's stream
    ends (its stream duration; lerobot's concat demuxer places files the same way), so decoded
    frame i of episode k has timestamp from_timestamp(k) + i / fps. Every file must use the
    same codec parameters (the writer checks stream signatures before copying). The mp4 is
    written to a hidden partial file and renamed to `dst` by `close()`; `abort()` drops it.
    """

    def __init__(self, dst: Path):
        self.dst = Path(dst)
        self._tmp = self.dst.with_name(f".{self.dst.name}.partial")
        self._out = None
        self._stream = None
        self._offset = Fraction(0)  # seconds of the files appended so far

    def append(self, path: Path, demuxed: Any = None) -> float:
        """Mux one file's packets after the others'; returns its duration as lerobot's
        `get_video_duration_in_s` reads it (its from/to timestamps). `demuxed`: the file's packets
        as its copy check read them (encoding.Demuxed), muxed without reading the file again
        (the first file of each output is opened all the same: its stream is the template)."""
        import av

        from rhinovla_data.write.encoding import Demuxed

        if self._out is None:
            self.dst.parent.mkdir(parents=True, exist_ok=True)
            self._out = av.open(str(self._tmp), "w", format="mp4")
        if demuxed is not None and self._stream is not None:
            return self._mux(demuxed)
        with av.open(str(path)) as inp:
            s_in = inp.streams.video[0]
            if self._stream is None:
                self._stream = self._out.add_stream_from_template(s_in, opaque=True)
                self._stream.time_base = s_in.time_base
            return self._mux(Demuxed.of(s_in, inp, [p for p in inp.demux(s_in) if p.dts is not None]))  # (the demuxer's flush packet left out)

    def _mux(self, d: Any) -> float:
        """d: encoding.Demuxed. Its first frame shown where the stream so far ends (see the class doc)."""
        shift = round(self._offset / d.time_base) - d.start
        for packet in d.packets:
            packet.dts += shift
            if packet.pts is not None:
                packet.pts += shift
            packet.stream = self._stream
            self._out.mux(packet)
        d.packets = []  # muxed (the muxer took their data)
        self._offset += d.duration
        return float(d.duration)  # lerobot's float of the same quotient (int * Fraction, or int / 10**6)

    def close(self) -> None:
        if self._out is None:
            raise ValueError(f"{self.dst}: no file appended")
        self._out.close()
        self._out = None
        self._tmp.replace(self.dst)

    def abort(self) -> None:
        if self._out is not None:
            self._out.close()
            self._out = None
        self._tmp.unlink(missing_ok=True)


def concat_mp4(segments: list[Path], dst: Path) -> None:
    """Mux the first video stream of each mp4 into `dst`, one after the other, in one pass (Mp4Concat)."""
    if not segments:
        raise ValueError("no segments to concatenate")
    cat = Mp4Concat(dst)
    try:
        for path in segments:
            cat.append(path)
    except BaseException:
        cat.abort()
        raise
    cat.close()


class FileLevelDataset:
    """A LeRobot v3.0 dataset under construction at `root`, every file written once (module doc).

        ds = FileLevelDataset(root, repo_id, fps, features, robot_type, encoders)
        ds.add_episode(length, tasks, columns, videos)   # per episode
        ds.finalize()

    `features` are lerobot's user features (lerobot's defaults are added); `encoders` gives the
    VideoEncoderConfig recorded in info.json per video key (as lerobot's `update_video_info`).
    """

    def __init__(
        self, root: Path, repo_id: str, fps: int, features: dict, robot_type: str, encoders: dict[str, Any],
        frame_columns: dict[str, tuple[dict, pa.DataType]] | None = None,
    ):
        """frame_columns: name -> (info.json feature, arrow type) of columns lerobot's features do not
        type (its language columns), declared after lerobot's own, as set_frame_columns declares them."""
        from rhinovla_data.write.frame_columns import hf_metadata

        self.root = Path(root)
        self.meta = lf.DatasetMeta.create(self.root, fps, features, robot_type, write=False)  # info.json: written by finalize
        self.encoders = encoders
        self._schema = lf.hf_schema(self.meta.features)
        if self._schema is None:  # a feature our writer does not type (not one of the slot contract's): lerobot's own
            from lerobot.datasets.feature_utils import get_hf_features_from_features

            self._schema = get_hf_features_from_features(self.meta.features).arrow_schema
        self._columns = list(self._schema.names)
        extra = frame_columns or {}
        if extra:
            schema = pa.schema([*self._schema, *(pa.field(n, t) for n, (_, t) in extra.items())])
            metadata = hf_metadata(self._schema.metadata, schema, list(extra))
            self._schema = schema.with_metadata(metadata) if metadata else schema
            self._columns += list(extra)
            self.meta.info.features.update({n: ft for n, (ft, _) in extra.items()})
        self._stats: dict | None = None
        self._norm = WrittenStats()  # the sidecar's masked statistics, fed episode by episode
        self._tasks: dict[str, int] = {}
        self._frames = 0
        self._episodes = 0
        # data parquet
        self._data_at: tuple[int, int] | None = None
        self._data_writer: pq.ParquetWriter | None = None
        self._data_path: Path | None = None
        self._data_file_start = 0  # global index of the current data file's first frame
        # videos
        self._videos: dict[str, _VideoFile] = {}
        # meta/episodes
        self._meta_at = (0, 0)
        self._meta_rows: list[dict[str, Any]] = []
        self._meta_bytes = 0
        self._finalized = False

    # -- episodes --------------------------------------------------------------------------
    @property
    def total_episodes(self) -> int:
        return self._episodes

    def prepare(self, length: int, tasks: list[str], columns: dict[str, np.ndarray]) -> PreparedEpisode:
        """The episode's columns and their statistics, changing nothing: a caller computes them while
        its videos are still being checked, and hands them to add_episode (or drops them)."""
        meta = self.meta
        task_index = dict(self._tasks)
        for t in dict.fromkeys(tasks):
            task_index.setdefault(t, len(task_index))
        data = dict(columns)
        data.update(
            timestamp=np.arange(length) / meta.fps,  # lerobot: frame_index / fps in float64 (its stats), float32 in the parquet
            frame_index=np.arange(length, dtype=np.int64),
            episode_index=np.full(length, self._episodes, dtype=np.int64),
            index=np.arange(self._frames, self._frames + length, dtype=np.int64),
            task_index=np.array([task_index[t] for t in tasks], dtype=np.int64),
        )
        feats = {k: v for k, v in meta.features.items() if v["dtype"] not in ("video", "language")}  # lerobot gives language none
        stats = episode_stats({k: _stats_view(data[k], feats[k]) for k in feats if k in data}, feats, masks=slot_masks(data))
        return PreparedEpisode(length, tasks, data, stats, at=self._position())

    def _position(self) -> tuple[int, int, int]:
        return self._episodes, self._frames, len(self._tasks)

    def add_episode(
        self, length: int, tasks: list[str], columns: dict[str, np.ndarray], videos: dict[str, tuple[Path, dict | None, bool]],
        prepared: PreparedEpisode | None = None,
    ) -> None:
        """Append one episode.

        tasks: the task of every frame; columns: every user feature that is not a video, (length, ...)
        arrays; videos: key -> (episode mp4, its image statistics from the encoder or the copy
        check (lerobot's streaming-encoder format), True when the mp4 is a temp file to remove[,
        its packets as the copy check read them: encoding.Demuxed or None]);
        prepared: `prepare(length, tasks, columns)`, used when nothing was added since.
        """
        flatten_dict = lf.flatten_dict

        if prepared is None or prepared.at != self._position() or prepared.length != length or prepared.tasks != tasks:
            prepared = self.prepare(length, tasks, columns)
        meta = self.meta
        index = self._episodes
        for t in dict.fromkeys(tasks):
            self._tasks.setdefault(t, len(self._tasks))
        row: dict[str, Any] = {"episode_index": index, "tasks": list(set(tasks)), "length": length}
        row.update(self._write_data(prepared.data, length))
        self._norm.add({kind: (prepared.data[v], prepared.data[m]) for kind, (v, m) in KINDS.items() if v in prepared.data},
                       f"{self.root}: episode {index}")
        for key in meta.video_keys:
            path, _, temporary, *demuxed = videos[key]
            row.update(self._place_video(key, Path(path), temporary, *demuxed))
        row.update(flatten_dict({"stats": self._episode_stats(prepared.stats, videos)}))
        self._add_meta_row(row, length)
        self._frames += length
        self._episodes += 1
        meta.info.total_episodes = self._episodes
        meta.info.total_frames = self._frames

    def _episode_stats(self, numeric: dict[str, dict], videos) -> dict[str, dict]:
        """lerobot's episode statistics: compute_episode_stats' numbers on the non-video columns (in
        the features' order, as lerobot's episode buffer holds them; `prepare`), then the views' image stats."""
        aggregate_stats = lf.aggregate_stats

        stats = dict(numeric)
        for key in self.meta.video_keys:
            vs = videos[key][1]
            if vs is not None:
                norm = 1.0 if key in self.meta.depth_keys else 255.0
                stats[key] = {k: v if k == "count" else np.squeeze(v.reshape(1, -1, 1, 1) / norm, axis=0) for k, v in vs.items()}
        self._stats = aggregate_stats([self._stats, stats]) if self._stats is not None else stats
        return stats

    def _write_data(self, data: dict[str, np.ndarray], length: int) -> dict[str, int]:
        table = pa.Table.from_arrays([_arrow(data[n], self._schema.field(n).type) for n in self._columns], schema=self._schema)
        meta = self.meta
        if self._data_at is None:
            self._data_at = (0, 0)
            self._data_file_start = 0
        else:
            size_mb = self._data_path.stat().st_size / MB
            in_file = self._frames - self._data_file_start
            per_frame = size_mb / in_file if in_file > 0 else 0
            if size_mb + per_frame * length >= meta.data_files_size_in_mb:
                self._data_at = next_indices(*self._data_at, meta.chunks_size)
                self._close_data()
                self._data_file_start = self._frames
        chunk, file = self._data_at
        if self._data_writer is None:
            self._data_path = self.root / meta.data_path.format(chunk_index=chunk, file_index=file)
            self._data_path.parent.mkdir(parents=True, exist_ok=True)
            self._data_writer = pq.ParquetWriter(self._data_path, schema=table.schema, compression="snappy", use_dictionary=True)
        self._data_writer.write_table(table)
        return {"data/chunk_index": chunk, "data/file_index": file, "dataset_from_index": self._frames, "dataset_to_index": self._frames + length}

    def _close_data(self) -> None:
        if self._data_writer is not None:
            self._data_writer.close()
            self._data_writer = None

    def _place_video(self, key: str, path: Path, temporary: bool, demuxed: Any = None) -> dict[str, Any]:
        if not path.is_file():
            raise RhinoVLAError(f"{path}: the episode's video disappeared before it was written into the dataset")
        size = path.stat().st_size
        cur = self._videos.get(key)
        if cur is None:
            cur = self._videos[key] = _VideoFile(0, 0)
        elif cur.size / MB + size / MB >= self.meta.video_files_size_in_mb:
            self._close_video(cur)
            cur = self._videos[key] = _VideoFile(*next_indices(cur.chunk, cur.file, self.meta.chunks_size))
        if cur.mux is None:
            cur.mux = Mp4Concat(self.root / self.meta.video_path.format(video_key=key, chunk_index=cur.chunk, file_index=cur.file))
        start = cur.duration
        duration = cur.mux.append(path, demuxed)  # now, while the next episode's copies are still being checked
        if temporary:  # the encoder's own temp directory
            shutil.rmtree(path.parent, ignore_errors=True)
        cur.size += size
        cur.duration = start + duration
        return {
            f"videos/{key}/chunk_index": cur.chunk,
            f"videos/{key}/file_index": cur.file,
            f"videos/{key}/from_timestamp": start,
            f"videos/{key}/to_timestamp": start + duration,
        }

    @staticmethod
    def _close_video(vf: _VideoFile) -> None:
        if vf.mux is not None:
            vf.mux.close()
            vf.mux = None

    def _add_meta_row(self, row: dict[str, Any], length: int) -> None:
        # lerobot's rule (DatasetMetadata._save_episode_metadata): a new meta/episodes file once the
        # current one would reach data_files_size_in_mb; its size here is the rows' arrow size
        if self._meta_rows:
            size_mb = self._meta_bytes / MB
            per = size_mb / len(self._meta_rows)
            if size_mb + per >= self.meta.data_files_size_in_mb:
                self._flush_meta()
                self._meta_at = next_indices(*self._meta_at, self.meta.chunks_size)
        row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = self._meta_at
        self._meta_rows.append(row)
        self._meta_bytes += sum(np.asarray(v).nbytes if not isinstance(v, str) else len(v) for v in row.values())

    def _flush_meta(self) -> None:
        if not self._meta_rows:
            return
        chunk, file = self._meta_at
        path = self.root / lf.DEFAULT_EPISODES_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(rows_table(self._meta_rows), path, compression="snappy", use_dictionary=True)
        self._meta_rows, self._meta_bytes = [], 0

    # -- finish ----------------------------------------------------------------------------
    def finalize(self, copied: list[str] = (), write_stats: bool = True) -> None:
        """Write what is still buffered: the last mp4 of every view, meta/episodes, tasks, info, stats.

        copied: video keys marked as stream-copied in info.json (encoding.mark_copied_features) as
        it is written; write_stats=False leaves meta/stats.json to a caller that rewrites it anyway
        (it gets lerobot's document from `stats_document()`)."""
        from rhinovla_data.write.encoding import mark_copied_features

        if self._finalized:
            return
        self._close_data()
        for vf in self._videos.values():
            self._close_video(vf)
        self._flush_meta()
        meta = self.meta
        lf.write_tasks(list(self._tasks), self.root)  # insertion order: the task_index values 0, 1, ...
        meta.info.total_tasks = len(self._tasks)
        meta.info.splits = {"train": f"0:{self._episodes}"}
        for key in meta.video_keys:
            meta.update_video_info(key, video_encoder=self.encoders.get(key))
        mark_copied_features(meta.info.features, list(copied))
        lf.write_info(meta.info, self.root)
        if self._stats is not None and write_stats:
            lf.write_stats(self._stats, self.root)
        self._finalized = True

    def norm_stats(self) -> dict[str, Any]:
        """check.stats.dataset_norm_stats of the finalized dataset (the same numbers), mostly computed
        as its episodes were added."""
        return self._norm.stats(self.root)

    def stats_document(self) -> dict | None:
        """meta/stats.json as lerobot's write_stats would write it (None before any episode)."""
        return None if self._stats is None else lf.serialize_dict(self._stats)

    def abort(self) -> None:
        """Release the open data and video files (the caller removes the directory)."""
        self._close_data()
        for vf in self._videos.values():
            if vf.mux is not None:
                vf.mux.abort()
                vf.mux = None


def rows_table(rows: list[dict[str, Any]]) -> pa.Table:
    """lerobot's meta/episodes table: `pa.Table.from_pydict` of the rows' values as python lists
    (numpy arrays `.tolist()`ed), the same table. A column of numeric arrays of one shape and dtype
    is built from them directly: inferring its nested python lists cost ~1 ms a row (bench/convert.py's
    rows, 151 columns: 0.95 against 0.14 ms a row at 512 rows; both ~5 ms for 8 rows)."""
    combined: dict[str, list] = {}
    for r in rows:
        for k, v in r.items():
            combined.setdefault(k, []).append(v)
    return pa.Table.from_arrays([_inferred(vals) for vals in combined.values()], names=list(combined))


_AS_INFERRED = {"f": np.float64, "i": np.int64, "u": np.int64, "b": np.bool_}  # what pa.array infers from .tolist()'s python values


def _inferred(vals: list) -> pa.Array:
    """pa.array([v.tolist() if ndarray else v for v in vals]) (a uint64 past int64 or an empty
    dimension takes that path: their inference differs)."""
    first = vals[0]
    kind = first.dtype.kind if isinstance(first, np.ndarray) else None
    if (kind in _AS_INFERRED and first.ndim and first.size and not (kind == "u" and first.dtype.itemsize == 8)
            and all(isinstance(v, np.ndarray) and v.shape == first.shape and v.dtype == first.dtype for v in vals)):
        arr = pa.array(np.stack(vals).reshape(-1).astype(_AS_INFERRED[kind], copy=False))
        for d in reversed(first.shape):  # (n, d1, ..., dk): k nested lists, innermost first
            arr = pa.ListArray.from_arrays(pa.array(np.arange(0, len(arr) + 1, d, dtype=np.int32)), arr)
        return arr
    return pa.array([v.tolist() if isinstance(v, np.ndarray) else v for v in vals])


def _stats_view(values: np.ndarray, ft: dict) -> np.ndarray:
    """A column as lerobot's save_episode hands it to compute_episode_stats ((N,) for shape (1,))."""
    return values.reshape(len(values)) if tuple(ft["shape"]) == (1,) and ft["dtype"] != "string" else values


def _arrow(values: np.ndarray | pa.Array, typ: pa.DataType) -> pa.Array:
    """A (N, ...) numpy column as the arrow type `datasets` gives its feature (an arrow column as is)."""
    if isinstance(values, pa.Array):
        return values if values.type == typ else values.cast(typ)
    values = np.asarray(values)
    if pa.types.is_fixed_size_list(typ) or pa.types.is_list(typ):
        n = len(values)
        flat = values.reshape(n, -1)
        inner = pa.array(flat.reshape(-1), type=typ.value_type)
        arr = pa.FixedSizeListArray.from_arrays(inner, flat.shape[1])
        return arr if arr.type == typ else arr.cast(typ)
    return pa.array(values.reshape(len(values)).astype(typ.to_pandas_dtype(), copy=False), type=typ)
