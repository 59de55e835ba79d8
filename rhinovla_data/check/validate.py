"""Validation of a converted dataset against the whole contract (SPEC sections 1-3), and the gate
that lets a finished conversion replace an existing dataset only when it passes.

Every rule is checked and every violation collected; nothing stops at the first problem, and a
broken file (truncated parquet, bad JSON) is a named violation, never a traceback.

    report = validate_dataset("out/agibot_demo")             # first/last frame of each episode decoded
    report = validate_dataset("out/agibot_demo", full=True)  # every frame of every video decoded
    report.ok          # False when any violation
    print(report.format())

It lives in check/, below the writer and tools/, because the writer gates on it: `require_valid`
runs right before a staged output is swapped onto an existing OUT_DIR. Memory is flat in the dataset size: the data, meta/episodes and the sidecar's
episodes file are streamed by record batch / line; the statistics are recomputed streamed.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from tqdm import tqdm

from rhinovla_data.contract.columns import ACTION_MASK, CURRENT_TO_LEGACY, STATE_MASK
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.schema import SLOT_DIM, slot_space, view_registry
from rhinovla_data.contract.sidecar import LEGACY_SIDECAR_FORMAT, SIDECAR, SIDECAR_FORMAT
from rhinovla_data.sources.media import video_backend
from rhinovla_data.contract import heap
from rhinovla_data.check.stats import BATCH_ROWS
from rhinovla_data.check.meta import (
    FPS_DATA,
    FPS_INT,
    META_EPISODES,
    PROVENANCE,
    QUARANTINE_RULE,
    SIDECAR_EPISODES,
    check_episode_index,
    check_fps,
    check_provenance,
    check_quarantine,
    check_sidecar_episodes,
    check_timestamps,
)
from rhinovla_data.check.report import MAX_EXAMPLES, ValidationReport, Violation
from rhinovla_data.check.stats_rules import ACTIVE_STATS, LEROBOT_STATS, STATS_VALUES, check_stats
from rhinovla_data.check.video import DECODES, VIDEO_OPENS, check_videos

__all__ = ["MAX_EXAMPLES", "ValidationReport", "Violation", "ValidationError", "validate_dataset", "require_valid", "RULES"]

READABLE = "data files readable"
# Frames decoded through LeRobotDataset between two heap.trim() calls: lerobot 0.6 decodes an item's
# videos on a thread pool of its own (dataset_reader._query_videos), so every item starts new threads
# and what they free stays in the arenas they took. Trimming every 16 items (~5 ms each) lowers the
# peak (256 episodes: 926-934 -> 901-908 MiB, bench/results/memory.md) but does not stop lerobot's climb.
TRIM_EVERY = 16
RULES = [
    "loadable by LeRobotDataset",
    "contract features",
    "sidecar present and matching",
    "view map matches video features",
    FPS_INT,
    FPS_DATA,
    PROVENANCE,
    READABLE,
    "shapes",
    "masks are boolean",
    "reserved slots masked",
    "masked slots hold zero",
    "active slots finite",
    "grippers in [0, 1]",
    "values inside slot limits",
    "instance_id matches sidecar",
    META_EPISODES,
    SIDECAR_EPISODES,
    QUARANTINE_RULE,
    "video spans match episodes",
    VIDEO_OPENS,
    ACTIVE_STATS,
    STATS_VALUES,
    LEROBOT_STATS,
]


class ValidationError(RhinoVLAError):
    """A finished output failed validation and was not swapped onto the existing dataset."""

    def __init__(self, message: str, report: ValidationReport):
        super().__init__(message)
        self.report = report


def _check_vectors(report: ValidationReport, cols: dict[str, np.ndarray], episode_index: np.ndarray, frame_index: np.ndarray) -> None:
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


def _read_json(report: ValidationReport, rule: str, path: Path, where: str) -> Any:
    """The parsed file, or None with a violation naming it."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        report.add(rule, where, "missing")
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add(rule, where, f"not valid JSON ({err})")
    except OSError as err:
        report.add(rule, where, f"unreadable ({err.strerror})")
    return None


