"""Validation of a converted dataset against the whole contract (SPEC sections 1-3), and the gate
that lets a finished conversion replace an existing dataset only when it passes.

Every rule is checked and every violation collected; nothing stops at the first problem, and a
broken file (truncated parquet, bad JSON) is a named violation, never a traceback.

    report = validate_dataset("out/agibot_demo")             # first/last frame of each episode decoded
    report = validate_dataset("out/agibot_demo", full=True)  # every frame decoded, every byte hashed
    report.ok          # False when any violation
    print(report.format())

The rules come in groups, each in its own module: lerobot opens the dataset and reads a sample
(lerobot_sample.py); the files match the integrity manifest written at conversion
(contract/manifest.py); info.json's features (features.py); the sidecar document (sidecar_rules.py);
every data row in one streamed pass (data.py), then the per-episode records against what it
found (meta.py: meta/episodes, tasks, the sidecar's episodes, the quarantine list); the
statistics against the data (stats_rules.py); the video files (video.py, pixels.py). The
manifest catches any change of a file after conversion; the other rules catch an inconsistent
dataset whether or not it has one (a lerobot edit drops it).

It lives in check/, below the writer and tools/, because the writer gates on it: `require_valid`
runs right before a staged output is swapped onto an existing OUT_DIR. Memory is flat in the
dataset size: the data, meta/episodes and the sidecar's episodes file are streamed by record
batch / line; the statistics are recomputed streamed; videos are decoded a few files at a time.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from rhinovla_data.check.data import DTYPES, FRAME_ORDER, INSTANCE, NEEDED, READABLE, VECTOR_RULES, DataPass, EpisodeFacts
from rhinovla_data.check.features import CONTRACT, check_features, video_keys
from rhinovla_data.check.lerobot_sample import LOADABLE, check_lerobot_sample
from rhinovla_data.check.meta import (
    FILE_TARGETS,
    FPS_DATA,
    FPS_INT,
    META_EPISODES,
    PROVENANCE,
    QUARANTINE_RULE,
    SIDECAR_EPISODES,
    SUBTASKS,
    TASKS,
    UNIQUE_SOURCES,
    check_episode_index,
    check_fps,
    check_quarantine,
    check_sidecar_episodes,
    read_tasks,
)
from rhinovla_data.check.report import MAX_EXAMPLES, ValidationReport, Violation
from rhinovla_data.check.sidecar_rules import MAPPING_DOC, SIDECAR_RULE, VIEW_MAP, check_sidecar
from rhinovla_data.check.stats_rules import ACTIVE_STATS, IMAGE_STATS, LEROBOT_STATS, STATS_VALUES, check_image_stats, check_stats
from rhinovla_data.check.video import DECODES, FIRST_LAST, PIXEL_STATS, SPANS, STREAMS, VIDEO_OPENS, check_videos
from rhinovla_data.contract.errors import RhinoVLAError
from rhinovla_data.contract.manifest import MANIFEST, check_manifest
from rhinovla_data.contract.sidecar import SIDECAR

__all__ = ["MAX_EXAMPLES", "ValidationReport", "Violation", "ValidationError", "validate_dataset", "require_valid", "RULES"]

INTEGRITY = "files match the integrity manifest"
RULES = [
    LOADABLE,
    INTEGRITY,
    CONTRACT,
    DTYPES,
    SIDECAR_RULE,
    VIEW_MAP,
    MAPPING_DOC,
    FPS_INT,
    FPS_DATA,
    PROVENANCE,
    READABLE,
    *VECTOR_RULES,
    INSTANCE,
    FRAME_ORDER,
    META_EPISODES,
    FILE_TARGETS,
    TASKS,
    SUBTASKS,
    SIDECAR_EPISODES,
    UNIQUE_SOURCES,
    QUARANTINE_RULE,
    SPANS,
    VIDEO_OPENS,
    STREAMS,
    ACTIVE_STATS,
    STATS_VALUES,
    LEROBOT_STATS,
    IMAGE_STATS,
]
FULL_RULES = [DECODES, PIXEL_STATS]


class ValidationError(RhinoVLAError):
    """A finished output failed validation and was not swapped onto the existing dataset."""

    def __init__(self, message: str, report: ValidationReport):
        super().__init__(message)
        self.report = report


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


def _object(report: ValidationReport, rule: str, path: Path) -> dict[str, Any] | None:
    """A JSON object file, or None (a violation names a missing, broken or non-object file)."""
    doc = _read_json(report, rule, path, str(path))
    if doc is not None and not isinstance(doc, dict):
        report.add(rule, str(path), f"a {type(doc).__name__}, not an object")
        return None
    return doc


def validate_dataset(root: str | Path, *, decode_frames: bool = True, full: bool = False, progress: bool = False) -> ValidationReport:
    """Check a dataset directory against the contract; returns a report listing every violation.

    decode_frames: decode the first and last frame of every episode of every video (our reader),
        and the first/last items of a sample of episodes through LeRobotDataset.
    full: also decode EVERY frame of every video file and check each episode frame is there at
        its timestamp, at the declared size, with the image statistics of its pixels (costs a full
        decode, see report.decode_seconds), and hash every file against the integrity manifest.
    progress: show a progress bar while decoding.
    """
    root = Path(root)
    report = ValidationReport(str(root))
    report.checked = RULES + (FULL_RULES if full else [FIRST_LAST] if decode_frames else [])
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        report.add(LOADABLE, str(info_path), "missing: not a LeRobot dataset")
        return report
    info = _object(report, LOADABLE, info_path)
    if info is None:
        return report
    features: dict[str, Any] = info.get("features") if isinstance(info.get("features"), dict) else {}
    n_eps, n_frames = info.get("total_episodes", 0), info.get("total_frames", 0)
    report.episodes = n_eps if type(n_eps) is int else 0
    report.frames = n_frames if type(n_frames) is int else 0

    check_lerobot_sample(report, root, report.episodes, decode=decode_frames)
    _check_integrity(report, root, full)
    check_features(report, features)
    sidecar = _object(report, SIDECAR_RULE, root / SIDECAR)
    if sidecar is not None:
        check_sidecar(report, info, sidecar, video_keys(features))
    fps = check_fps(report, info, sidecar)
    facts = _check_episodes(report, root, info, sidecar, fps)
    if all(k in features for k in NEEDED):
        check_stats(report, root, sidecar, info, facts.counts)
    check_image_stats(report, root, info)
    modalities = {k: v.get("modality") for k, v in ((sidecar or {}).get("view_map") or {}).items() if isinstance(v, dict)}
    check_videos(report, root, info, fps, modalities, mode="full" if full else "frames" if decode_frames else "header", progress=progress)
    return report


def _check_integrity(report: ValidationReport, root: Path, full: bool) -> None:
    """Every file against the manifest written at conversion (sizes and the meta/ files' bytes; `full`: every byte)."""
    mismatches = check_manifest(root, full=full)
    if mismatches is None:
        report.note(f"no {MANIFEST} (lerobot's edit tools drop it; rhinovla-stats DIR --rebuild writes it): files were checked by the "
                    "other rules only")
        return
    for m in mismatches:
        report.add(INTEGRITY, m.where, m.detail)


def _check_episodes(report: ValidationReport, root: Path, info: dict[str, Any], sidecar: dict[str, Any] | None, fps: int | None) -> EpisodeFacts:
    """The data (streamed) and every per-episode record that describes it: meta/episodes,
    meta/tasks.parquet, the sidecar's episodes file, the quarantine list."""
    want_iid = sidecar.get("instance_id") if sidecar is not None else None
    facts = DataPass(report, root, info, want_iid, fps, report.episodes).run() if (root / "data").is_dir() else None
    if facts is None:
        report.add(READABLE, str(root / "data"), "missing")
        facts = EpisodeFacts(max(report.episodes, 0))
    tasks = read_tasks(report, root, info)
    check_episode_index(report, root, info, facts, tasks)
    if sidecar is not None:
        check_sidecar_episodes(report, root, sidecar, facts, tasks, fps)
        if not facts.language and facts.files:
            report.note("the data has no language_persistent column (written before sub-tasks moved there): the sidecar's sub-tasks "
                        "were not compared with it")
    check_quarantine(report, root, sidecar)
    return facts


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
