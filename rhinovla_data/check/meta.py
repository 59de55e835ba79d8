"""Validation rules on a dataset's metadata: fps, the sidecar against the data and info.json, the
episode index, the quarantine list (SPEC section 3). Each function adds violations to a report.

Per-episode files are streamed (meta/episodes parquet by record batch, the sidecar's episodes
file line by line); what is kept per episode is one row count from the data (8 bytes).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.contract.columns import INSTANCE_ID
from rhinovla_data.contract.schema import SLOT_DIM
from rhinovla_data.contract.sidecar import EPISODES, QUARANTINE, SIDECAR, SidecarError, iter_episodes
from rhinovla_data.contract.tolerance import TOLERANCE_S  # lerobot's default `tolerance_s`
from rhinovla_data.check.report import ValidationReport

NO_TASK, SEVERAL_TASKS = -1, -2  # EpisodeFacts.task: no frame seen, frames of several tasks


@dataclass
class EpisodeFacts:
    """Per episode e < n: what the data holds of it (a few bytes each)."""

    n: int
    rows: np.ndarray = field(init=False)  # (n,) int64 rows of the episode
    file: np.ndarray = field(init=False)  # (n,) int32 index into `files` of the data file holding its rows (-1: none)
    task: np.ndarray = field(init=False)  # (n,) int64 task_index of its frames (NO_TASK, SEVERAL_TASKS)
    subtasks: np.ndarray = field(init=False)  # (n, 16) uint8 subtask_digest of its language rows
    files: list[str] = field(default_factory=list)  # data files, relative, in reading order
    language: bool = False  # every data file holds the language column
    counts: dict[str, np.ndarray] = field(default_factory=dict)  # mask key -> (72,) active frames per slot

    def __post_init__(self) -> None:
        self.rows = np.zeros(self.n, np.int64)
        self.file = np.full(self.n, -1, np.int32)
        self.task = np.full(self.n, NO_TASK, np.int64)
        self.subtasks = np.zeros((self.n, 16), np.uint8)
        self.counts = {"mask.state": np.zeros(SLOT_DIM, np.int64), "mask.action": np.zeros(SLOT_DIM, np.int64)}


def subtask_digest(subtasks: list[tuple[int, str]]) -> bytes:
    """16 bytes naming an episode's sub-tasks [(start_frame, text), ...] (the sidecar's and the data's are compared)."""
    return hashlib.blake2b(json.dumps(subtasks, ensure_ascii=False).encode(), digest_size=16).digest()

FPS_INT = "fps is a positive integer"
FPS_DATA = "fps matches timestamps and videos"
META_EPISODES = "meta/episodes match the data"
SIDECAR_EPISODES = "sidecar episodes match the data"
PROVENANCE = "sidecar mapping matches provenance"
QUARANTINE_RULE = "quarantine list well-formed"
TASKS = "task text agrees everywhere"
FILE_TARGETS = "meta/episodes files exist"
UNIQUE_SOURCES = "source episodes unique"
SUBTASKS = "sub-tasks match the language columns"
TASKS_FILE = "meta/tasks.parquet"


def _is_count(x: Any, positive: bool = False) -> bool:
    """An int (not a bool, not 30.0), > 0 with `positive`, else >= 0."""
    return type(x) is int and (x > 0 if positive else x >= 0)


def check_fps(report: ValidationReport, info: dict[str, Any], sidecar: dict[str, Any] | None) -> int | None:
    """info.json and sidecar fps are positive integers and agree, with every video feature's
    `video.fps`. Returns the dataset's fps, or None when it is not a positive integer."""
    fps = info.get("fps")
    if not _is_count(fps, positive=True):
        report.add(FPS_INT, "meta/info.json fps", f"{fps!r} (rule: a positive integer number of frames per second)")
        fps = None
    if sidecar is not None and "fps" in sidecar:
        sf = sidecar["fps"]
        if not _is_count(sf, positive=True):
            report.add(FPS_INT, f"{SIDECAR}.fps", f"{sf!r} (rule: a positive integer number of frames per second)")
        elif fps is not None and sf != fps:
            report.add(FPS_DATA, f"{SIDECAR}.fps", f"{sf} != meta/info.json fps {fps}")
    for key, ft in info.get("features", {}).items():
        vf = (ft.get("info") or {}).get("video.fps") if isinstance(ft, dict) and ft.get("dtype") == "video" else None
        if vf is not None and fps is not None and vf != fps:
            report.add(FPS_DATA, f"meta/info.json features.{key}.info.video.fps", f"{vf!r} != fps {fps}")
    return fps


