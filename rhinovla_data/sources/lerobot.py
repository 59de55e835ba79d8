"""LeRobot datasets read AS SOURCES (codebase v2.1 and v3.0): metadata, per-episode columns, videos.

    src = LeRobotSource("/data/archive.tar.gz")       # or an unpacked dataset directory
    src.version, src.fps, src.robot_type, src.features
    for ep in src.episodes:                            # LeRobotEpisode(index, length, tasks)
        cols = src.episode_columns(ep)                 # {"observation.state": (T, k) float32, ...}
        frames = src.video(ep, "observation.images.head")   # a rhinovla_data.sources.frames FrameSource
    src.close()                                        # or `with LeRobotSource(...) as src:`

Layouts read (from lerobot 0.6.1's own constants and its v2.1 -> v3.0 conversion script):
- v2.1: `meta/info.json` (`data_path` / `video_path` templates, `chunks_size`),
  `meta/episodes.jsonl` ({episode_index, tasks, length}), `meta/tasks.jsonl` ({task_index, task}),
  one parquet per episode (`data/chunk-000/episode_000000.parquet`) and one mp4 per episode and
  camera (`videos/chunk-000/<video_key>/episode_000000.mp4`, read with frames.VideoFile: frame i is
  row i).
- v3.0: `meta/episodes/chunk-*/file-*.parquet` (episode_index, tasks, length,
  dataset_from_index / dataset_to_index, data/chunk_index, data/file_index,
  videos/<key>/chunk_index, file_index, from_timestamp, to_timestamp), `meta/tasks.parquet`,
  `data/chunk-*/file-*.parquet` and `videos/<key>/chunk-*/file-*.mp4` shared by many episodes.
  Row i's frame is taken as lerobot takes it (VideoSegment): the frame nearest
  from_timestamp + timestamp[i], within lerobot's tolerance; to_timestamp is not used (releases
  set it to the last frame's time or one frame later). An mp4 holding one episode alone is a
  VideoFile, so the writer can stream-copy it.
Templates are filled with every placeholder lerobot's readers fill (TEMPLATE_FIELDS), whatever
the version (a v2.1 info.json written with {chunk_index}); an unknown one is named when info.json
is read. Video features may describe their stream under `info` or `video_info`, with shape
[H, W, C] or channel-first [C, H, W] (`video_info`, `video_shape`).
Before any file is parsed, the tree is searched for Git LFS pointer files (sources.lfs): a clone
without git-lfs is refused with the fix instead of failing on "invalid JSON" later.
A `.tar.gz` / `.tgz` / `.tar` archive is extracted into a temporary directory first (members
checked: no absolute paths, no `..`, no links or device files); the dataset is the archive's top
level or its single sub-directory holding `meta/info.json`. `close()` removes the extraction.

Column names (`column_names(field)`) come from the feature's `names`: a list of strings, a list
of lists (Unitree's v2.1 info.json writes `[[...]]`, unitreerobotics/unitree_IL_lerobot@3fed849e:
unitree_lerobot/utils/convert_unitree_json_to_lerobot.py), or a dict of lists (`{"motors": [...]}`,
lerobot's v1 -> v2 conversion for ALOHA); lists whose total length equals the width are joined.

Sub-fields (`field_descriptions`): AgiBot World 2026 (G2) archives describe which columns of a
vector feature (e.g. `observation.state`) hold which part of the robot, and the layout varies
per archive (169- and 162-wide states). The release writes them per feature as
`{"state/joint/position": {"description": "", "dimensions": 14, "indices": [30, ..., 43]}, ...}`
(as AgibotTech/genie_sim@10e391a7ada100b6cd04d4602f7d78cd3edd4fd1:scripts/convert_agibot_to_lerobot.py
writes them for the release, and BotRunner64/LOOM-data@36dd849dd1eb9ce87dfb59ad656c00147270ff66:
src/loom_data/sources/agibotworld2026.py reads them); a part a shard lacks has `"dimensions": 0,
"indices": []` and counts as absent. These shapes are accepted, all meaning the same thing:

    features[<field>]["field_descriptions"]   or   info["field_descriptions"][<field>]
      = {<name>: {"indices": [i, ...], "dimensions": k}, ...}   explicit column positions (the release)
      = {<name>: {"start": s, "end": e}, ...}              columns s .. e-1 (`end` EXCLUSIVE)
      = {<name>: [i, ...], ...}                            bare list of positions
      = [{"name": <name>, "indices": [...]} | {"name": <name>, "start": s, "end": e}, ...]

An entry may also carry `"names": [...]` (one per column) and any other keys (e.g. a
free-text `description`), which are ignored. Positions are 0-based within the field's width;
when a feature carries descriptions in both places the feature-level ones win. An entry that
breaks these rules raises LeRobotSourceError naming info.json, the field and the entry.
`subfield_columns(field, name)` returns the positions (None when the entry is absent) and
`subfield_column_names(field, name)` the entry's own `names`, else the feature's `names`
at those positions (None when neither names them).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import string
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.inputs import InputError, read_json, read_jsonl
from rhinovla_data.contract.lazy import lazy_import
from rhinovla_data.contract.text import TextError, as_text
from rhinovla_data.contract.scratch import make_scratch, remove_scratch
from rhinovla_data.contract.tolerance import TOLERANCE_S
from rhinovla_data.sources.frames import FrameSource, FrameSourceError, Probe, VideoFile, regular, settled
from rhinovla_data.sources.lerobot_images import ImageColumn
from rhinovla_data.sources.lfs import is_pointer, lfs_message, pointer_files

av = lazy_import("av")  # imported on first use: `--help` stays fast
pa = lazy_import("pyarrow")
pc = lazy_import("pyarrow.compute")
pq = lazy_import("pyarrow.parquet")

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")  # v2.0 is v2.1 without meta/episodes_stats.jsonl (stats.json instead)
ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar")
INFO = "meta/info.json"
# Placeholders lerobot's readers fill in `data_path` / `video_path`: {episode_chunk}, {episode_index},
# {video_key} (v2.1, lerobot <= 0.3 `get_data_file_path`), {chunk_index}, {file_index}, {video_key}
# (v3.0, lerobot 0.6 datasets/dataset_metadata.py). Every one is filled for both versions (a v2.1
# info.json written with v3.0 placeholders reads the same files); any other is a named error.
TEMPLATE_FIELDS = ("chunk_index", "episode_chunk", "episode_index", "file_index", "video_key")


class LeRobotSourceError(RhinoVLAError):
    """A LeRobot source dataset (or archive) cannot be read; the message names the file and rule."""


def is_archive(path: str | Path) -> bool:
    return Path(path).name.lower().endswith(ARCHIVE_SUFFIXES)


def archive_stem(path: str | Path) -> str:
    name = Path(path).name
    for suf in ARCHIVE_SUFFIXES:
        if name.lower().endswith(suf):
            return name[: -len(suf)]
    return name


DATASET_SUFFIXES = (".json", ".jsonl", ".parquet", ".mp4")  # the files a LeRobot dataset reads; other members stay packed
MAX_EXPANSION = 100  # extracted bytes per archive byte: media and parquet barely compress, a zero-filled bomb does ~1000x
MIN_EXTRACT_CAP = 256 << 20


MAX_MEMBERS = 100_000  # tar members (files and directories); a 10,000-episode v2.1 dataset with 4 cameras has ~50,000
MAX_NAME = 4096  # bytes of one member name (PATH_MAX); a GNU long-name or pax header longer than this is not read
MAX_DEPTH = 32  # path components of one member; a LeRobot dataset needs 5
MAX_HEADER = 1 << 20  # bytes of one pax extended header


class _CappedTarInfo(tarfile.TarInfo):
    """tarfile's member header, refusing a long-name or pax header that declares more than a name
    can need: tarfile would read it into memory whole (a 1 GB "name") before we see it."""

    def _proc_gnulong(self, tarfile_):
        if self.size > MAX_NAME:
            raise tarfile.HeaderError(f"a member name of {self.size:,} bytes (cap {MAX_NAME}; rule: no archive bombs)")
        return super()._proc_gnulong(tarfile_)

    def _proc_pax(self, tarfile_):
        if self.size > MAX_HEADER:
            raise tarfile.HeaderError(f"a pax header of {self.size:,} bytes (cap {MAX_HEADER:,}; rule: no archive bombs)")
        return super()._proc_pax(tarfile_)


def safe_extract(archive: str | Path, dest: str | Path) -> None:
    """Extract the dataset files of a tar archive after checking every member; raises LeRobotSourceError.

    Refused before anything is written: absolute paths, `..`, links and device files, a file
    given twice (which copy is meant is ambiguous), and more bytes than the dataset can need
    (MAX_EXPANSION x the archive's size, at least MIN_EXTRACT_CAP) or than the disk has free;
    more than MAX_MEMBERS members, names over MAX_NAME bytes or MAX_DEPTH directories deep
    (headers are read one at a time, so a bomb of millions of empty members stops at the cap).
    Only DATASET_SUFFIXES files (and directories) are extracted.
    """
    archive, dest = Path(archive), Path(dest)
    try:
        regular(archive, "archive")
    except FrameSourceError as err:
        raise LeRobotSourceError(str(err)) from None
    try:
        root = str(dest.resolve())
        with tarfile.open(archive, "r:*", tarinfo=_CappedTarInfo) as tar:
            members, seen = [], {}
            for count, m in enumerate(tar, 1):  # streamed: a header-count bomb stops at the cap, not after 2.5 M headers
                if count > MAX_MEMBERS:
                    raise LeRobotSourceError(
                        f"{archive}: more than {MAX_MEMBERS:,} members (rule: no archive bombs; a LeRobot dataset has a few files per "
                        "episode). If it is genuine, unpack it yourself and pass the folder"
                    )
                name = m.name
                parts = [p for p in name.replace("\\", "/").split("/") if p not in ("", ".")]
                if len(parts) > MAX_DEPTH:
                    raise LeRobotSourceError(f"{archive}: member {name[:120]!r}... is {len(parts)} directories deep (cap {MAX_DEPTH}; rule: no archive bombs)")
                if name.startswith(("/", "\\")) or Path(name).is_absolute() or ".." in parts:
                    raise LeRobotSourceError(f"{archive}: unsafe member {name!r} (absolute path or '..')")
                if not (m.isfile() or m.isdir()):
                    raise LeRobotSourceError(f"{archive}: unsafe member {name!r} (links and device files are refused)")
                # no link is ever extracted and nothing is yet, so a normalized path cannot leave `dest` but by its text
                target = os.path.normpath(os.path.join(root, name))
                if target != root and not target.startswith(root + os.sep):
                    raise LeRobotSourceError(f"{archive}: unsafe member {name!r} (escapes the extraction directory)")
                if m.isdir():
                    members.append(m)
                    continue
                key = Path(name).as_posix()
                if key in seen:
                    raise LeRobotSourceError(
                        f"{archive}: member {key!r} appears twice (rule: one copy of each file; which one is the dataset's is ambiguous)"
                    )
                seen[key] = m
                if name.lower().endswith(DATASET_SUFFIXES):
                    members.append(m)
            need = sum(m.size for m in members if m.isfile())
            cap = max(MIN_EXTRACT_CAP, MAX_EXPANSION * archive.stat().st_size)
            if need > cap:
                raise LeRobotSourceError(
                    f"{archive}: members declare {need / 2**20:.0f} MiB, over the cap of {cap / 2**20:.0f} MiB "
                    f"({MAX_EXPANSION}x the {archive.stat().st_size / 2**20:.1f} MiB archive; rule: no archive bombs). "
                    "If it is genuine, unpack it yourself and pass the folder"
                )
            free = shutil.disk_usage(dest).free
            if need > free:
                raise LeRobotSourceError(f"{archive}: extracting needs {need / 2**20:.0f} MiB, {dest} has {free / 2**20:.0f} MiB free")
            tar.extractall(dest, members=members, filter="data")
    except LeRobotSourceError:
        raise
    except (tarfile.TarError, OSError, EOFError) as err:
        raise LeRobotSourceError(f"{archive}: unreadable archive ({err})") from err


def _find_dataset_root(top: Path, label: str) -> Path:
    if os.path.lexists(top / INFO):  # not is_file: an info.json that is a FIFO or a directory is named when read
        return top
    found = [p.parent.parent for p in sorted(top.glob("*/meta/info.json"))] + [
        p.parent.parent for p in sorted(top.glob("*/*/meta/info.json"))
    ]
    if len(found) == 1:
        return found[0]
    if not found:
        raise LeRobotSourceError(f"{label}: not a LeRobot dataset (no {INFO})")
    raise LeRobotSourceError(f"{label}: holds {len(found)} LeRobot datasets; give one at a time")


# -- path templates ---------------------------------------------------------------------


def template_fields(template: str) -> list[str]:
    """The placeholder names of a `str.format` template (`{chunk_index:03d}` -> chunk_index)."""
    return [name for _, name, _, _ in string.Formatter().parse(template) if name is not None]


def fill_template(template: str, values: dict[str, Any], where: str) -> str:
    """`template` filled from `values`; a placeholder outside TEMPLATE_FIELDS (or one `values`
    lacks, or a bad format spec) raises LeRobotSourceError naming `where` and the placeholder."""
    for name in template_fields(template):
        base = name.split(".")[0].split("[")[0]
        if base not in TEMPLATE_FIELDS:
            raise LeRobotSourceError(
                f"{where} {template!r}: placeholder {{{name}}} is not one lerobot's readers fill (known: {', '.join(TEMPLATE_FIELDS)})"
            )
        if base not in values:
            raise LeRobotSourceError(f"{where} {template!r}: placeholder {{{name}}} has no value here")
    try:
        return template.format(**values)
    except (ValueError, KeyError, IndexError, TypeError, AttributeError) as err:
        raise LeRobotSourceError(f"{where} {template!r}: cannot be filled ({type(err).__name__}: {err})") from err


# -- column conversion ------------------------------------------------------------------


def _numeric(t: pa.DataType) -> bool:
    """A number or boolean, or a (nested) list of them: a column episode_columns reads."""
    while pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        t = t.value_type
    return pa.types.is_integer(t) or pa.types.is_floating(t) or pa.types.is_boolean(t)


def arrow_to_numpy(col: pa.ChunkedArray | pa.Array, name: str = "column") -> np.ndarray:
    """A parquet column as numpy: list columns -> (T, k), scalar columns -> (T,)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    t = arr.type
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t) or pa.types.is_large_list(t):
        if arr.null_count:
            raise LeRobotSourceError(f"column {name}: {arr.null_count} null row(s)")
        n = len(arr)
        if pa.types.is_fixed_size_list(t):
            k = t.list_size
        else:
            lengths = pc.list_value_length(arr).to_numpy(zero_copy_only=False)
            if n and (lengths != lengths[0]).any():
                raise LeRobotSourceError(f"column {name}: ragged rows (lengths {sorted(set(lengths.tolist()))})")
            k = int(lengths[0]) if n else 0
        flat = arr.flatten()
        if pa.types.is_list(flat.type) or pa.types.is_fixed_size_list(flat.type):
            inner = arrow_to_numpy(flat, name)
            return inner.reshape(n, k, *inner.shape[1:])
        return flat.to_numpy(zero_copy_only=False).reshape(n, k)
    return arr.to_numpy(zero_copy_only=False)


