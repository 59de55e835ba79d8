"""Validation rules over every data row, in one streamed pass (record batch by record batch).

Per row: the value rules of state/action and their masks, timestamps against frame_index / fps,
frame order, instance ids. Per file: the stored column types against info.json's declared
dtypes. Per episode the pass keeps a few bytes (`EpisodeFacts`) that the metadata rules compare
afterwards: its rows, the data file holding them, its task_index and a digest of its sub-tasks
in lerobot's language columns. Memory is flat in the number of frames.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from rhinovla_data.check.meta import META_EPISODES, NO_TASK, SEVERAL_TASKS, SUBTASKS, EpisodeFacts, check_timestamps, subtask_digest
from rhinovla_data.check.report import ValidationReport
from rhinovla_data.check.stats import BATCH_ROWS
from rhinovla_data.contract.schema import SLOT_DIM, slot_space

READABLE = "data files readable"
DTYPES = "columns stored as declared"
FRAME_ORDER = "frames in order"
INSTANCE = "instance_id matches sidecar"
VECTOR_RULES = ["shapes", "masks are boolean", "reserved slots masked", "masked slots hold zero", "active slots finite",
                "grippers in [0, 1]", "values inside slot limits"]
NEEDED = ["observation.state", "mask.state", "action", "mask.action"]
ORDER_COLUMNS = ["episode_index", "frame_index", "index", "timestamp", "instance_id", "task_index"]
PERSISTENT = "language_persistent"  # lerobot.datasets.language's column of persistent rows (sub-tasks among them)
NOT_STORED = ("video", "image", "language")  # dtypes whose values are not a plain parquet column of that dtype


def check_vectors(report: ValidationReport, cols: dict[str, np.ndarray], episode_index: np.ndarray, frame_index: np.ndarray) -> None:
    """Value rules on one batch of rows (T, 72) of state/action and their masks."""
    space = slot_space()
    reserved = list(space.reserved_indices)
    lo, hi = space.lower, space.upper
    grippers = [s.index for s in space.slots if s.unit == "closed_ratio"]

    for kind, vkey, mkey in (("state", "observation.state", "mask.state"), ("action", "action", "mask.action")):
        v, m = cols[vkey].astype(np.float64), cols[mkey]
        if v.shape[1:] != (SLOT_DIM,) or m.shape[1:] != (SLOT_DIM,):
            report.add("shapes", vkey, f"expected (T, 72), got values {v.shape}, mask {m.shape}")
            continue
        if not np.isin(m, [0, 1]).all():
            report.add("masks are boolean", mkey, "mask holds values other than 0/1")
        m = m.astype(bool)

        def at(r: int, d: int, kind: str = kind) -> str:
            return f"episode {episode_index[r]} frame {frame_index[r]} {kind}[{space.slots[d].label}]"

        hits = np.zeros_like(m)
        hits[:, reserved] = m[:, reserved]
        report.add_many("reserved slots masked", hits, lambda i: (at(*i), "reserved slot is marked active"))
        report.add_many(
            "masked slots hold zero", ~m & (v != 0),
            lambda i, v=v: (at(*i), f"masked slot carries {float(v[i])!r} (would leak into a loss)"),
        )
        report.add_many("active slots finite", m & ~np.isfinite(v), lambda i, v=v: (at(*i), f"active slot is {float(v[i])!r}"))
        hits = np.zeros_like(m)
        hits[:, grippers] = m[:, grippers] & ((v[:, grippers] < 0) | (v[:, grippers] > 1))
        report.add_many("grippers in [0, 1]", hits, lambda i, v=v: (at(*i), f"closed ratio {v[i]:.4g}"))
        with np.errstate(invalid="ignore"):
            out = m & np.isfinite(v) & ((v < lo) | (v > hi))
        report.add_many(
            "values inside slot limits", out,
            lambda i, v=v: (at(*i), f"{v[i]:.4g} outside [{lo[i[1]]:.4g}, {hi[i[1]]:.4g}]"),
        )


def expected_type(ft: dict[str, Any]) -> pa.DataType | None:
    """The arrow type lerobot stores a declared feature as (shape [1]: a scalar; (n,): a list of n), or None when not a plain column."""
    dtype, shape = ft.get("dtype"), list(ft.get("shape") or [])
    if dtype in NOT_STORED or not isinstance(dtype, str):
        return None
    try:
        value = pa.string() if dtype == "string" else pa.from_numpy_dtype(np.dtype(dtype))
    except TypeError:
        return None
    if shape in ([], [1]):
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    return None  # multi-dimensional arrays: lerobot's Array2D..5D extension types, not used by the contract


def check_column_types(report: ValidationReport, rel: str, schema: pa.Schema, features: dict[str, Any]) -> None:
    """Each declared feature's column in one data file has the declared dtype and length (e.g. state as float32, not float64)."""
    for key, ft in features.items():
        if not isinstance(ft, dict):
            continue
        want = expected_type(ft)
        if want is None:
            continue
        if key not in schema.names:
            report.add(DTYPES, f"{rel} {key}", f"declared in meta/info.json ({ft.get('dtype')} {ft.get('shape')}) but not stored")
            continue
        got = schema.field(key).type
        if pa.types.is_fixed_size_list(want):
            ok = (pa.types.is_fixed_size_list(got) and got.list_size == want.list_size or pa.types.is_list(got)) and got.value_type == want.value_type
        else:
            ok = got == want or (want == pa.string() and got == pa.large_string())
        if not ok:
            report.add(DTYPES, f"{rel} {key}", f"stored as {got}, meta/info.json declares {ft.get('dtype')} {ft.get('shape')} ({want})")


