"""Validation rules on the statistics: the sidecar's masked norm stats and lerobot's meta/stats.json
(state and action, mask-aware, SPEC section 3) are recomputed from the data, streamed
(`rhinovla_data.check.stats`, exact), and compared within float tolerance."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from rhinovla_data.contract.norm_stats import KINDS, STAT_KEYS, StatsError
from rhinovla_data.contract.sidecar import SIDECAR
from rhinovla_data.check.stats import IDENTITY, dataset_norm_stats, lerobot_entry
from rhinovla_data.check.meta import episode_rows
from rhinovla_data.check.report import ValidationReport

ACTIVE_STATS = "norm stats over active slots"
STATS_VALUES = "norm stats match the data"
LEROBOT_STATS = "stats.json mask-aware"

IMAGE_STATS = "image stats.json matches meta/episodes"

# Statistics written by lerobot (or passed through float32 arrays, as a torch pipeline holds them)
# carry float32 rounding: of the value itself (6e-8 relative) and, for means and stds summed in
# float32, of the data's magnitude (a mean near 0 of values near 1 is off by ~1e-7 absolute, far
# more than 1e-6 relative). A statistic is accepted within F32_TOL of max(|value|, the slot's
# magnitude max(|min|, |max|)); an edit moving it by more than ~2e-6 of the data's scale is caught.
F32_TOL = 16 * float(np.finfo(np.float32).eps)


def differs(got: Any, want: Any, scale: float = 0.0) -> bool:
    """True unless `got` is `want` up to float32 rounding at the data's magnitude `scale`."""
    if want is None or got is None:
        return (want is None) != (got is None)
    if isinstance(got, bool) or not isinstance(got, (int, float)) or not math.isfinite(got):
        return True
    want = float(want)
    return abs(float(got) - want) > F32_TOL * max(abs(want), scale, 1e-12)


def _scales(block: dict[str, Any] | None, n: int) -> list[float]:
    """Per slot the magnitude of its data, max(|min|, |max|) (1 where never active: the identity's scale)."""
    if not block:
        return [1.0] * n
    lo, hi = block.get("min") or [None] * n, block.get("max") or [None] * n
    return [max(abs(a), abs(b)) if a is not None and b is not None else 1.0 for a, b in zip(lo, hi, strict=True)]


def _compare(report: ValidationReport, rule: str, where: str, got: Any, want: list[Any], fix: str, scales: list[float] | None = None) -> None:
    if not isinstance(got, list) or len(got) != len(want):
        report.add(rule, where, f"expected a list of {len(want)} values, got {str(got)[:80]} ({fix})")
        return
    exact = where.endswith(".count")
    for d, (g, w) in enumerate(zip(got, want, strict=True)):
        if (g != w or isinstance(g, bool)) if exact else differs(g, w, scales[d] if scales else 0.0):
            report.add(rule, f"{where}[{d}]", f"{g!r}, the data gives {w!r} ({fix})")