def validate_dataset(root: str | Path, *, decode_frames: bool = True, full: bool = False, progress: bool = False) -> ValidationReport:
    """Check a dataset directory against the contract; returns a report listing every violation.

    decode_frames: decode the first and last frame of every episode through LeRobotDataset.
    full: also decode EVERY frame of every video file (PyAV) and check each episode frame is
        there at its timestamp (rule "every video frame decodes"; costs a full decode, see
        report.decode_seconds).
    progress: show a progress bar while decoding.
    """
    root = Path(root)
    report = ValidationReport(str(root))
    report.checked = RULES + ([DECODES] if full else [])
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        report.add("loadable by LeRobotDataset", str(info_path), "missing: not a LeRobot dataset")
        return report
    info = _read_json(report, "loadable by LeRobotDataset", info_path, str(info_path))
    if not isinstance(info, dict):
        if info is not None:
            report.add("loadable by LeRobotDataset", str(info_path), f"a {type(info).__name__}, not an object")
        return report
    features: dict[str, Any] = info.get("features") if isinstance(info.get("features"), dict) else {}
    n_eps, n_frames = info.get("total_episodes", 0), info.get("total_frames", 0)
    report.episodes = n_eps if type(n_eps) is int else 0
    report.frames = n_frames if type(n_frames) is int else 0

    ds = None
    try:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        ds = LeRobotDataset(f"rhinovla/{root.name}", root=root, video_backend=video_backend())
        if decode_frames and len(ds):
            ep_meta = ds.meta.episodes
            rows = sorted({int(i) for e in range(len(ep_meta)) for i in (ep_meta[e]["dataset_from_index"], ep_meta[e]["dataset_to_index"] - 1)})
            for n, r in enumerate(tqdm(rows, desc="validate: decode first/last frames", unit="frame", disable=not progress, leave=False), 1):
                ds[r]
                if n % TRIM_EVERY == 0:  # lerobot decodes each item's videos on a new thread pool: hand back what they freed
                    heap.trim()
    except Exception as err:  # the rule is exactly "lerobot can load and decode it"
        report.add("loadable by LeRobotDataset", str(root), f"{type(err).__name__}: {err}")
        ds = None

    for key, dtype, shape in (
        ("observation.state", ("float32",), [SLOT_DIM]),
        ("action", ("float32",), [SLOT_DIM]),
        ("mask.state", ("bool", "uint8"), [SLOT_DIM]),
        ("mask.action", ("bool", "uint8"), [SLOT_DIM]),
        ("instance_id", ("int64",), [1]),
    ):
        ft = features.get(key)
        if ft is None and CURRENT_TO_LEGACY.get(key) in features:
            report.add("contract features", f"meta/info.json features.{CURRENT_TO_LEGACY[key]}",
                       f"legacy mask name (rule: the masks are {STATE_MASK} / {ACTION_MASK}, SPEC section 3; run rhinovla-stats DIR --migrate)")
        elif ft is None:
            report.add("contract features", f"meta/info.json features.{key}", "missing")
        elif ft.get("dtype") not in dtype or list(ft.get("shape", [])) not in (shape, [] if shape == [1] else shape):
            report.add(
                "contract features", f"features.{key}", f"dtype {ft.get('dtype')} shape {ft.get('shape')}, expected {'/'.join(dtype)} {shape}"
            )
    video_keys = {k for k, ft in features.items() if isinstance(ft, dict) and ft.get("dtype") == "video"}
    registry = view_registry()
    for k in sorted(video_keys):
        try:
            registry.parse_feature_key(k)
        except KeyError as err:
            report.add("view map matches video features", f"features.{k}", err.args[0])

    sidecar = _read_json(report, "sidecar present and matching", root / SIDECAR, str(root / SIDECAR))
    if sidecar is not None and not isinstance(sidecar, dict):
        report.add("sidecar present and matching", str(root / SIDECAR), f"a {type(sidecar).__name__}, not an object")
        sidecar = None
    space = slot_space()
    if sidecar is not None:
        for key in ("format", "slot_schema_version", "robot", "instance_id", "view_map", "mapping", "norm_stats"):
            if key not in sidecar:
                report.add("sidecar present and matching", f"{SIDECAR}.{key}", "missing")
        if sidecar.get("format") not in (SIDECAR_FORMAT, LEGACY_SIDECAR_FORMAT):
            report.add("sidecar present and matching", f"{SIDECAR}.format", f"{sidecar.get('format')!r}, expected {SIDECAR_FORMAT!r}")
        if sidecar.get("slot_schema_version") != space.version:
            report.add(
                "sidecar present and matching",
                f"{SIDECAR}.slot_schema_version",
                f"{sidecar.get('slot_schema_version')!r}, this toolkit's slot schema is version {space.version}",
            )
        if info.get("robot_type") != sidecar.get("robot"):
            report.add("sidecar present and matching", f"{SIDECAR}.robot", f"{sidecar.get('robot')!r} != info.json robot_type {info.get('robot_type')!r}")
        vm = sidecar.get("view_map") if isinstance(sidecar.get("view_map"), dict) else {}
        for k in sorted(set(vm) - video_keys):
            report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", "no such video feature")
        for k in sorted(video_keys - set(vm)):
            report.add("view map matches video features", f"features.{k}", "video feature missing from the sidecar view map")
        for k, v in vm.items():
            if k in video_keys:
                try:
                    if registry.feature_key(v.get("role"), v.get("modality")) != k:
                        report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", f"role/modality {v.get('role')}/{v.get('modality')} do not name this key")
                except (KeyError, AttributeError) as err:
                    report.add("view map matches video features", f"{SIDECAR}.view_map.{k}", str(err.args[0] if err.args else err))
        check_provenance(report, info, sidecar)
    fps = check_fps(report, info, sidecar)

    rows_per_episode = np.zeros(max(report.episodes, 0), np.int64)
    counts = {"mask.state": np.zeros(SLOT_DIM, np.int64), "mask.action": np.zeros(SLOT_DIM, np.int64)}
    needed = ["observation.state", "mask.state", "action", "mask.action"]
    if all(k in features for k in needed) and (root / "data").is_dir():
        _check_data(report, root, sidecar, fps, needed, counts, rows_per_episode)
    check_episode_index(report, root, info, rows_per_episode)
    if sidecar is not None:
        check_sidecar_episodes(report, root, sidecar, rows_per_episode)
    check_quarantine(report, root, sidecar)
    if all(k in features for k in needed):
        check_stats(report, root, sidecar, info, counts)
    if ds is not None:
        _check_video_spans(report, ds, video_keys)
    check_videos(report, root, info, fps, full=full, progress=progress)
    return report