def check_timestamps(report: ValidationReport, fps: int, ts: np.ndarray, frame: np.ndarray, episode: np.ndarray) -> None:
    """Every row's timestamp is frame_index / fps (as lerobot writes it, float32), within lerobot's tolerance."""
    want = (frame / fps).astype(np.float32).astype(np.float64)
    diff = np.abs(ts.astype(np.float64) - want)
    report.add_many(
        FPS_DATA, diff > TOLERANCE_S + np.spacing(want.astype(np.float32)),
        lambda i: (f"episode {episode[i[0]]} frame {frame[i[0]]}", f"timestamp {float(ts[i[0]]):.5f}s != frame_index / fps = {want[i[0]]:.5f}s ({fps} fps)"),
    )


def check_provenance(report: ValidationReport, info: dict[str, Any], sidecar: dict[str, Any]) -> None:
    """The sidecar's mapping, robot and instance_id are the ones recorded in info.json
    (features.instance_id.info, which lerobot's edit tools keep) and in the mapping document."""
    prov = ((info.get("features", {}).get(INSTANCE_ID) or {}).get("info")) or {}
    mapping = sidecar.get("mapping") if isinstance(sidecar.get("mapping"), dict) else {}
    doc = mapping.get("document") if isinstance(mapping.get("document"), dict) else {}
    pairs = [
        ("mapping.sha256", mapping.get("sha256"), "meta/info.json features.instance_id.info.rhinovla.mapping_sha256", prov.get("rhinovla.mapping_sha256")),
        ("mapping.file", mapping.get("file"), "meta/info.json features.instance_id.info.rhinovla.mapping_file", prov.get("rhinovla.mapping_file")),
        ("robot", sidecar.get("robot"), "meta/info.json features.instance_id.info.rhinovla.robot", prov.get("rhinovla.robot")),
        ("instance_id", sidecar.get("instance_id"), "meta/info.json features.instance_id.info.rhinovla.instance_id", prov.get("rhinovla.instance_id")),
        ("robot", sidecar.get("robot"), f"{SIDECAR}.mapping.document.robot", doc.get("robot")),
        ("instance_id", sidecar.get("instance_id"), f"{SIDECAR}.mapping.document.instance_id", doc.get("instance_id")),
    ]
    for key, got, where, want in pairs:
        if want is not None and got != want:
            report.add(PROVENANCE, f"{SIDECAR}.{key}", f"{got!r} != {where} {want!r} (the sidecar does not describe the mapping that wrote the data)")


def episode_rows(root: Path, columns: list[str], batch_rows: int = 65536):
    """meta/episodes rows as dicts (only `columns`), in file order, streamed by record batch."""
    for f in sorted((Path(root) / "meta" / "episodes").glob("chunk-*/file-*.parquet")):
        pf = pq.ParquetFile(f)
        have = [c for c in columns if c in pf.schema_arrow.names]
        for batch in pf.iter_batches(batch_size=batch_rows, columns=have):
            yield from batch.to_pylist()


