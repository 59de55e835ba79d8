"""Sub-task annotations in lerobot 0.6's own language columns (SPEC section 3).

lerobot 0.6 keeps language annotations in two data-parquet columns declared in info.json with
dtype "language" (lerobot.datasets.language): `language_persistent` holds, on EVERY frame of an
episode, the episode's whole list of persistent rows (style `subtask` among them), each row
`{role, content, style, timestamp, camera, tool_calls}` with `timestamp` the episode-relative
second at which it becomes active; `language_events` holds rows firing at that frame. Sub-task
i of an episode becomes the row `{role: assistant, content: text, style: subtask, timestamp:
start_frame / fps}` (as lerobot's own annotation pipeline writes them, snapped to a frame).

The file-level writer puts the columns in each data file as it writes it (`episode_columns`);
otherwise (lerobot's writer, merged shards) they are added to the finished dataset (as
`lerobot-annotate` does), one row group per episode, each file rewritten to a temp file and renamed. They survive lerobot's edit tools,
so `read_subtasks` recovers the annotations when the sidecar is rebuilt.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from rhinovla_data.write.frame_columns import set_frame_columns

PERSISTENT, EVENTS = "language_persistent", "language_events"  # lerobot.datasets.language.LANGUAGE_COLUMNS
FEATURES = {name: {"dtype": "language", "shape": [1], "names": None} for name in (PERSISTENT, EVENTS)}


def subtask_rows(subtasks: list[dict[str, Any]], fps: int) -> list[dict[str, Any]]:
    """The persistent language rows of one episode's sub-tasks, sorted as lerobot sorts them."""
    rows = [
        {"role": "assistant", "content": str(s["text"]), "style": "subtask", "timestamp": float(s["start_frame"]) / fps,
         "camera": None, "tool_calls": None}
        for s in subtasks
    ]
    return sorted(rows, key=lambda r: (r["timestamp"], r["style"], r["role"]))


def write_language_columns(root: str | Path, episodes: list[dict[str, Any]], fps: int) -> None:
    """Add (or replace) both language columns in every data file; `episodes` are sidecar entries."""
    per_episode = {int(e["episode_index"]): e.get("subtasks") or [] for e in episodes}
    set_frame_columns(root, lambda table: table_columns(table, per_episode, fps), FEATURES)


def table_columns(table: pa.Table, subtasks: dict[int, list[dict[str, Any]]], fps: int) -> dict[str, pa.Array]:
    """Both language columns for the rows of a data table, from each episode_index's sub-tasks."""
    ep = table.column("episode_index").to_pylist()
    rows = {e: subtask_rows(subtasks.get(e, []), fps) for e in dict.fromkeys(ep)}
    return _columns([rows[e] for e in ep])


def episode_columns(subtasks: list[dict[str, Any]], length: int, fps: int) -> dict[str, pa.Array]:
    """Both language columns of one episode of `length` frames (what write_language_columns gives it),
    for a writer that puts them in the data file as it writes it."""
    rows = subtask_rows(subtasks, fps)
    return _columns([rows] * length)


def arrow_types() -> dict[str, pa.DataType]:
    """The arrow type of each language column."""
    return {PERSISTENT: pa.list_(_row_type(with_timestamp=True)), EVENTS: pa.list_(_row_type(with_timestamp=False))}


def has_language_columns(root: str | Path) -> bool:
    """True when every data file already holds both language columns (written with the data)."""
    files = sorted((Path(root) / "data").glob("chunk-*/file-*.parquet"))
    return bool(files) and all({PERSISTENT, EVENTS} <= set(pq.ParquetFile(f).schema_arrow.names) for f in files)


def _columns(per_frame: list[list[dict[str, Any]]]) -> dict[str, pa.Array]:
    types = arrow_types()
    return {PERSISTENT: pa.array(per_frame, type=types[PERSISTENT]), EVENTS: pa.array([[] for _ in per_frame], type=types[EVENTS])}


def read_subtasks(root: str | Path, fps: int, lengths: dict[int, int]) -> dict[int, list[dict[str, Any]]]:
    """Sub-tasks per episode index from the `language_persistent` column (empty if absent)."""
    out: dict[int, list[dict[str, Any]]] = {}
    for f in sorted((Path(root) / "data").glob("chunk-*/file-*.parquet")):
        if PERSISTENT not in pq.ParquetFile(f).schema_arrow.names:
            continue
        pf = pq.ParquetFile(f)
        for batch in pf.iter_batches(columns=["episode_index", PERSISTENT], batch_size=65536):
            eps = batch.column("episode_index").to_pylist()
            for i, e in enumerate(eps):
                if e in out or (i and eps[i - 1] == e):
                    continue  # the persistent slice is the same on every frame: the first one is enough
                rows = [r for r in (batch.column(PERSISTENT)[i].as_py() or []) if r.get("style") == "subtask"]
                starts = [round(r["timestamp"] * fps) for r in rows]
                ends = starts[1:] + [lengths.get(e, starts[-1] + 1)] if starts else []  # an episode without sub-tasks has none
                out[e] = [{"start_frame": s, "end_frame": end, "text": r["content"], "skill": None}
                          for s, end, r in zip(starts, ends, rows, strict=True)]
    return dict(out)


def _row_type(*, with_timestamp: bool) -> pa.StructType:
    """The row struct exactly as lerobot's annotation writer produces it for rows without camera or
    tool calls (pyarrow's inference: float64 seconds, null-typed camera/tool_calls); one fixed type
    for every file, so the data files of a dataset never differ in schema."""
    fields = [pa.field("role", pa.string()), pa.field("content", pa.string()), pa.field("style", pa.string())]
    if with_timestamp:
        fields.append(pa.field("timestamp", pa.float64()))
    return pa.struct(fields + [pa.field("camera", pa.null()), pa.field("tool_calls", pa.null())])
