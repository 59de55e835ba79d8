"""The reference trainer's copy of a dataset: what its pinned lerobot 0.5.1 opens.

The reference trainer (HUIXI-AI/RhinoVLA, pyproject.toml @ f9c9c975: `lerobot==0.5.1`) builds
`LeRobotDataset(repo_id, root, delta_timestamps=..., video_backend=..., tolerance_s=...)` on the
mapping's `root`. lerobot 0.5.1 turns every feature of info.json into a `datasets` feature and
knows no dtype "language": `datasets.features.features.string_to_arrow("language")` raises
"Neither language nor language_ seems to be a pyarrow data type" (lerobot 0.5.1
`datasets/feature_utils.py`, `get_hf_features_from_features`). Our datasets keep lerobot 0.6's
language columns, so the export is a COPY beside them, never an edit of the dataset:

    <dest>/data/chunk-*/file-*.parquet   the data files without the features lerobot 0.5.1 cannot
                                         type (their `huggingface` metadata too), plus the
                                         trainer's per-frame `valid_chunk_start` (int64)
    <dest>/meta/info.json                the same features minus those, plus valid_chunk_start
    <dest>/meta/episode_segments.parquet the sub-tasks, in the reference's own segment table
                                         (episode_index, segment_index, start_frame, end_frame
                                         exclusive, skill, action_text; read by its loader as
                                         `meta/episode_segments.parquet`)
    <dest>/meta/rhinovla_export.json     what was copied from where, left out and added
    everything else                      hard links to the dataset's files (videos, meta/episodes,
                                         tasks, stats); copies across file systems

The copy is built in a hidden sibling and renamed into place (an older export is replaced last).
"""

from __future__ import annotations

import json
import logging
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.contract.atomic import staging_dir, swap_into_place, write_json_atomic
from rhinovla_data.contract.sidecar import EPISODES, QUARANTINE, SIDECAR
from rhinovla_data.write.frame_columns import with_columns, without_columns, write_by_episode

log = logging.getLogger(__name__)

EXPORT_RECORD = "meta/rhinovla_export.json"
SEGMENTS = "meta/episode_segments.parquet"  # the reference loader's segment table (L72 _valid_intervals_mask)
# our own files, which describe the dataset with its language columns: not part of the copy
NOT_COPIED = {SIDECAR, EPISODES, QUARANTINE, "meta/norm.json", "meta/native72.yaml"}


def unreadable_by_lerobot_051(features: dict[str, dict]) -> list[str]:
    """Features whose dtype lerobot 0.5.1 cannot turn into a `datasets` type (lerobot 0.6's "language")."""
    from datasets.features.features import string_to_arrow

    out = []
    for key, ft in features.items():
        dtype = ft.get("dtype")
        if dtype in ("video", "image", "string"):
            continue
        try:
            string_to_arrow(dtype)
        except (ValueError, TypeError):
            out.append(key)
    return out


def link_or_copy(src: Path, dst: Path) -> bool:
    """Hard-link `src` at `dst` (same file system), else copy it; True when linked."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
        return True
    except OSError:
        shutil.copy2(src, dst)
        return False


def segment_table(episodes: list[dict[str, Any]]) -> pa.Table:
    """The reference's segment table from sidecar episode entries (their `subtasks`)."""
    rows = {"episode_index": [], "segment_index": [], "start_frame": [], "end_frame": [], "skill": [], "action_text": []}
    for e in episodes:
        for i, s in enumerate(sorted(e.get("subtasks") or [], key=lambda s: int(s["start_frame"]))):
            rows["episode_index"].append(int(e["episode_index"]))
            rows["segment_index"].append(i)
            rows["start_frame"].append(int(s["start_frame"]))
            rows["end_frame"].append(int(s.get("end_frame", e.get("length", s["start_frame"]))))
            rows["skill"].append(str(s.get("skill") or ""))
            rows["action_text"].append(str(s.get("text") or ""))
    types = {"skill": pa.string(), "action_text": pa.string()}
    return pa.table({k: pa.array(v, type=types.get(k, pa.int64())) for k, v in rows.items()})


def write_reference_copy(
    root: Path, dest: Path, *, columns: Callable[[pa.Table], dict[str, pa.Array]], features: dict[str, dict],
    episodes: list[dict[str, Any]], record: dict[str, Any], files: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Build the copy of the dataset at `root` at `dest` (see the module docstring).

    columns(table) -> {name: array} gives the added per-frame columns of one data table (declared
    by `features`); episodes: the sidecar's per-episode entries (sub-tasks); record: extra keys
    of meta/rhinovla_export.json; files: {relative path: text} written into the copy too (its
    norm.json and mapping, so they appear with it). Returns that record.
    """
    root, dest = Path(root).absolute(), Path(dest).absolute()
    if dest == root or root in dest.parents:
        raise ValueError(f"{dest}: the export must be outside the dataset {root}")
    info = json.loads((root / "meta" / "info.json").read_text(encoding="utf-8"))
    source_features = dict(info["features"])
    dropped = unreadable_by_lerobot_051(source_features)
    dest.parent.mkdir(parents=True, exist_ok=True)
    stage = staging_dir(dest)
    stage.mkdir()
    linked = copied = 0
    try:
        for src in sorted(p for p in root.rglob("*") if p.is_file()):
            rel = src.relative_to(root).as_posix()
            if rel in NOT_COPIED or rel == "meta/info.json" or rel.startswith(".") or "/." in rel:
                continue
            if rel.startswith("data/") and rel.endswith(".parquet"):
                table = without_columns(pq.read_table(src), dropped)
                (stage / rel).parent.mkdir(parents=True, exist_ok=True)
                write_by_episode(with_columns(table, columns(table)), stage / rel)
            elif link_or_copy(src, stage / rel):
                linked += 1
            else:
                copied += 1
        info["features"] = {k: v for k, v in info["features"].items() if k not in dropped} | features
        write_json_atomic(stage / "meta" / "info.json", info)
        pq.write_table(segment_table(episodes), stage / SEGMENTS)
        doc = {
            "format": "rhinovla-reference-export/1",
            "source": str(root),
            "left_out_features": {k: f"lerobot 0.5.1 has no dtype {ft['dtype']!r}" for k, ft in source_features.items() if k in dropped},
            "added_features": list(features),
            "subtasks": SEGMENTS,
            "files_linked": linked,
            "files_copied": copied,
            **record,
        }
        write_json_atomic(stage / EXPORT_RECORD, doc)
        for rel, text in (files or {}).items():
            (stage / rel).parent.mkdir(parents=True, exist_ok=True)
            (stage / rel).write_text(text, encoding="utf-8")
        if copied:
            log.info("%s: %d files copied (not on the file system of %s, so not hard-linked)", dest, copied, root)
        swap_into_place(stage, dest)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return doc