class DataPass:
    """The streamed pass over every data file; `run()` fills and returns the EpisodeFacts."""

    def __init__(self, report: ValidationReport, root: Path, info: dict[str, Any], want_iid: Any, fps: int | None, episodes: int):
        self.report, self.root, self.fps, self.want_iid = report, root, fps, want_iid
        self.features = info.get("features") if isinstance(info.get("features"), dict) else {}
        self.facts = EpisodeFacts(max(episodes, 0))
        # the last row seen (order rules across batch and file boundaries): episode, frame, timestamp, global index
        self.last = (-1, -1, -np.inf)
        self.next_index = 0
        self.last_language: tuple[int, Any] | None = None  # (episode, persistent rows of its last frame)

    def run(self) -> EpisodeFacts:
        files = sorted((self.root / "data").glob("chunk-*/file-*.parquet"))
        if not files:
            self.report.add(READABLE, str(self.root / "data"), "no data/chunk-*/file-*.parquet files")
        self.facts.files = [str(f.relative_to(self.root)) for f in files]
        self.facts.language = bool(files)
        for i, f in enumerate(files):
            self._file(i, f)
        return self.facts

    def _file(self, file_id: int, f: Path) -> None:
        rel = self.facts.files[file_id]
        try:
            pf = pq.ParquetFile(f)
            names = pf.schema_arrow.names
            check_column_types(self.report, rel, pf.schema_arrow, self.features)
            language = PERSISTENT in names
            self.facts.language &= language
            extra = [c for c in ORDER_COLUMNS if c in names] + ([PERSISTENT] if language else [])
            needed = [c for c in NEEDED if c in names] if all(k in self.features for k in NEEDED) else []
            for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=needed + extra):
                self._batch(file_id, rel, batch, needed)
        except (OSError, ValueError, pa.ArrowException) as err:
            self.report.add(READABLE, rel, f"cannot be read ({type(err).__name__}: {err}); the rows after the damage were not checked")

    def _batch(self, file_id: int, rel: str, batch: pa.RecordBatch, needed: list[str]) -> None:
        n = batch.num_rows
        names = batch.schema.names
        ep = batch.column("episode_index").to_numpy() if "episode_index" in names else np.full(n, -1)
        fr = batch.column("frame_index").to_numpy() if "frame_index" in names else np.full(n, -1)
        if len(needed) == len(NEEDED):
            cols = {c: pc.list_flatten(batch.column(c)).to_numpy(zero_copy_only=False).reshape(n, -1) for c in needed}
            check_vectors(self.report, cols, ep, fr)
            for k in self.facts.counts:
                if cols[k].shape[1:] == (SLOT_DIM,):
                    self.facts.counts[k] += cols[k].astype(bool).sum(axis=0)
        facts = self.facts
        inside = (ep >= 0) & (ep < facts.n)
        if not inside.all():
            r = int(np.flatnonzero(~inside)[0])
            self.report.add(META_EPISODES, f"{rel} frame {fr[r]}", f"episode_index {ep[r]} outside 0..{facts.n - 1}", count=int((~inside).sum()))
        facts.rows += np.bincount(ep[inside], minlength=facts.n)[: facts.n]
        facts.file[ep[inside]] = np.where(facts.file[ep[inside]] < 0, file_id, facts.file[ep[inside]])
        ts = batch.column("timestamp").to_numpy().astype(np.float64) if "timestamp" in names else None
        if self.fps is not None and ts is not None:
            check_timestamps(self.report, self.fps, ts, fr, ep)
        self._order(rel, ep, fr, ts, batch.column("index").to_numpy() if "index" in names else None)
        if "task_index" in names:
            self._tasks(ep[inside], batch.column("task_index").to_numpy()[inside])
        if self.want_iid is not None and "instance_id" in names:
            iid = np.asarray(batch.column("instance_id").to_pylist()).reshape(-1)
            bad = np.flatnonzero(iid != self.want_iid)
            if bad.size:
                r = int(bad[0])
                self.report.add(INSTANCE, f"episode {ep[r]} frame {fr[r]}", f"instance_id {iid[r]} != sidecar {self.want_iid}", count=int(bad.size))
        if PERSISTENT in names:
            self._language(rel, ep, fr, batch.column(PERSISTENT))

    def _order(self, rel: str, ep: np.ndarray, fr: np.ndarray, ts: np.ndarray | None, index: np.ndarray | None) -> None:
        """Per episode, rows in order: frame_index 0, 1, 2, ... and timestamps strictly increasing;
        episodes contiguous and ascending; `index` the global row number (what lerobot seeks by)."""
        n = len(ep)
        prev_ep = np.r_[self.last[0], ep[:-1]]
        prev_fr = np.r_[self.last[1], fr[:-1]]
        same = ep == prev_ep
        bad = np.where(same, fr != prev_fr + 1, (fr != 0) | (ep < prev_ep))
        self.report.add_many(FRAME_ORDER, bad, lambda i: (
            f"{rel} episode {ep[i[0]]} frame {fr[i[0]]}",
            f"follows episode {prev_ep[i[0]]} frame {prev_fr[i[0]]} (rule: each episode's frames 0..length-1 in row order, episodes contiguous and ascending)"))
        if ts is not None:
            prev_ts = np.r_[self.last[2], ts[:-1]]
            back = same & (ts <= prev_ts)
            self.report.add_many(FRAME_ORDER, back, lambda i: (
                f"{rel} episode {ep[i[0]]} frame {fr[i[0]]}",
                f"timestamp {ts[i[0]]:.5f}s is not after the previous row's {prev_ts[i[0]]:.5f}s (rule: strictly increasing per episode)"))
        if index is not None:
            want = np.arange(self.next_index, self.next_index + n)
            self.report.add_many(FRAME_ORDER, index != want, lambda i: (
                f"{rel} episode {ep[i[0]]} frame {fr[i[0]]}", f"index {index[i[0]]}, expected {want[i[0]]} (the row's position in the dataset)"))
        self.next_index += n
        if n:
            self.last = (int(ep[-1]), int(fr[-1]), float(ts[-1]) if ts is not None else -np.inf)

    def _tasks(self, ep: np.ndarray, task: np.ndarray) -> None:
        """The task_index of each episode's frames (SEVERAL_TASKS when they differ)."""
        facts = self.facts
        first = facts.task[ep]
        fresh = first == NO_TASK
        facts.task[ep[fresh]] = task[fresh]
        seen = facts.task[ep]
        differ = (seen != task) & (seen != SEVERAL_TASKS)
        facts.task[ep[differ]] = SEVERAL_TASKS

    def _language(self, rel: str, ep: np.ndarray, fr: np.ndarray, col: pa.ListArray) -> None:
        """lerobot's persistent rows are the same on every frame of an episode; the digest of the
        sub-tasks of each episode's first row is kept for the sidecar comparison."""
        if isinstance(col, pa.ChunkedArray):
            col = col.combine_chunks()
        lengths = pc.list_value_length(col).fill_null(0).to_numpy(zero_copy_only=False)
        starts = np.flatnonzero(np.r_[True, ep[1:] != ep[:-1]])
        first_of_batch = col[0].as_py() if len(col) else None
        if self.last_language is not None and len(col) and self.last_language[0] == ep[0] and self.last_language[1] != first_of_batch:
            self.report.add(SUBTASKS, f"{rel} episode {ep[0]} frame {fr[0]}", f"{PERSISTENT} differs from the episode's previous frame "
                            "(rule: the persistent rows are the same on every frame of an episode)")
        # rows after the first of a run must equal the row before them: same length, same items
        follow = np.ones(len(col), bool)
        follow[starts] = False
        differ = follow & (lengths != np.r_[0, lengths[:-1]])
        flat = col.flatten()
        same_len = follow & ~differ
        if same_len.any() and len(flat):
            item_row = np.repeat(np.arange(len(col)), lengths)
            items = np.flatnonzero(same_len[item_row])
            prev = items - lengths[item_row[items]]
            for name in ("content", "style", "timestamp"):
                if name not in [flat.type.field(i).name for i in range(flat.type.num_fields)]:
                    continue
                values = flat.field(name)
                eq = pc.equal(pc.take(values, pa.array(items)), pc.take(values, pa.array(prev))).fill_null(True).to_numpy(zero_copy_only=False)
                differ[item_row[items[~eq]]] = True
        self.report.add_many(SUBTASKS, differ, lambda i: (
            f"{rel} episode {ep[i[0]]} frame {fr[i[0]]}",
            f"{PERSISTENT} differs from the episode's previous frame (rule: the persistent rows are the same on every frame of an episode)"))
        for s in starts:
            e = int(ep[s])
            if 0 <= e < self.facts.n and (s > 0 or self.last_language is None or self.last_language[0] != e):
                self.facts.subtasks[e] = np.frombuffer(subtask_digest(language_subtasks(col[int(s)].as_py(), self.fps)), np.uint8)
        if len(col):
            self.last_language = (int(ep[-1]), col[len(col) - 1].as_py())


def language_subtasks(rows: list[dict[str, Any]] | None, fps: int | None) -> list[tuple[int, str]]:
    """[(start_frame, text), ...] of the `subtask` rows of one frame's persistent language rows."""
    out = []
    for r in rows or []:
        if r.get("style") == "subtask":
            t = r.get("timestamp")
            out.append((round(t * fps) if fps and isinstance(t, (int, float)) else -1, str(r.get("content"))))
    return out