# -- v3.0 video segments ----------------------------------------------------------------


def _nearest(times: np.ndarray, want: np.ndarray) -> np.ndarray:
    """Index into the sorted `times` of the value nearest each of `want` (ties: the earlier)."""
    right = np.clip(np.searchsorted(times, want), 0, times.size - 1)
    left = np.clip(right - 1, 0, times.size - 1)
    return np.where(np.abs(times[left] - want) <= np.abs(times[right] - want), left, right)


@dataclass(frozen=True)
class VideoSegment:
    """Frames of one episode inside a shared mp4, addressed as lerobot addresses them.

    `times` holds one query time per data row, in the file's clock (lerobot 0.6
    datasets/dataset_reader.py `_query_videos`: `from_timestamp + timestamp`); row i's frame is the
    decoded frame whose presentation time is nearest times[i], and it must lie within
    `tolerance_s` of it (datasets/video_utils.py `decode_video_frames_pyav`: seek to the keyframe
    before the first query with a one-tick margin, decode forward, nearest frame, `min_ < tolerance_s`).
    `to_timestamp` plays no part: releases that set it to the last frame's time instead of one
    frame later read every frame, as lerobot reads them. A row with no frame within tolerance is
    named by `probe()` (demux only) before anything is decoded.
    """

    path: str
    times: tuple[float, ...]
    tolerance_s: float = TOLERANCE_S

    def _open(self):
        try:
            regular(self.path, "video file")
            container = av.open(self.path)
        except FileNotFoundError as err:
            raise FrameSourceError(f"{self.path}: file not found") from err
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt or unreadable video ({err})") from err
        if not container.streams.video:
            container.close()
            raise FrameSourceError(f"{self.path}: corrupt or unreadable video (no video stream)")
        return container

    def _seek(self, container, stream) -> None:
        first = min(self.times) if self.times else 0.0
        if stream.time_base and first > 0:
            container.seek(max(0, round(first / stream.time_base) - 1), backward=True, any_frame=False, stream=stream)

    def _check_order(self) -> np.ndarray:
        want = np.asarray(self.times, np.float64)
        if want.size > 1 and (f := np.flatnonzero(np.diff(want) < 0)).size:
            raise FrameSourceError(f"{self.path}: query times decrease at row {int(f[0]) + 1} (rule: an episode's timestamps increase)")
        return want

    def probe(self) -> Probe:
        """Matches every row to the nearest packet time (demux only, no decoding)."""
        want = self._check_order()
        try:
            with self._open() as container:
                stream = container.streams.video[0]
                self._seek(container, stream)
                tb = float(stream.time_base)
                last = float(want[-1]) if want.size else 0.0
                pts = []
                for packet in container.demux(stream):
                    if packet.pts is None or not packet.size:
                        continue
                    t = packet.pts * tb
                    pts.append(t)
                    if t >= last + 4.0:  # well past the last query (packets come in decode order)
                        break
                cc = stream.codec_context
                # no stream rate: rows are matched to frames by time (below), which is what must hold for a shared file
                probe = Probe(int(want.size), cc.height, cc.width, 3, "uint8")
        except FrameSourceError:
            raise
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt or unreadable video ({err})") from err
        if want.size:
            times = np.sort(np.asarray(pts, np.float64))
            if not times.size:
                raise FrameSourceError(f"{self.path}: no frame at or after {want[0]:.4f} s (the episode's first query time)")
            off = np.abs(times[_nearest(times, want)] - want)
            bad = np.flatnonzero(off >= self.tolerance_s)
            if bad.size:
                i = int(bad[0])
                raise FrameSourceError(
                    f"{self.path}: {bad.size} of {want.size} rows have no frame within {self.tolerance_s:g} s of their time "
                    f"(first: row {i} at {want[i]:.4f} s, nearest frame {off[i]:.4f} s away; rule: lerobot's tolerance, "
                    "LeRobotDataset refuses these rows too)"
                )
        return probe

    def frames(self) -> Iterator[np.ndarray]:
        """One frame per row, in row order (a frame nearest two rows is given twice)."""
        want = self._check_order()
        if not want.size:
            return
        try:
            with self._open() as container:
                stream = container.streams.video[0]
                stream.thread_type = "AUTO"
                self._seek(container, stream)
                i, prev = 0, None  # next row to serve; the previous decoded (frame, time)
                with settled(stream):
                    for frame in container.decode(stream):
                        if frame.pts is None:
                            continue
                        t = float(frame.pts * frame.time_base)
                        while i < want.size and want[i] <= t:  # rows between prev and this frame: the nearer one
                            use = prev if prev is not None and want[i] - prev[1] <= t - want[i] else (frame, t)
                            yield self._take(use, want[i], i)
                            i += 1
                        if i == want.size:
                            return
                        prev = (frame, t)
                while i < want.size and prev is not None:  # rows after the last frame
                    yield self._take(prev, want[i], i)
                    i += 1
                if i < want.size:
                    raise FrameSourceError(f"{self.path}: no frame decoded for row {i} at {want[i]:.4f} s")
        except FrameSourceError:
            raise
        except (av.error.FFmpegError, OSError, ValueError) as err:
            raise FrameSourceError(f"{self.path}: corrupt video, decoding failed ({err})") from err

    def _take(self, use: tuple[Any, float], t: float, row: int) -> np.ndarray:
        frame, ft = use
        if abs(ft - t) >= self.tolerance_s:
            raise FrameSourceError(
                f"{self.path}: row {row} at {t:.4f} s: nearest decoded frame is {abs(ft - t):.4f} s away (tolerance {self.tolerance_s:g} s)"
            )
        return frame.to_ndarray(format="rgb24")


