"""Validation rules on a dataset's metadata: fps, the sidecar against the data and info.json, the
episode index, the quarantine list (SPEC section 3). Each function adds violations to a report.

Per-episode files are streamed (meta/episodes parquet by record batch, the sidecar's episodes
file line by line); what is kept per episode is one row count from the data (8 bytes).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.contract.columns import INSTANCE_ID
from rhinovla_data.contract.sidecar import EPISODES, QUARANTINE, SIDECAR, SidecarError, iter_episodes
from rhinovla_data.contract.tolerance import TOLERANCE_S  # lerobot's default `tolerance_s`
from rhinovla_data.check.report import ValidationReport

FPS_INT = "fps is a positive integer"
FPS_DATA = "fps matches timestamps and videos"
META_EPISODES = "meta/episodes match the data"
SIDECAR_EPISODES = "sidecar episodes match the data"
PROVENANCE = "sidecar mapping matches provenance"
QUARANTINE_RULE = "quarantine list well-formed"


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


def check_episode_index(report: ValidationReport, root: Path, info: dict[str, Any], rows_per_episode: np.ndarray) -> None:
    """meta/episodes has one row per episode, in order, whose length and data range are the data's rows."""
    cols = ["episode_index", "length", "dataset_from_index", "dataset_to_index"]
    n, start = 0, 0
    try:
        for row in episode_rows(root, cols):
            e, length = row.get("episode_index"), row.get("length")
            where = f"meta/episodes episode {e}"
            if e != n:
                report.add(META_EPISODES, where, f"row {n} holds episode_index {e} (rule: episodes 0..N-1 in order)")
            else:
                have = int(rows_per_episode[e]) if e < len(rows_per_episode) else 0
                if length != have:
                    report.add(META_EPISODES, where, f"length {length}, the data holds {have} rows of it")
            if (row.get("dataset_from_index"), row.get("dataset_to_index")) != (start, start + (length or 0)):
                report.add(META_EPISODES, where, f"data range [{row.get('dataset_from_index')}, {row.get('dataset_to_index')}), expected "
                           f"[{start}, {start + (length or 0)}) from the lengths before it")
            start += length or 0
            n += 1
    except (OSError, pa.ArrowException) as err:
        report.add(META_EPISODES, str(root / "meta" / "episodes"), f"unreadable ({type(err).__name__}: {err})")
        return
    if n != info.get("total_episodes"):
        report.add(META_EPISODES, "meta/episodes", f"{n} episodes, meta/info.json total_episodes is {info.get('total_episodes')!r}")
    if start != info.get("total_frames"):
        report.add(META_EPISODES, "meta/episodes", f"lengths sum to {start} frames, meta/info.json total_frames is {info.get('total_frames')!r}")


def check_sidecar_episodes(report: ValidationReport, root: Path, sidecar: dict[str, Any], rows_per_episode: np.ndarray) -> None:
    """One sidecar entry per episode, in order, each with the episode's length in the data."""
    n = 0
    where_file = EPISODES if (root / EPISODES).is_file() else f"{SIDECAR}.episodes"
    try:
        for entry in iter_episodes(root, sidecar):
            if not isinstance(entry, dict):
                report.add(SIDECAR_EPISODES, f"{where_file} entry {n}", f"a {type(entry).__name__}, not an object")
            else:
                if entry.get("episode_index") != n:
                    report.add(SIDECAR_EPISODES, f"{where_file} entry {n}", f"episode_index {entry.get('episode_index')!r}, expected {n} (entries in episode order)")
                have = int(rows_per_episode[n]) if n < len(rows_per_episode) else 0
                if entry.get("length") != have:
                    report.add(SIDECAR_EPISODES, f"{where_file} episode {n}", f"length {entry.get('length')!r}, the data holds {have} frames of it")
            n += 1
    except (SidecarError, OSError, UnicodeDecodeError) as err:
        report.add(SIDECAR_EPISODES, where_file, str(err))
        return
    if n != report.episodes:
        report.add(SIDECAR_EPISODES, where_file, f"{n} entries, the dataset has {report.episodes} episodes")
    declared = sidecar.get("episode_count")
    if declared is not None and declared != n:
        report.add(SIDECAR_EPISODES, f"{SIDECAR}.episode_count", f"{declared!r}, {where_file} has {n} entries")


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