def _check_data(report: ValidationReport, root: Path, sidecar: dict[str, Any] | None, fps: int | None, needed: list[str],
                counts: dict[str, np.ndarray], rows_per_episode: np.ndarray) -> None:
    """Value rules, timestamps and instance ids over every data row, streamed file by file; fills
    the active counts per slot and the row count per episode."""
    want_iid = sidecar.get("instance_id") if sidecar is not None else None
    files = sorted((root / "data").glob("chunk-*/file-*.parquet"))
    if not files:
        report.add(READABLE, str(root / "data"), "no data/chunk-*/file-*.parquet files")
    for f in files:  # streamed: memory flat in dataset size
        rel = str(f.relative_to(root))
        try:
            pf = pq.ParquetFile(f)
            extra = [c for c in ("episode_index", "frame_index", "instance_id", "timestamp") if c in pf.schema_arrow.names]
            for batch in pf.iter_batches(batch_size=BATCH_ROWS, columns=needed + extra):
                cols = {c: pc.list_flatten(batch.column(c)).to_numpy(zero_copy_only=False).reshape(batch.num_rows, -1) for c in needed}
                n = batch.num_rows
                ep_idx = batch.column("episode_index").to_numpy() if "episode_index" in extra else np.full(n, -1)
                fr_idx = batch.column("frame_index").to_numpy() if "frame_index" in extra else np.full(n, -1)
                _check_vectors(report, cols, ep_idx, fr_idx)
                for k in counts:
                    counts[k] += cols[k].astype(bool).sum(axis=0)
                inside = (ep_idx >= 0) & (ep_idx < len(rows_per_episode))
                if not inside.all():
                    r = int(np.flatnonzero(~inside)[0])
                    report.add(META_EPISODES, f"{rel} frame {fr_idx[r]}", f"episode_index {ep_idx[r]} outside 0..{len(rows_per_episode) - 1}",
                               count=int((~inside).sum()))
                rows_per_episode += np.bincount(ep_idx[inside], minlength=len(rows_per_episode))[: len(rows_per_episode)]
                if fps is not None and "timestamp" in extra:
                    check_timestamps(report, fps, batch.column("timestamp").to_numpy(), fr_idx, ep_idx)
                if want_iid is not None and "instance_id" in extra:
                    iid = np.asarray(batch.column("instance_id").to_pylist()).reshape(-1)
                    bad = np.flatnonzero(iid != want_iid)
                    if bad.size:
                        r = int(bad[0])
                        report.add("instance_id matches sidecar", f"episode {ep_idx[r]} frame {fr_idx[r]}", f"instance_id {iid[r]} != sidecar {want_iid}", count=int(bad.size))
        except (OSError, ValueError, pa.ArrowException) as err:
            report.add(READABLE, rel, f"cannot be read ({type(err).__name__}: {err}); the rows after the damage were not checked")