# -- the source -------------------------------------------------------------------------


@dataclass(frozen=True)
class LeRobotEpisode:
    index: int
    length: int
    tasks: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict, repr=False, compare=False)  # the raw metadata row


@dataclass(frozen=True)
class SubField:
    name: str
    indices: tuple[int, ...]
    names: tuple[str, ...] | None = None


class LeRobotSource:
    """A LeRobot v2.1 or v3.0 dataset (directory or tar archive) read as a conversion source."""

    def __init__(self, root: str | Path):
        self.origin = Path(root)
        self._tmp: Path | None = None
        self._table_cache: tuple[Path, pa.Table] | None = None
        if not self.origin.exists():
            raise LeRobotSourceError(f"{self.origin}: does not exist")
        if self.origin.is_file():
            if not is_archive(self.origin):
                raise LeRobotSourceError(f"{self.origin}: not a directory or a {'/'.join(ARCHIVE_SUFFIXES)} archive")
            if is_pointer(self.origin):
                raise LeRobotSourceError(lfs_message(self.origin, [self.origin]))
            self._tmp = make_scratch(archive_stem(self.origin))  # removed by close(); a killed run's by the next run
            try:
                safe_extract(self.origin, self._tmp)
                self.root = _find_dataset_root(self._tmp, str(self.origin))
                self._refuse_lfs_pointers()
                self._load_meta()
            except BaseException:
                self.close()
                raise
        else:
            self.root = _find_dataset_root(self.origin, str(self.origin))
            self._refuse_lfs_pointers()
            self._load_meta()

    def _refuse_lfs_pointers(self) -> None:
        """A clone without git-lfs: refused before any file of the dataset is parsed."""
        found = pointer_files(self.root, DATASET_SUFFIXES)
        if found:
            raise LeRobotSourceError(lfs_message(self.root, found, self.describe, packed=self._tmp is not None))

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        self._table_cache = None
        if self._tmp is not None:
            remove_scratch(self._tmp)
            self._tmp = None

    def __enter__(self) -> LeRobotSource:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"LeRobotSource({str(self.origin)!r}, version={self.version!r}, episodes={len(self.episodes)})"

    @property
    def name(self) -> str:
        """The archive's name without suffix, or the directory name."""
        return archive_stem(self.origin)

    @property
    def info_path(self) -> str:
        """Where info.json is, as a user would name it (inside the archive when there is one)."""
        return self.describe(self.root / INFO)

    def episode_metadata(self, ep: LeRobotEpisode) -> dict[str, Any]:
        """What the sidecar records about a source episode read from this dataset."""
        return {"episode_index": ep.index, "codebase_version": self.version, "robot_type": self.robot_type}

    def describe(self, path: str | Path) -> str:
        """A path inside the dataset named relative to the archive (`x.tar.gz:meta/info.json`)."""
        p = Path(path)
        if self._tmp is not None and p.is_relative_to(self._tmp):
            return f"{self.origin}:{p.relative_to(self._tmp).as_posix()}"
        return str(p)

    # -- metadata ------------------------------------------------------------------------
    def _load_meta(self) -> None:
        info_file = self.root / INFO
        try:
            self.info: dict[str, Any] = read_json(info_file, "info.json")
        except InputError as err:  # a FIFO, not UTF-8, not JSON
            raise LeRobotSourceError(f"{self.describe(info_file)}: {err.problem}") from err
        if not isinstance(self.info, dict):
            raise LeRobotSourceError(f"{self.describe(info_file)}: must be a JSON object")
        self.version: str = str(self.info.get("codebase_version", ""))
        if self.version not in SUPPORTED_VERSIONS:
            raise LeRobotSourceError(
                f"{self.describe(info_file)}: codebase_version {self.version!r} not supported (reads {', '.join(SUPPORTED_VERSIONS)})"
            )
        self._check_layout()
        missing = [k for k in ("fps", "features", "data_path") if k not in self.info]
        if missing:
            raise LeRobotSourceError(f"{self.describe(info_file)}: missing {', '.join(missing)} (rule: lerobot's info.json names them)")
        fps = self.info["fps"]
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not math.isfinite(fps) or fps <= 0:
            raise LeRobotSourceError(f"{self.describe(info_file)}: fps {fps!r} is not a positive number")
        self.fps: float = float(fps)
        feats = self.info["features"]
        if not isinstance(feats, dict) or not all(isinstance(v, dict) for v in feats.values()):
            raise LeRobotSourceError(f"{self.describe(info_file)}: features must be an object of feature objects ({{name: {{dtype, shape, names}}}})")
        self.features: dict[str, dict[str, Any]] = dict(feats)
        self.robot_type: str | None = self.info.get("robot_type")
        chunks = self.info.get("chunks_size") or 1000
        if isinstance(chunks, bool) or not isinstance(chunks, int) or chunks <= 0:
            raise LeRobotSourceError(f"{self.describe(info_file)}: chunks_size {chunks!r} is not a positive integer")
        self.chunks_size: int = chunks
        for key in ("data_path", "video_path"):  # an unknown placeholder is named before any episode is read
            if self.info.get(key):
                if not isinstance(self.info[key], str):
                    raise LeRobotSourceError(f"{self.info_path}: {key} must be a string template, got {self.info[key]!r}")
                fill_template(self.info[key], dict.fromkeys(TEMPLATE_FIELDS, 0) | {"video_key": "k"}, f"{self.info_path}: {key}")
        self.tasks = self._load_tasks()
        self.episodes = self._load_v21() if self.per_episode_files else self._load_v30()
        if not self.episodes:
            declared = self.info.get("total_episodes")
            raise LeRobotSourceError(
                f"{self.describe(info_file)}: the dataset holds no episodes (total_episodes {declared!r}; "
                f"{'meta/episodes.jsonl' if self.per_episode_files else 'meta/episodes/'} lists none): nothing to convert"
            )
        self._by_index = {e.index: e for e in self.episodes}
        self._schemas: dict[Path, list[str]] = {}  # data file -> its column names (image views present?)
        self._video_users: dict[tuple[str, Path], int] = {}  # (video key, file) -> episodes stored in it (v3.0)

    @property
    def per_episode_files(self) -> bool:
        """v2.0 / v2.1: one data parquet and one mp4 per episode; v3.0: files shared by many episodes."""
        return self.version in ("v2.0", "v2.1")

    def _check_layout(self) -> None:
        """The files must be the declared version's (a v3.0 info.json over a v2.1 tree reads nothing right)."""
        meta = self.root / "meta"
        v2_files = (meta / "episodes.jsonl").is_file()
        v3_files = any((meta / "episodes").glob("chunk-*/file-*.parquet"))
        found = "v2.x (meta/episodes.jsonl)" if v2_files and not v3_files else "v3.0 (meta/episodes/*.parquet)" if v3_files and not v2_files else None
        if found and found.startswith("v2") == (not self.per_episode_files):
            raise LeRobotSourceError(
                f"{self.info_path}: codebase_version {self.version!r}, but the files are the {found} layout "
                "(rule: info.json's codebase_version says how the files are laid out; fix the version, or convert the dataset "
                "with lerobot's convert_dataset_v21_to_v30)"
            )

    def _load_tasks(self) -> dict[int, str]:
        """task_index -> text, from meta/tasks.parquet (v3.0) or meta/tasks.jsonl (v2.x), whichever the
        dataset has (some converters write the other one); {} when neither (episodes carry their tasks)."""
        tpath, jpath = self.root / "meta/tasks.parquet", self.root / "meta/tasks.jsonl"
        if tpath.exists() or tpath.is_symlink():  # a FIFO, a directory or a dangling link is named by _parquet
            df = self._parquet(tpath).to_pandas()
            if "task_index" not in df.columns:
                raise LeRobotSourceError(f"{self.describe(tpath)}: no task_index column (has: {', '.join(map(str, df.columns))})")
            texts = df["task"] if "task" in df.columns else df.index  # lerobot 0.6 writes the text as the index
            try:
                return {int(i): self._text(t, f"{self.describe(tpath)}: task_index {i}") for t, i in zip(texts, df["task_index"], strict=True)}
            except (TypeError, ValueError) as err:
                raise LeRobotSourceError(f"{self.describe(tpath)}: task_index must be integers ({err})") from err
        if jpath.exists() or jpath.is_symlink():
            tasks = {}
            for i, r in enumerate(self._jsonl("meta/tasks.jsonl"), 1):
                try:
                    tasks[int(r["task_index"])] = self._text(r["task"], f"{self.describe(jpath)}: row {i}.task")
                except (KeyError, TypeError, ValueError) as err:
                    raise LeRobotSourceError(f"{self.describe(jpath)}: bad row {r!r} (rule: {{task_index, task}}; {err!r})") from err
            return tasks
        return {}

    def _jsonl(self, rel: str) -> list[dict[str, Any]]:
        path = self.root / rel
        try:
            rows = read_jsonl(path, Path(rel).name)
        except InputError as err:  # missing, a FIFO, not UTF-8, a line that is not JSON
            raise LeRobotSourceError(f"{self.describe(path)}: {err.problem}") from err
        bad = next((i for i, r in enumerate(rows) if not isinstance(r, dict)), None)
        if bad is not None:
            raise LeRobotSourceError(f"{self.describe(path)}: row {bad + 1} is a {type(rows[bad]).__name__}, not a JSON object")
        return rows

    def _text(self, value: Any, where: str) -> str:
        """A task text of the metadata (contract.text: a list is joined; a number or mapping is refused)."""
        try:
            return as_text(value, where)[0]
        except TextError as err:
            raise LeRobotSourceError(str(err)) from err

    def _episode(self, r: Any, where: Path) -> LeRobotEpisode:
        """One episode metadata row ({episode_index, length, tasks: [text] | text | absent, ...})."""
        try:
            t = r.get("tasks") or []
            texts = tuple(self._text(x, f"{self.describe(where)}: episode {r.get('episode_index')!r}.tasks") for x in (t if isinstance(t, list) else [t]))
            return LeRobotEpisode(int(r["episode_index"]), int(r["length"]), texts, r)
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            raise LeRobotSourceError(f"{self.describe(where)}: bad row {r!r} (rule: {{episode_index, length, tasks}}; {err!r})") from err

    def _unique(self, episodes: list[LeRobotEpisode], where: Path) -> list[LeRobotEpisode]:
        seen: set[int] = set()
        for e in episodes:
            if e.index in seen:
                raise LeRobotSourceError(f"{self.describe(where)}: episode {e.index} is listed twice (rule: one row per episode)")
            seen.add(e.index)
        return sorted(episodes, key=lambda e: e.index)

    def _load_v21(self) -> list[LeRobotEpisode]:
        where = self.root / "meta/episodes.jsonl"
        return self._unique([self._episode(r, where) for r in self._jsonl("meta/episodes.jsonl")], where)

    def _parquet(self, path: Path, columns: list[str] | None = None) -> pa.Table:
        try:
            regular(path, "parquet file")
            return pq.read_table(path, columns=columns)
        except FrameSourceError as err:
            raise LeRobotSourceError(f"{self.describe(path)}: {str(err).removeprefix(f'{path}: ')}") from err
        except (pa.ArrowException, OSError) as err:  # truncated, garbled
            raise LeRobotSourceError(f"{self.describe(path)}: unreadable parquet ({err})") from err

    def _load_v30(self) -> list[LeRobotEpisode]:
        files = sorted((self.root / "meta/episodes").glob("chunk-*/file-*.parquet"))
        episodes = []
        for f in files:
            schema = self._parquet(f).schema
            cols = [c for c in schema.names if not c.startswith("stats/")]
            episodes += [self._episode(r, f) for r in self._parquet(f, cols).to_pylist()]
        return self._unique(episodes, self.root / "meta/episodes")

    def episode(self, index: int) -> LeRobotEpisode:
        if index not in self._by_index:
            raise KeyError(f"{self.origin}: no episode {index} (has {len(self.episodes)})")
        return self._by_index[index]

    def _ep(self, ep: LeRobotEpisode | int) -> LeRobotEpisode:
        return ep if isinstance(ep, LeRobotEpisode) else self.episode(int(ep))

    @property
    def video_keys(self) -> list[str]:
        return [k for k, v in self.features.items() if v.get("dtype") == "video"]

    @property
    def image_keys(self) -> list[str]:
        """`dtype: image` features: encoded images stored in the data parquet (sources.lerobot_images)."""
        return [k for k, v in self.features.items() if v.get("dtype") == "image"]

    @property
    def view_keys(self) -> list[str]:
        """Every camera feature a view can read: videos and images, in info.json's order."""
        return [k for k, v in self.features.items() if v.get("dtype") in ("video", "image")]

    # -- data ----------------------------------------------------------------------------
    def _placeholders(self, ep: LeRobotEpisode, prefix: str | None, key: str | None = None) -> dict[str, Any]:
        """Every TEMPLATE_FIELDS value for an episode's data file (prefix "data") or video (`videos/<key>`).

        v2.1 stores one file per episode in chunk episode_index // chunks_size, so chunk_index =
        episode_chunk and file_index = episode_index; v3.0 names the chunk and file in its episode
        metadata (`<prefix>/chunk_index`, `<prefix>/file_index`), and episode_chunk = chunk_index.
        """
        values: dict[str, Any] = {"episode_index": ep.index, "video_key": key}
        if self.per_episode_files:
            chunk = ep.index // self.chunks_size
            return values | {"episode_chunk": chunk, "chunk_index": chunk, "file_index": ep.index}
        cols = (f"{prefix}/chunk_index", f"{prefix}/file_index")
        missing = [c for c in cols if ep.meta.get(c) is None]
        if missing:
            raise LeRobotSourceError(
                f"{self.describe(self.root / 'meta/episodes')}: episode {ep.index} has no {' / '.join(missing)} (rule: v3.0 episode "
                "metadata names the chunk and file holding the episode)"
            )
        chunk, file = int(ep.meta[cols[0]]), int(ep.meta[cols[1]])
        return values | {"chunk_index": chunk, "episode_chunk": chunk, "file_index": file}

    def data_file(self, ep: LeRobotEpisode | int) -> Path:
        ep = self._ep(ep)
        return self.root / fill_template(self.info["data_path"], self._placeholders(ep, "data"), f"{self.info_path}: data_path")

    def _table(self, path: Path) -> pa.Table:
        if self._table_cache is not None and self._table_cache[0] == path:
            return self._table_cache[1]
        if not path.exists():
            raise LeRobotSourceError(f"{self.describe(path)}: data file missing")
        table = self._parquet(path)
        self._table_cache = (path, table)
        return table

    def _episode_table(self, ep: LeRobotEpisode) -> tuple[Path, pa.Table]:
        path = self.data_file(ep)
        table = self._table(path)
        if not self.per_episode_files and "episode_index" in table.column_names:
            table = table.filter(pc.equal(table["episode_index"], ep.index))
        elif "episode_index" in table.column_names:  # v2.1: one file per episode, named by its index
            held = pc.unique(table["episode_index"]).to_pylist()
            if held != [ep.index]:
                raise LeRobotSourceError(
                    f"{self.describe(path)}: episode_index column holds {', '.join(map(str, held[:5])) or 'nothing'}, the file is "
                    f"episode {ep.index}'s (rule: a data file holds its own episode's rows; a copy of another episode's file?)"
                )
        return path, table

    def episode_columns(self, ep: LeRobotEpisode | int) -> dict[str, np.ndarray]:
        """Every numeric column of the episode: vector features (T, k), scalars (T,) (lerobot stores a
        shape [1] feature as a scalar column). Image columns (read as views) and other non-numeric
        columns (strings, structs) are left out."""
        ep = self._ep(ep)
        path, table = self._episode_table(ep)
        out = {}
        for name in table.column_names:
            if (self.features.get(name) or {}).get("dtype") in ("image", "video") or not _numeric(table.schema.field(name).type):
                continue
            try:
                out[name] = arrow_to_numpy(table[name], f"{self.describe(path)}:{name}")
            except (pa.ArrowException, ValueError) as err:
                raise LeRobotSourceError(f"{self.describe(path)}: column {name}: unreadable ({err})") from err
        return out

    def timestamps(self, ep: LeRobotEpisode | int) -> np.ndarray:
        """(T,) float64 seconds: the episode's `timestamp` column, else frame_index / fps (a dataset without one)."""
        ep = self._ep(ep)
        path, table = self._episode_table(ep)
        if "timestamp" in table.column_names:
            try:
                return arrow_to_numpy(table["timestamp"], f"{self.describe(path)}:timestamp").reshape(-1).astype(np.float64)
            except (pa.ArrowException, ValueError) as err:
                raise LeRobotSourceError(f"{self.describe(path)}: column timestamp: unreadable ({err})") from err
        return np.arange(table.num_rows, dtype=np.float64) / self.fps

    # -- videos --------------------------------------------------------------------------
    def video_info(self, key: str) -> dict[str, Any]:
        """A video feature's stream description: `info`, or `video_info` as some v2.1 writers name it
        (WangzyNicole/Bimanual-Cloth-Manipulation@4c2af68:dataset/meta/info.json); {} when neither."""
        ft = self.features.get(key) or {}
        info = ft.get("info") if isinstance(ft.get("info"), dict) else ft.get("video_info")
        return dict(info) if isinstance(info, dict) else {}

    def view_shape(self, key: str) -> tuple[int, int, int] | None:
        """(height, width, channels) of a video or image feature (see video_shape); None when not declared."""
        return self.video_shape(key)

    def video_shape(self, key: str) -> tuple[int, int, int] | None:
        """(height, width, channels) of a video feature, whether its shape is written channel-last
        ([H, W, C], lerobot's writer) or channel-first ([3, H, W], with names [channel(s), height, width]);
        the stream's own `video.height` / `video.width` win when given. None when not declared."""
        ft = self.features.get(key) or {}
        shape, names = ft.get("shape"), ft.get("names")
        info = self.video_info(key)
        if not isinstance(shape, (list, tuple)) or len(shape) != 3 or not all(isinstance(x, int) for x in shape):
            h, w = info.get("video.height"), info.get("video.width")
            return (int(h), int(w), int(info.get("video.channels", 3))) if isinstance(h, int) and isinstance(w, int) else None
        first = str(names[0]).lower() if isinstance(names, list) and names else ""
        channel_first = first.startswith("channel") or (shape[0] in (1, 3, 4) and shape[2] not in (1, 3, 4))
        h, w, c = (shape[1], shape[2], shape[0]) if channel_first else tuple(shape)
        return (int(info.get("video.height", h)), int(info.get("video.width", w)), int(c))

    def video_path(self, ep: LeRobotEpisode | int, key: str) -> Path:
        ep = self._ep(ep)
        if key not in self.features or self.features[key].get("dtype") != "video":
            raise LeRobotSourceError(f"{self.info_path}: no video feature {key!r} (has: {', '.join(self.video_keys) or 'none'})")
        tmpl = self.info.get("video_path")
        if not tmpl:
            raise LeRobotSourceError(f"{self.info_path}: no video_path template")
        return self.root / fill_template(tmpl, self._placeholders(ep, f"videos/{key}", key), f"{self.info_path}: video_path")

    def has_video(self, ep: LeRobotEpisode | int, key: str) -> bool:
        """Does the episode have view `key`: its mp4 on disk (a cheap stat; a malformed template counts
        as absent), or for an image feature, its column in the episode's data file (the schema only)?"""
        if key in self.image_keys:
            return key in self._columns_of(self.data_file(self._ep(ep)))
        try:
            return self.video_path(ep, key).is_file()
        except LeRobotSourceError:
            return False

    def _columns_of(self, path: Path) -> list[str]:
        if path not in self._schemas:
            try:
                self._schemas[path] = list(pq.read_schema(path).names)
            except (pa.ArrowException, OSError):
                self._schemas[path] = []  # unreadable or absent: the episode's own read names why
        return self._schemas[path]

    def view_location(self, ep: LeRobotEpisode | int, key: str) -> str:
        """Where the episode's view `key` is read from, as a user names it (an mp4, or `<data file>:<column>`)."""
        ep = self._ep(ep)
        try:
            if key in self.image_keys:
                return f"{self.describe(self.data_file(ep))}:{key}"
            return self.describe(self.video_path(ep, key))
        except LeRobotSourceError as err:
            return str(err)

    def stray_videos(self, key: str, limit: int = 3) -> list[str]:
        """mp4s of video `key` under the dataset that are NOT where `video_path` puts any episode's
        (a release whose files were moved, e.g. `video/<key>/...` while the template says `videos/`);
        up to `limit`, relative to the root. For error messages: a search of the tree."""
        want = set()
        for e in self.episodes:
            with contextlib.suppress(LeRobotSourceError):
                want.add(self.video_path(e, key).resolve())
        found = []
        for p in sorted(self.root.rglob("*.mp4")):
            if key in p.relative_to(self.root).parts[:-1] and p.resolve() not in want:
                found.append(p.relative_to(self.root).as_posix())
                if len(found) == limit:
                    break
        return found

    def _episodes_in_file(self, key: str, path: Path) -> int:
        if not self._video_users:
            for e in self.episodes:
                for k in self.video_keys:
                    try:
                        p = self.video_path(e, k)
                    except LeRobotSourceError:
                        continue
                    self._video_users[(k, p)] = self._video_users.get((k, p), 0) + 1
        return self._video_users.get((key, path), 0)

    def video(self, ep: LeRobotEpisode | int, key: str) -> FrameSource:
        """The episode's frames of camera `key`, one per data row.

        v2.1: the per-episode mp4, frame i for row i. v3.0: a VideoSegment of the shared mp4,
        addressed as lerobot does (from_timestamp + the row's timestamp, lerobot's tolerance);
        when the rows' timestamps are not on the declared fps grid (recorded timing), at
        from_timestamp + i / fps instead, where lerobot's writer put row i's frame. An mp4 that
        holds this episode alone, from time 0 on the grid and with one frame per row, is
        returned as a VideoFile, so it is stream-copied like a v2.1 view.
        """
        ep = self._ep(ep)
        if key in self.image_keys:
            data, table = self._episode_table(ep)
            if key not in table.column_names:
                raise LeRobotSourceError(f"{self.describe(data)}: no column {key!r} for image feature {key}")
            return ImageColumn(f"{self.describe(data)}:{key}", table[key], self.view_shape(key), str(self.root))
        path = self.video_path(ep, key)
        if self.per_episode_files:
            return VideoFile(str(path))
        start = ep.meta.get(f"videos/{key}/from_timestamp")
        if start is None:
            raise LeRobotSourceError(f"{self.describe(self.root / 'meta/episodes')}: episode {ep.index} has no videos/{key}/from_timestamp")
        ts = self.timestamps(ep)
        grid = np.arange(ts.size) / self.fps
        on_grid = bool(ts.size) and float(np.abs(ts - ts[0] - grid).max()) < TOLERANCE_S
        times = float(start) + (ts if on_grid else grid)
        if on_grid and abs(times[0]) < TOLERANCE_S and path.is_file() and self._episodes_in_file(key, path) == 1:
            whole = VideoFile(str(path))
            with contextlib.suppress(FrameSourceError):
                if whole.probe().n_frames == ts.size:
                    return whole
        return VideoSegment(str(path), tuple(times.tolist()))

    # -- names and sub-fields ----------------------------------------------------------
    def width(self, field_name: str) -> int | None:
        shape = (self.features.get(field_name) or {}).get("shape")
        if not isinstance(shape, (list, tuple)) or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in shape):
            return None
        return int(np.prod(shape)) if shape else 1  # shape []: one value per row

    def column_names(self, field_name: str) -> list[str] | None:
        """Column names of a vector feature from its `names`, in any of the forms releases write:
        a flat list, a list of lists (Unitree's v2.1 info.json: `[[...]]`), or a dict of lists
        (`{"motors": [...]}`); lists whose total length equals the width are joined in order."""
        ft = self.features.get(field_name)
        if not ft or ft.get("dtype") in ("video", "image"):
            return None
        names, width = ft.get("names", ft.get("name")), self.width(field_name)  # RoboCOIN writes `name`
        if isinstance(names, dict):
            lists = list(names.values())
        elif isinstance(names, list) and names and all(isinstance(x, list) for x in names):
            lists = names
        elif isinstance(names, list):
            lists = [names]
        else:
            return None
        if not all(isinstance(v, list) and all(isinstance(x, str) for x in v) for v in lists):
            return None
        exact = [v for v in lists if len(v) == width]
        if len(exact) == 1:
            return list(exact[0])
        joined = [x for v in lists for x in v]
        return joined if lists and len(joined) == width else None

    def duplicate_names(self, field_name: str, subfield: str | None = None) -> list[str]:
        """Column names given to more than one column of the field (or sub-field): selecting them by
        name is ambiguous (e.g. any4lerobot's LIBERO state names two columns `gripper`)."""
        names = self.subfield_column_names(field_name, subfield) or []
        return sorted({n for n in names if names.count(n) > 1})

    def _raw_descriptions(self, field_name: str) -> Any:
        ft = self.features.get(field_name) or {}
        if "field_descriptions" in ft:
            return ft["field_descriptions"]
        top = self.info.get("field_descriptions")
        if isinstance(top, dict) and field_name in top:
            return top[field_name]
        return None

    def field_descriptions(self, field_name: str) -> dict[str, SubField] | None:
        """The field's sub-fields by name (see the module docstring), None when it has none."""
        raw = self._raw_descriptions(field_name)
        if raw is None:
            return None
        where = f"{self.info_path}: field_descriptions of {field_name}"
        width = self.width(field_name)
        if isinstance(raw, dict):
            items = list(raw.items())
        elif isinstance(raw, list):
            items = []
            for i, e in enumerate(raw):
                if not isinstance(e, dict) or not isinstance(e.get("name"), str):
                    raise LeRobotSourceError(f"{where}[{i}]: a list entry must be an object with a string `name`")
                items.append((e["name"], e))
        else:
            raise LeRobotSourceError(f"{where}: must be an object or a list, got {type(raw).__name__}")
        out: dict[str, SubField] = {}
        for name, spec in items:
            ew = f"{where}[{name!r}]"
            names = None
            if isinstance(spec, list):
                idx = spec
            elif isinstance(spec, dict):
                if "indices" in spec:
                    idx = spec["indices"]
                elif "start" in spec and "end" in spec:
                    s, e = spec["start"], spec["end"]
                    if not all(isinstance(x, int) and not isinstance(x, bool) for x in (s, e)) or not 0 <= s < e:
                        raise LeRobotSourceError(f"{ew}: start/end must be integers with 0 <= start < end (end exclusive), got {s!r}/{e!r}")
                    idx = list(range(s, e))
                else:
                    raise LeRobotSourceError(f"{ew}: give `indices` or `start`/`end`")
                names = spec.get("names")
            else:
                raise LeRobotSourceError(f"{ew}: expected an object or a list of indices, got {spec!r}")
            if isinstance(idx, list) and not idx:
                continue  # a part this archive does not record ("dimensions": 0, "indices": []): as if absent
            if not isinstance(idx, list) or not all(isinstance(x, int) and not isinstance(x, bool) and x >= 0 for x in idx):
                raise LeRobotSourceError(f"{ew}: indices must be a list of integers >= 0, got {idx!r}")
            dims = spec.get("dimensions") if isinstance(spec, dict) else None
            if dims is not None and dims != len(idx):
                raise LeRobotSourceError(f"{ew}: dimensions {dims!r} but {len(idx)} indices")
            if width is not None and max(idx) >= width:
                raise LeRobotSourceError(f"{ew}: index {max(idx)} outside the field's {width} columns")
            if len(set(idx)) != len(idx):
                raise LeRobotSourceError(f"{ew}: repeated indices {idx!r}")
            if names is not None and (not isinstance(names, list) or len(names) != len(idx) or not all(isinstance(x, str) for x in names)):
                raise LeRobotSourceError(f"{ew}: names must list one string per index ({len(idx)}), got {names!r}")
            if name in out:
                raise LeRobotSourceError(f"{ew}: duplicate entry")
            out[name] = SubField(name, tuple(idx), tuple(names) if names else None)
        return out

    def subfield_columns(self, field_name: str, subfield: str) -> list[int] | None:
        """Positions of a named sub-field's columns inside `field_name`; None when it is not described."""
        fd = self.field_descriptions(field_name)
        if not fd or subfield not in fd:
            return None
        return list(fd[subfield].indices)

    def subfield_column_names(self, field_name: str, subfield: str | None = None) -> list[str] | None:
        """Column names of a field, or of one of its sub-fields (the entry's `names`, else the feature's)."""
        if subfield is None:
            return self.column_names(field_name)
        fd = self.field_descriptions(field_name) or {}
        sf = fd.get(subfield)
        if sf is None:
            return None
        if sf.names:
            return list(sf.names)
        names = self.column_names(field_name)
        return [names[i] for i in sf.indices] if names else None