def read_tasks(report: ValidationReport, root: Path, info: dict[str, Any]) -> dict[int, str] | None:
    """meta/tasks.parquet as {task_index: text}: one row per task, indices and texts unique, as
    many as info.json's total_tasks. None when it cannot be read (a violation names it)."""
    path = root / TASKS_FILE
    try:
        table = pq.read_table(path)
    except FileNotFoundError:
        report.add(TASKS, TASKS_FILE, "missing (lerobot reads each frame's task text from it)")
        return None
    except (OSError, pa.ArrowException) as err:
        report.add(TASKS, TASKS_FILE, f"unreadable ({type(err).__name__}: {err})")
        return None
    if not {"task_index", "task"} <= set(table.column_names):
        report.add(TASKS, TASKS_FILE, f"columns {table.column_names}, expected task_index and task")
        return None
    out: dict[int, str] = {}
    for i, t in zip(table.column("task_index").to_pylist(), table.column("task").to_pylist(), strict=True):
        if i in out:
            report.add(TASKS, f"{TASKS_FILE} task_index {i}", f"listed twice ({out[i]!r}, {t!r})")
        out[i] = t
    if len(set(out.values())) != len(out):
        report.add(TASKS, TASKS_FILE, "a task text is listed under two task indices")
    if info.get("total_tasks") is not None and info.get("total_tasks") != len(out):
        report.add(TASKS, TASKS_FILE, f"{len(out)} tasks, meta/info.json total_tasks is {info.get('total_tasks')!r}")
    return out


def _task_text(facts: EpisodeFacts, tasks: dict[int, str] | None, e: int) -> str | None:
    """The task text of episode e's frames (None when unknown or several)."""
    t = int(facts.task[e]) if e < facts.n else NO_TASK
    return tasks.get(t) if tasks is not None and t >= 0 else None


class _Targets:
    """Whether the files meta/episodes names exist (each path looked up once)."""

    def __init__(self, root: Path):
        self.root, self.seen = root, {}

    def exists(self, rel: str) -> bool:
        if rel not in self.seen:
            self.seen[rel] = (self.root / rel).is_file()
        return self.seen[rel]


def check_episode_index(report: ValidationReport, root: Path, info: dict[str, Any], facts: EpisodeFacts, tasks: dict[int, str] | None) -> None:
    """meta/episodes has one row per episode, in order, whose length and data range are the data's
    rows, whose data and video files exist (the data file holding its rows), and whose task list
    is the text of its frames' task_index."""
    video_keys = [k for k, ft in (info.get("features") or {}).items() if isinstance(ft, dict) and ft.get("dtype") == "video"]
    cols = ["episode_index", "length", "dataset_from_index", "dataset_to_index", "tasks", "data/chunk_index", "data/file_index"]
    cols += [f"videos/{k}/{c}" for k in video_keys for c in ("chunk_index", "file_index")]
    targets = _Targets(root)
    n, start = 0, 0
    try:
        for row in episode_rows(root, cols):
            e, length = row.get("episode_index"), row.get("length")
            where = f"meta/episodes episode {e}"
            if e != n:
                report.add(META_EPISODES, where, f"row {n} holds episode_index {e} (rule: episodes 0..N-1 in order)")
            else:
                have = int(facts.rows[e]) if e < facts.n else 0
                if length != have:
                    report.add(META_EPISODES, where, f"length {length}, the data holds {have} rows of it")
                _check_targets(report, where, row, info, video_keys, facts, e, targets)
                _check_episode_tasks(report, where, row.get("tasks"), facts, tasks, e)
            if (row.get("dataset_from_index"), row.get("dataset_to_index")) != (start, start + (length or 0)):
                report.add(META_EPISODES, where, f"data range [{row.get('dataset_from_index')}, {row.get('dataset_to_index')}), expected "
                           f"[{start}, {start + (length or 0)}) from the lengths before it")
            start += length if type(length) is int else 0
            n += 1
    except (OSError, pa.ArrowException) as err:
        report.add(META_EPISODES, str(root / "meta" / "episodes"), f"unreadable ({type(err).__name__}: {err})")
        return
    if n != info.get("total_episodes"):
        report.add(META_EPISODES, "meta/episodes", f"{n} episodes, meta/info.json total_episodes is {info.get('total_episodes')!r}")
    if start != info.get("total_frames"):
        report.add(META_EPISODES, "meta/episodes", f"lengths sum to {start} frames, meta/info.json total_frames is {info.get('total_frames')!r}")