def check_stats(report: ValidationReport, root: Path, sidecar: dict[str, Any] | None, info: dict[str, Any],
                active_counts: dict[str, np.ndarray]) -> None:
    """Sidecar counts (per slot, the frames where it is active) and never-active slots; then every
    statistic of the sidecar and of meta/stats.json's state/action entries against the data."""
    fix = "stale or edited statistics; recompute with rhinovla-stats DIR"
    stats = None
    if sidecar is not None and "norm_stats" in sidecar:
        stats = (sidecar["norm_stats"] or {}).get(str(sidecar.get("instance_id"))) if isinstance(sidecar["norm_stats"], dict) else None
        if not isinstance(stats, dict):
            report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats", f"no entry for instance_id {sidecar.get('instance_id')}")
            stats = None
    for kind, (_, mkey) in KINDS.items():
        if stats is None:
            break
        counts = active_counts[mkey]
        got = (stats.get(kind) or {}).get("count")
        if got is None or list(got) != [int(c) for c in counts]:
            report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats.{kind}.count", "per-slot counts differ from the active frames in the data (stale stats)")
        active = sorted(int(i) for i in np.flatnonzero(counts))
        key = f"active_{kind}_slots"
        if sidecar.get(key) is not None and sidecar[key] != active:
            report.add("sidecar present and matching", f"{SIDECAR}.{key}", f"{sidecar[key]} but data activates {active}")
        means = (stats.get(kind) or {}).get("mean") or [None] * len(counts)
        for d in np.flatnonzero(counts == 0):
            if d < len(means) and means[d] is not None:
                report.add(ACTIVE_STATS, f"{SIDECAR}.norm_stats.{kind}.mean[{d}]", "a never-active slot has statistics")
    try:
        full = dataset_norm_stats(root)
    except (StatsError, OSError, ValueError, pa.ArrowException):
        return  # non-finite active values and unreadable files have their own rules
    if stats is not None:
        iid = sidecar.get("instance_id")
        for kind in KINDS:
            scales = _scales(full[kind], len(full[kind]["count"]))
            for k in STAT_KEYS:
                _compare(report, STATS_VALUES, f"{SIDECAR}.norm_stats.{iid}.{kind}.{k}", (stats.get(kind) or {}).get(k), full[kind][k], fix, scales)
    path = root / "meta" / "stats.json"
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        report.add(LEROBOT_STATS, "meta/stats.json", "missing (lerobot normalizes with it; recompute with rhinovla-stats DIR)")
        return
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        report.add(LEROBOT_STATS, "meta/stats.json", f"not valid JSON ({err})")
        return
    for kind, (values, _) in KINDS.items():
        want = lerobot_entry(full[kind], info.get("total_frames", 0))
        entry = doc.get(values) if isinstance(doc, dict) else None
        if not isinstance(entry, dict):
            report.add(LEROBOT_STATS, f"meta/stats.json {values}", "missing")
            continue
        scales = _scales(full[kind], len(full[kind]["count"]))
        for k in (*IDENTITY, "count"):
            _compare(report, LEROBOT_STATS, f"meta/stats.json {values}.{k}", entry.get(k), want[k],
                     "per slot over its active frames, the identity where never active; recompute with rhinovla-stats DIR",
                     None if k == "count" else scales)


IMAGE_KEYS = ("min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99")


def check_image_stats(report: ValidationReport, root: Path, info: dict[str, Any]) -> None:
    """meta/stats.json's entry of each video feature is lerobot's `aggregate_stats` of the
    episodes' own statistics in meta/episodes (what lerobot writes, and re-aggregates after its
    edits), folded episode by episode (memory flat in the number of episodes)."""
    from lerobot.datasets.compute_stats import aggregate_feature_stats

    keys = [k for k, ft in (info.get("features") or {}).items() if isinstance(ft, dict) and ft.get("dtype") == "video"]
    try:
        doc = json.loads((root / "meta" / "stats.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError, UnicodeDecodeError):
        return  # LEROBOT_STATS names it
    if not keys or not isinstance(doc, dict):
        return
    acc: dict[str, dict[str, np.ndarray]] = {}
    missing: set[str] = set()
    try:
        for row in episode_rows(root, [f"stats/{k}/{s}" for k in keys for s in IMAGE_KEYS]):
            for k in keys:
                ep = {s: np.asarray(row[f"stats/{k}/{s}"], np.float64) for s in IMAGE_KEYS if row.get(f"stats/{k}/{s}") is not None}
                if not {"min", "max", "mean", "std", "count"} <= set(ep):
                    missing.add(k)
                    continue
                acc[k] = ep if k not in acc else aggregate_feature_stats([acc[k], ep])
    except (OSError, ValueError, pa.ArrowException):
        return  # META_EPISODES names an unreadable meta/episodes
    for k in sorted(missing):
        report.note(f"meta/episodes: no per-episode statistics of {k} for some episodes; meta/stats.json {k} not checked against them")
    for k, want in acc.items():
        if k in missing:
            continue
        entry = doc.get(k)
        if not isinstance(entry, dict):
            report.add(IMAGE_STATS, f"meta/stats.json {k}", "missing (lerobot normalizes the camera with it)")
            continue
        for s, w in want.items():
            g = entry.get(s)
            try:
                g_arr = np.asarray(g, np.float64).reshape(w.shape)
            except (TypeError, ValueError):
                report.add(IMAGE_STATS, f"meta/stats.json {k}.{s}", f"{str(g)[:60]}, expected shape {list(w.shape)}")
                continue
            off = np.abs(g_arr - w) > F32_TOL * np.maximum(np.abs(w), 1e-12)
            if off.any():
                i = np.unravel_index(int(np.argmax(off)), w.shape)
                report.add(IMAGE_STATS, f"meta/stats.json {k}.{s}{list(i)}",
                           f"{g_arr[i]!r}, the episodes' statistics in meta/episodes aggregate to {w[i]!r} (edited or stale)")