def _check_video_spans(report: ValidationReport, ds: Any, video_keys: set[str]) -> None:
    eps = ds.meta.episodes
    fps = ds.meta.fps
    for e in range(len(eps)):
        row = eps[e]
        length = int(row["length"])
        for k in sorted(video_keys):
            a, b = row.get(f"videos/{k}/from_timestamp"), row.get(f"videos/{k}/to_timestamp")
            if a is None or b is None:
                report.add("video spans match episodes", f"episode {e} {k}", "no from/to timestamps in meta/episodes")
            elif abs((b - a) - length / fps) > 1.5 / fps:
                report.add("video spans match episodes", f"episode {e} {k}", f"video span {b - a:.3f}s != {length} frames / {fps} fps")


def rejected_path(target: str | Path) -> Path:
    """Where a finished output that failed validation is kept: OUT_DIR.rejected, beside OUT_DIR."""
    target = Path(target).absolute()
    return target.parent / f"{target.name}.rejected"


def require_valid(staged: str | Path, target: str | Path) -> ValidationReport | None:
    """The gate before a staged output replaces an existing dataset (call it right before the swap).

    When `target` exists, the staged output is validated (default decode mode). Invalid: it is
    moved to `OUT_DIR.rejected` (replacing an older rejected one), `target` is left as it was, and
    ValidationError names the rules broken and both paths. Valid: returns the report (the caller
    keeps it, so the output is not validated twice). When there is no `target`, nothing can be lost:
    returns None without validating (the conversion command validates the result).
    """
    staged, target = Path(staged), Path(target)
    if not target.exists():
        return None
    report = validate_dataset(staged)
    if report.ok:
        return report
    rejected = rejected_path(target)
    if rejected.exists():
        shutil.rmtree(rejected)
    os.rename(staged, rejected)
    report.root = str(rejected)
    broken = "; ".join(f"[{v.rule}] {v.where}: {v.detail}" for v in report.violations[:3])
    raise ValidationError(
        f"{target}: NOT replaced, the old dataset is kept: the new output breaks {len(report.failed_rules)} rule(s) "
        f"({', '.join(report.failed_rules)}): {broken}. The rejected output is at {rejected} "
        f"(rhinovla-validate {rejected} lists every violation).",
        report,
    )