def _check_targets(report: ValidationReport, where: str, row: dict[str, Any], info: dict[str, Any], video_keys: list[str],
                   facts: EpisodeFacts, e: int, targets: _Targets) -> None:
    """The data file and each video file named by an episode's chunk/file indices exist; the data file is the one holding its rows."""
    for what, pattern, prefix, key in [("data", info.get("data_path"), "data", None)] + [
            ("video", info.get("video_path"), f"videos/{k}", k) for k in video_keys]:
        chunk, file = row.get(f"{prefix}/chunk_index"), row.get(f"{prefix}/file_index")
        if not isinstance(pattern, str) or chunk is None or file is None:
            if pattern and (chunk is None or file is None):
                report.add(FILE_TARGETS, f"{where} {prefix}", "no chunk_index/file_index")
            continue
        try:
            rel = pattern.format(chunk_index=chunk, file_index=file, **({"video_key": key} if key else {}))
        except (KeyError, ValueError, IndexError) as err:
            report.add(FILE_TARGETS, f"meta/info.json {what}_path {pattern!r}", f"cannot name the file of {where} ({err})")
            continue
        if not targets.exists(rel):
            report.add(FILE_TARGETS, f"{where} {prefix}", f"chunk {chunk} file {file}: {rel} does not exist")
        elif key is None and 0 <= facts.file[e] < len(facts.files) and facts.files[facts.file[e]] != rel:
            report.add(FILE_TARGETS, f"{where} {prefix}", f"chunk {chunk} file {file} names {rel}, the episode's rows are in {facts.files[facts.file[e]]}")


def _check_episode_tasks(report: ValidationReport, where: str, listed: Any, facts: EpisodeFacts, tasks: dict[int, str] | None, e: int) -> None:
    if facts.task[e] == SEVERAL_TASKS or facts.task[e] == NO_TASK or tasks is None:
        return
    text = _task_text(facts, tasks, e)
    if text is None:
        report.add(TASKS, f"data episode {e}", f"task_index {int(facts.task[e])} is not in {TASKS_FILE}")
    elif listed != [text]:
        report.add(TASKS, f"{where} tasks", f"{listed!r}, its frames' task_index {int(facts.task[e])} is {text!r} in {TASKS_FILE}")


def check_sidecar_episodes(report: ValidationReport, root: Path, sidecar: dict[str, Any], facts: EpisodeFacts,
                           tasks: dict[int, str] | None, fps: int | None) -> None:
    """One sidecar entry per episode, in order, each with the episode's length, task text and
    sub-tasks in the data; no two entries claim the same source episode."""
    n = 0
    where_file = EPISODES if (root / EPISODES).is_file() else f"{SIDECAR}.episodes"
    sources = []  # 8-byte digests of the source ids (memory: 8 bytes per episode)
    try:
        for entry in iter_episodes(root, sidecar):
            if not isinstance(entry, dict):
                report.add(SIDECAR_EPISODES, f"{where_file} entry {n}", f"a {type(entry).__name__}, not an object")
            else:
                if entry.get("episode_index") != n:
                    report.add(SIDECAR_EPISODES, f"{where_file} entry {n}", f"episode_index {entry.get('episode_index')!r}, expected {n} (entries in episode order)")
                have = int(facts.rows[n]) if n < facts.n else 0
                if entry.get("length") != have:
                    report.add(SIDECAR_EPISODES, f"{where_file} episode {n}", f"length {entry.get('length')!r}, the data holds {have} frames of it")
                text = _task_text(facts, tasks, n) if n < facts.n else None
                if text is not None and entry.get("task") != text:
                    report.add(TASKS, f"{where_file} episode {n} task", f"{str(entry.get('task'))[:80]!r}, its frames' task is {text[:80]!r} in {TASKS_FILE}")
                if facts.language and fps is not None and n < facts.n:
                    subs = entry.get("subtasks") if isinstance(entry.get("subtasks"), list) else []
                    pairs = sorted(((s.get("start_frame"), str(s.get("text"))) for s in subs if isinstance(s, dict)), key=lambda p: p[0] if isinstance(p[0], int) else -1)
                    if subtask_digest(pairs) != facts.subtasks[n].tobytes():
                        report.add(SUBTASKS, f"{where_file} episode {n} subtasks",
                                   f"{[p[1] for p in pairs][:4]} starting at frames {[p[0] for p in pairs][:4]} differ from the sub-task rows of the data's "
                                   "language_persistent column")
                if entry.get("source") is not None:
                    sources.append(int.from_bytes(hashlib.blake2b(str(entry["source"]).encode(), digest_size=8).digest(), "little"))
            n += 1
    except (SidecarError, OSError, UnicodeDecodeError) as err:
        report.add(SIDECAR_EPISODES, where_file, str(err))
        return
    if n != report.episodes:
        report.add(SIDECAR_EPISODES, where_file, f"{n} entries, the dataset has {report.episodes} episodes")
    declared = sidecar.get("episode_count")
    if declared is not None and declared != n:
        report.add(SIDECAR_EPISODES, f"{SIDECAR}.episode_count", f"{declared!r}, {where_file} has {n} entries")
    _check_unique_sources(report, root, sidecar, np.asarray(sources, np.uint64), where_file)


def _check_unique_sources(report: ValidationReport, root: Path, sidecar: dict[str, Any], digests: np.ndarray, where_file: str) -> None:
    """Two entries naming the same source episode: named in a second pass, only when the digests collide."""
    ordered = np.sort(digests)
    dup = set(ordered[1:][ordered[1:] == ordered[:-1]].tolist())
    if not dup:
        return
    first: dict[str, int] = {}
    for entry in iter_episodes(root, sidecar):
        src = entry.get("source") if isinstance(entry, dict) else None
        if src is None or int.from_bytes(hashlib.blake2b(str(src).encode(), digest_size=8).digest(), "little") not in dup:
            continue
        e = entry.get("episode_index")
        if src in first:
            report.add(UNIQUE_SOURCES, f"{where_file} episode {e}", f"source {src!r} is also episode {first[src]} (rule: each source episode converted once)")
        else:
            first[src] = e


def check_quarantine(report: ValidationReport, root: Path, sidecar: dict[str, Any] | None) -> None:
    """meta/quarantine.json: {"count": N, "episodes": [{"episode": str, "file": str|null, "reasons": [str, ...]}]},
    count == len(episodes) == the sidecar's `quarantined`."""
    path = root / QUARANTINE
    recorded = sidecar.get("quarantined") if sidecar is not None else None
    if recorded is not None and not _is_count(recorded):
        report.add(QUARANTINE_RULE, f"{SIDECAR}.quarantined", f"{recorded!r} (rule: a count of episodes)")
        recorded = None
    if not path.is_file():
        if recorded:
            report.add(QUARANTINE_RULE, QUARANTINE, f"missing, the sidecar records {recorded} quarantined episode(s)")
        return
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add(QUARANTINE_RULE, QUARANTINE, f"not valid JSON ({err})")
        return
    if not isinstance(doc, dict) or not isinstance(doc.get("episodes"), list) or not _is_count(doc.get("count")):
        report.add(QUARANTINE_RULE, QUARANTINE, 'expected {"count": int, "episodes": [...]}, got ' + json.dumps(doc)[:120])
        return
    for i, e in enumerate(doc["episodes"]):
        where = f"{QUARANTINE} episodes[{i}]"
        if not isinstance(e, dict):
            report.add(QUARANTINE_RULE, where, f"a {type(e).__name__}, not an object")
            continue
        if not isinstance(e.get("episode"), str) or not e["episode"]:
            report.add(QUARANTINE_RULE, f"{where}.episode", f"{e.get('episode')!r} (rule: the source episode id, a non-empty string)")
        if e.get("file") is not None and not isinstance(e["file"], str):
            report.add(QUARANTINE_RULE, f"{where}.file", f"{e['file']!r} (rule: a path or null)")
        reasons = e.get("reasons")
        if not isinstance(reasons, list) or not reasons or not all(isinstance(r, str) and r for r in reasons):
            report.add(QUARANTINE_RULE, f"{where}.reasons", f"{reasons!r} (rule: a non-empty list of non-empty strings)")
    if doc["count"] != len(doc["episodes"]):
        report.add(QUARANTINE_RULE, f"{QUARANTINE}.count", f"{doc['count']}, the list holds {len(doc['episodes'])} episodes")
    if recorded is not None and recorded != len(doc["episodes"]):
        report.add(QUARANTINE_RULE, f"{SIDECAR}.quarantined", f"{recorded}, {QUARANTINE} lists {len(doc['episodes'])} episodes")
